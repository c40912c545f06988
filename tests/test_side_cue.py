"""`lcdp dataset side-cue`: the probe finds a mode cue where there is one, and only there."""

import json

import numpy as np
import pytest

from lcdp.datagen.dataset import Dataset, DatasetWriter
from lcdp.eval.experiments.side_cue import cross_validated_accuracy, fit_logistic, largest_mean_difference
from lcdp.tests.helpers import run_lcdp


def test_the_logistic_fit_is_the_regularised_optimum():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 5))
    y = (x[:, 0] + 0.5 * rng.normal(size=60) > 0).astype(float)
    w = fit_logistic(x, y, l2=1.0)
    xb = np.hstack([x, np.ones((60, 1))])
    p = 1 / (1 + np.exp(-(xb @ w)))
    grad = xb.T @ (p - y) + np.r_[w[:-1], 0.0]
    assert np.abs(grad).max() < 1e-6 and w[0] > 1.0


def test_chance_without_a_cue_and_found_with_one():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(80, 8, 6))
    y = np.repeat([0, 1], 40)
    names = [f"d{i}" for i in range(6)]
    blind = largest_mean_difference(x, y, names)
    k, n = cross_validated_accuracy(x, y)
    assert blind["permutation_p"] > 0.05 and 0.3 < k / n < 0.7
    x[y == 1, :, 4] += 1.0  # one dimension shows the mode in every frame
    cue = largest_mean_difference(x, y, names)
    k, n = cross_validated_accuracy(x, y)
    assert cue["feature"] == "d4" and cue["permutation_p"] < 0.01 and k / n > 0.85


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("cue") / "pr.zarr"
    run_lcdp("datagen", "push-return", "--n", "12", "--out", out, "--no-images", "--workers", "2", "--quiet",
             check=True)
    return out


def _probe(path, *extra):
    proc = run_lcdp("dataset", "side-cue", path, *extra, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stdout


def test_the_push_return_expert_hides_the_side_and_a_planted_cue_is_found(demos, tmp_path):
    result, text = _probe(demos)
    assert result["demos"] == {"left": 6, "right": 6} and result["frames"] == 8
    assert result["classifier"]["at_chance"] and "at chance" in text
    # a window longer than the memory gap (G = 20-21) reaches back to the pusher's way to neutral
    assert not _probe(demos, "--frames", "30", "--folds", "3")[0]["classifier"]["at_chance"]
    # the same demos with the block 1 cm further along y on the left, in the frames before the action
    ds = Dataset(demos)
    leaky = tmp_path / "leaky.zarr"
    with DatasetWriter(leaky, dict(ds.attrs)) as w:
        for i, mode in enumerate(ds.modes()):
            frames = ds.episode(i)
            if mode == "left":
                frames["state"] = frames["state"].copy()
                frames["state"][:, 1] += 0.01
            w.add_episode(frames, mode=mode, seed=int(ds.seeds()[i]), source="scripted", task_success=True,
                          manipulation_completion=True)
    result, text = _probe(leaky, "--folds", "3")
    assert not result["classifier"]["at_chance"] and "THE MODE IS VISIBLE" in text
    assert result["largest_mean_difference"]["feature"] == "state.object_y"
    assert result["largest_mean_difference"]["permutation_p"] < 0.05


def test_refuses_a_task_without_modes_to_hide(tmp_path):
    out = tmp_path / "pt.zarr"
    run_lcdp("datagen", "push-t", "--n", "2", "--out", out, "--no-images", "--quiet", check=True)
    proc = run_lcdp("dataset", "side-cue", out)
    assert proc.returncode != 0 and "not a memory task" in proc.stderr
