"""The evaluation path end to end: a tiny state policy trained by `lcdp train`, then eval, summary, videos, report."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.stats import binomtest

from lcdp.datagen.generate import generate
from lcdp.eval.metrics import metrics, wilson_interval
from lcdp.policy.train import train_from_argv
from lcdp.tests.helpers import run_lcdp


def lcdp(*args, check=True, timeout=600):
    return run_lcdp(*args, timeout=timeout, check=check)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    generate("push-return", 4, root / "demos.zarr", images=False, progress=False)
    train_from_argv(["--data", str(root / "demos.zarr"), "--arch", "unet_xattn", "--preset", "tiny", "--obs", "state",
                     "--context", "4", "--steps", "200", "--batch-size", "16", "--warmup-steps", "20",
                     "--val-every", "100", "--threads", "1", "--out", str(root / "run")])
    return root / "run"


def _strip(record):
    return {k: v for k, v in record.items() if k not in ("wall_time", "video", "meshcat_html")}


def test_train_eval_summary_videos_report(run_dir, tmp_path):
    out = tmp_path / "eval"
    lcdp("eval", "push-return", "--ckpt", str(run_dir), "--trials", "2", "--time-limit", "3", "--videos", "1",
         "--out", str(out), "--quiet")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best"] in {c["policy"] for c in summary["checkpoints"]}
    assert len(summary["checkpoints"]) >= 2  # every checkpoint the run kept
    first = summary["checkpoints"][0]
    assert first["trials"] == 2 and set(first["per_mode"]) == {"left", "right"}
    for name in ("task_success", "manipulation_completion", "contextual_success"):
        assert set(first["metrics"][name]) == {"k", "n", "rate", "ci95"}
    assert first["policy_info"]["context"] == 4 and first["policy_info"]["arch"] == "unet_xattn"
    folder = out / first["policy"]
    records = [json.loads(line) for line in (folder / "trials.jsonl").read_text().splitlines()]
    assert [r["mode"] for r in records] == ["left", "right"]
    assert all(r["failure_reason"] for r in records if not r["task_success"])
    videos = list((folder / "videos").glob("*.gif"))
    assert len(videos) == 1 and videos[0].stat().st_size > 10_000
    assert (folder / "summary.md").read_text().startswith("### push-return")
    proc = lcdp("report", str(folder), str(out / summary["best"]), "--out", str(tmp_path / "fig.png"))
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    csv = (tmp_path / "fig.csv").read_text().splitlines()
    assert csv[0].startswith("task,series,context,metric") and len(csv) >= 4
    assert "figure:" in proc.stdout


def test_same_seeds_same_results_and_resume_matches(run_dir, tmp_path):
    ckpt = run_dir / "checkpoints" / "latest"
    args = ["eval", "push-return", "--ckpt", str(ckpt), "--trials", "4", "--time-limit", "2.5", "--quiet"]
    lcdp(*args, "--out", str(tmp_path / "a"))
    a = [_strip(json.loads(l)) for l in (tmp_path / "a" / "trials.jsonl").read_text().splitlines()]
    assert len(a) == 4 and len({tuple(r["final_state"]) for r in a}) == 4  # different trials really differ
    # A second run of the same eval, killed once it has recorded a trial, then resumed: its records
    # from before and after the kill equal the first run's.
    proc = subprocess.Popen([sys.executable, "-m", "lcdp.cli", *args, "--out", str(tmp_path / "c")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    records = tmp_path / "c" / "trials.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and not (records.exists() and records.read_text().count("\n") >= 1):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = records.read_text().count("\n")
    assert 1 <= partial < 4
    refused = lcdp(*args, "--out", str(tmp_path / "c"), check=False)
    assert refused.returncode == 2 and "--resume" in refused.stderr
    lcdp(*args, "--out", str(tmp_path / "c"), "--resume")
    c = sorted((_strip(json.loads(l)) for l in records.read_text().splitlines()), key=lambda r: r["trial"])
    assert c == a
    summary_a = json.loads((tmp_path / "a" / "summary.json").read_text())
    summary_c = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary_a["metrics"] == summary_c["metrics"] and summary_a["per_mode"] == summary_c["per_mode"]


def test_shards_merge_to_the_unsharded_evaluation(tmp_path):
    """`lcdp eval merge` of two shards gives the records and summary of the same trials run unsharded."""
    base = ["eval", "push-return", "--policy", "expert", "--trials", "4", "--time-limit", "20.6", "--quiet"]
    lcdp(*base, "--out", str(tmp_path / "whole"))
    for i in range(2):
        lcdp(*base, "--shard", f"{i}/2", "--out", str(tmp_path / f"s{i}"))
    assert [json.loads(l)["trial"] for l in (tmp_path / "s1" / "trials-1-of-2.jsonl").read_text().splitlines()] == [1, 3]
    lcdp("eval", "merge", str(tmp_path / "merged"), str(tmp_path / "s0"), str(tmp_path / "s1"))
    merged, whole = ([_strip(json.loads(l)) for l in (tmp_path / d / "trials.jsonl").read_text().splitlines()]
                     for d in ("merged", "whole"))
    assert [r["trial"] for r in merged] == [0, 1, 2, 3] and merged == whole
    summary = {d: json.loads((tmp_path / d / "summary.json").read_text()) for d in ("merged", "whole")}
    for key in ("task", "trials", "metrics", "per_mode", "failure_reasons"):
        assert summary["merged"][key] == summary["whole"][key], key
    # the time limit ends some trials before the expert is done: both outcomes are merged
    assert 0 < summary["whole"]["metrics"]["task_success"]["k"] < 4
    assert summary["whole"]["failure_reasons"] == {"timeout": 4 - summary["whole"]["metrics"]["task_success"]["k"]}


def test_bad_checkpoints_are_refused_with_a_message(run_dir, tmp_path):
    pickled = tmp_path / "pickled"
    pickled.mkdir()
    (pickled / "model.pt").write_bytes(b"\x80\x04K\x01.")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    latest = run_dir / "checkpoints" / "latest"
    (corrupt / "config.json").write_text((latest / "config.json").read_text())
    (corrupt / "model.safetensors").write_bytes(b"not a safetensors file")
    for path, message in ((pickled, "model.safetensors"), (corrupt, "corrupt|safetensors")):
        proc = lcdp("eval", "push-return", "--ckpt", str(path), "--trials", "1", "--out", str(tmp_path / "x"),
                    check=False)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert any(word in proc.stderr for word in message.split("|")), proc.stderr
    proc = lcdp("eval", "push-t", "--ckpt", str(latest), "--trials", "1", "--out", str(tmp_path / "y"), check=False)
    assert proc.returncode == 2 and "push-return" in proc.stderr, proc.stderr


@pytest.mark.parametrize("k", [0, 1, 37, 100, 163, 199, 200])
def test_wilson_interval_matches_scipy(k):
    n = 200
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)


def test_wilson_reference_values_and_contextual_success():
    assert np.round(wilson_interval(160, 200), 4).tolist() == [0.7391, 0.8495]
    assert np.round(wilson_interval(0, 200), 4).tolist() == [0.0, 0.0188]
    records = ([{"task_success": True, "manipulation_completion": True}] * 30
               + [{"task_success": False, "manipulation_completion": True}] * 10
               + [{"task_success": False, "manipulation_completion": False}] * 60)
    m = metrics(records, memory_task=True)
    assert (m["task_success"]["k"], m["task_success"]["n"]) == (30, 100)
    assert (m["manipulation_completion"]["k"], m["manipulation_completion"]["n"]) == (40, 100)
    assert (m["contextual_success"]["k"], m["contextual_success"]["n"]) == (30, 40)
    assert m["contextual_success"]["ci95"] == [round(v, 4) for v in wilson_interval(30, 40)]
    none = metrics([{"task_success": False, "manipulation_completion": False}] * 5, memory_task=True)
    assert none["contextual_success"]["rate"] is None


def test_expert_through_the_evaluator_succeeds(tmp_path):
    """The scripted expert behind the policy-system interface: a known-good controller end to end."""
    lcdp("eval", "push-return", "--policy", "expert", "--trials", "2", "--out", str(tmp_path), "--quiet")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["metrics"]["task_success"]["k"] == 2
    assert summary["per_mode"]["left"]["task_success"]["k"] == summary["per_mode"]["right"]["task_success"]["k"] == 1


def test_lockstep_trials_match_trials_run_one_at_a_time(run_dir):
    """Batched evaluation changes speed, and results only by float rounding: each trial keeps its own
    noise and its own loop. A batch of two differs from batch size one only by float rounding in the denoiser's matrix products
    (actions ~1e-7 apart), which a pusher striking the block's corner can amplify to centimetres, so
    the trials are compared step by step until the pusher first comes within reach of the block; a
    trial that ran alone in its batch is identical."""
    from lcdp.datagen.experts.push_return import BLOCK_HALF, PUSHER_RADIUS
    from lcdp.eval.config import DEFAULT_TRIAL_SEED, PolicySpec
    from lcdp.eval.policy_systems import make_policy_factory
    from lcdp.eval.runner import ClosedLoop, run_lockstep, trial_plan
    from lcdp.eval.workers import run_trial

    spec = PolicySpec(kind="checkpoint", ckpt=str(run_dir / "checkpoints" / "latest"))
    trials = trial_plan(("left", "right"), 3, DEFAULT_TRIAL_SEED)
    alone = [run_trial("push-return", spec, t, False, "", False, False, 2.5, log_steps=True) for t in trials]
    factory = make_policy_factory(spec, "push-return")
    loops = [ClosedLoop("push-return", factory, cameras=False) for _ in range(2)]
    calls = []
    predict = loops[0].policy.policy.predict_from_embeddings
    loops[0].policy.policy.predict_from_embeddings = lambda w, **kw: calls.append(len(w)) or predict(w, **kw)
    together = sorted(run_lockstep(loops, trials, time_limit=2.5, log_steps=True), key=lambda r: r["trial"])
    assert max(calls) == 2  # two loops sampled in one call
    assert [r["trial"] for r in together] == [0, 1, 2]  # the third trial ran when a loop came free
    reach = np.sqrt(2) * BLOCK_HALF + PUSHER_RADIUS + 0.003  # no contact is possible farther out
    compared = 0
    for a, b in zip(alone, together):
        assert a["sim_time"] == b["sim_time"] and a["mode"] == b["mode"]
        sa, sb = (np.asarray(r["_steps"]["state"]) for r in (a, b))
        gap = np.minimum(*(np.linalg.norm(s[:, 3:5] - s[:, :2], axis=1) for s in (sa, sb)))
        free = int(np.argmax(gap < reach)) if np.any(gap < reach) else len(gap)
        np.testing.assert_allclose(sa[:free], sb[:free], atol=1e-5)
        actions = (np.asarray(r["_steps"]["action"])[:free] for r in (a, b))
        np.testing.assert_allclose(*actions, atol=1e-5)
        compared += free
    assert compared >= 20, compared
    # the third trial had its batch to itself: bit for bit the trial run alone
    assert a["events"] == b["events"] and a["final_state"] == b["final_state"]
    assert np.array_equal(sa, sb)
