"""Variable-history training: the schedule's draws match its definition; xattn and DiT at T_o=80 train."""

import csv

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from lcdp.policy.data import HistorySchedule, step_rng
from lcdp.policy.synthetic import make_dataset
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)


def _hist(schedule, step, n, seed=0):
    draws = [schedule.sample(step_rng(seed, step * 100003 + i, 1), step) for i in range(n)]
    return np.bincount(draws, minlength=schedule.context + 1)


def test_random_sprinkle_histogram():
    s = HistorySchedule("random_sprinkle", context=80, min_context=4, total_steps=1000, p=0.8)
    n = 20000
    h = _hist(s, step=123, n=n)
    assert h[:4].sum() == 0 and h[81:].sum() == 0
    assert abs(h[80] / n - 0.8) < 0.015
    expected = np.full(76, h[4:80].sum() / 76)
    assert chisquare(h[4:80], expected).pvalue > 1e-3
    # constant in i
    assert s.distribution(0) == s.distribution(999)


def test_progressive_schedule_definition():
    total, c, t = 1000, 4, 11  # |C| = 8 lengths over the first 500 steps: one more every 62.5 steps
    s = HistorySchedule("progressive", context=t, min_context=c, total_steps=total)
    assert set(s.distribution(0)) == {4}
    assert set(s.distribution(62)) == {4}
    assert set(s.distribution(63)) == {4, 5}
    assert set(s.distribution(499)) == set(range(4, 12))
    prev = 0
    for i in range(0, 500, 7):  # grows monotonically, one length at a time, ascending
        allowed = sorted(s.distribution(i))
        assert allowed == list(range(4, 4 + len(allowed))) and len(allowed) >= prev
        prev = len(allowed)
    h = _hist(s, step=300, n=12000)  # allowed {4..8}: uniform
    allowed = sorted(s.distribution(300))
    assert h[[v for v in range(12) if v not in allowed]].sum() == 0
    assert chisquare(h[allowed], np.full(len(allowed), 12000 / len(allowed))).pvalue > 1e-3
    assert s.distribution(500) == HistorySchedule("random_sprinkle", t, c, total).distribution(500)
    fixed = HistorySchedule("fixed", 80, 4, 10)
    assert fixed.distribution(3) == {80: 1.0}


@pytest.fixture(scope="module")
def long_dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("hist") / "ds.zarr", n_episodes=3, length=90, image_size=32)


@pytest.mark.parametrize("arch,history,obs", [
    ("unet_xattn", "random_sprinkle", "image"), ("unet_xattn", "progressive", "state"),
    ("dit", "random_sprinkle", "state"), ("dit", "progressive", "image"),
])
def test_long_context_variable_history_trains(long_dataset, tmp_path, arch, history, obs):
    steps = 6
    summary = train_from_argv([
        "--data", str(long_dataset), "--out", str(tmp_path / "run"), "--arch", arch, "--obs", obs,
        "--context", "80", "--history", history, "--min-context", "4", "--past", "short:4",
        "--steps", str(steps), "--batch-size", "2", "--warmup-steps", "1", "--log-every", "1", "--val-every", "100",
        "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "2",
    ])
    assert np.isfinite(summary["loss"]) and np.isfinite(summary["val_loss"])
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    ms = [int(r["m"]) for r in rows if r["m"]]
    assert len(ms) == steps and all(4 <= m <= 80 for m in ms)
    if history == "progressive":  # first half of 6 steps: |C| = 77 lengths enter 25.7 per step
        assert ms[0] == 4
