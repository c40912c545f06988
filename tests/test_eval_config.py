"""`EvalConfig` / `PolicySpec` (by keyword, checked when built), the `lcdp eval` command line, and a task
added from outside lcdp evaluated through it."""

import json
import subprocess
import sys
import textwrap

import pytest

from lcdp.envs import TASKS
from lcdp.eval.config import EvalConfig, PolicySpec
from lcdp.tests.helpers import run_lcdp


def lcdp(*args, check=True):
    return run_lcdp(*args, timeout=300, check=check)


EXPERT = PolicySpec(kind="expert")


def test_configs_are_built_by_keyword_only():
    with pytest.raises(TypeError, match="positional"):
        EvalConfig("push-return", EXPERT, "/tmp/x")
    with pytest.raises(TypeError, match="positional"):
        PolicySpec("checkpoint", "/tmp/ckpt")
    config = EvalConfig(task="push-return", policy=EXPERT, out="/tmp/x", trials=4, shard=(1, 2))
    assert (config.trials, config.shard, config.batch) == (4, (1, 2), 1)


@pytest.mark.parametrize("change, message", [
    ({"task": "push-sideways"}, r"unknown task 'push-sideways'; known tasks: push-t, push-return, grasp-return"),
    ({"trials": 0}, r"--trials must be an integer >= 1, got 0"),
    ({"workers": 0}, r"--workers must be an integer >= 1"),
    ({"batch": 0}, r"--batch must be an integer >= 1"),
    ({"videos": -1}, r"--videos must be an integer >= 0"),
    ({"shard": (2, 2)}, r"--shard 2/2: expected i/n with 0 <= i < n"),
    ({"time_limit": 0.0}, r"--time-limit must be > 0"),
    ({"policy": "expert"}, r"EvalConfig.policy must be a PolicySpec, got str"),
    ({"out": ""}, r"needs an output folder"),
])
def test_bad_eval_configs_are_refused_with_a_message(change, message):
    with pytest.raises(ValueError, match=message):
        EvalConfig(**{"task": "push-return", "policy": EXPERT, "out": "/tmp/x", **change})


@pytest.mark.parametrize("values, message", [
    ({"kind": "random"}, "policy kind 'random' is not one of checkpoint, expert"),
    ({"kind": "checkpoint"}, "a checkpoint policy needs --ckpt"),
    ({"kind": "checkpoint", "ckpt": "c", "verify": -1}, "--verify takes a number of samples >= 0"),
    ({"kind": "checkpoint", "ckpt": "c", "context": 0}, "--context must be at least 1"),
])
def test_bad_policy_specs_are_refused_with_a_message(values, message):
    with pytest.raises(ValueError, match=message):
        PolicySpec(**values)


def test_eval_help_lists_every_task_and_merge():
    out = lcdp("eval", "--help").stdout
    for name in [*TASKS.names(), "merge"]:
        assert f"    {name} " in out, name
    merge = lcdp("eval", "merge", "--help")
    assert merge.stdout.startswith("usage: lcdp eval merge") and "OUT" in merge.stdout and "SHARD" in merge.stdout
    task = lcdp("eval", "push-return", "--help")
    assert "--ckpt" in task.stdout and "--shard" in task.stdout


def test_merge_needs_an_output_and_a_shard():
    proc = lcdp("eval", "merge", "only-out", check=False)
    assert proc.returncode == 2 and "SHARD" in proc.stderr


def test_an_expert_task_without_expert_is_refused_with_a_message(tmp_path, capsys):
    import dataclasses

    from lcdp.cli import main

    task = TASKS.register(dataclasses.replace(TASKS["push-t"], name="push-t-by-hand", expert=None))
    try:
        code = main(["eval", task.name, "--policy", "expert", "--trials", "1", "--out", str(tmp_path)])
    finally:
        TASKS.unregister(task.name)
    err = capsys.readouterr().err
    assert code == 2 and "has no scripted expert" in err and "Traceback" not in err


def test_a_task_defined_outside_lcdp_evaluates(tmp_path):
    """A task made with dataclasses.replace of a built-in one (another name, its own scenario file with a
    2 s time limit) runs through `lcdp eval` with no edit to lcdp."""
    from lcdp.models import scenario_path

    scenario = tmp_path / "push_return_short.yaml"
    text = scenario_path("push_return").read_text()
    assert "time_limit: 50.0" in text
    scenario.write_text(text.replace("time_limit: 50.0", "time_limit: 2.0"))
    script = textwrap.dedent(f"""
        import dataclasses, sys
        import lcdp.envs
        from lcdp.cli import main
        lcdp.envs.TASKS.register(dataclasses.replace(lcdp.envs.TASKS["push-return"], name="push-return-short",
                                                     scenario={str(scenario)!r}))
        sys.exit(main(["eval", "push-return-short", "--policy", "expert", "--trials", "2", "--quiet",
                       "--out", {str(tmp_path / "eval")!r}]))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["task"] == "push-return-short" and set(summary["per_mode"]) == {"left", "right"}
    assert "contextual_success" in summary["metrics"]  # a memory task, as the task it was made from
    records = [json.loads(line) for line in (tmp_path / "eval" / "trials.jsonl").read_text().splitlines()]
    assert [(r["sim_time"], r["failure_reason"]) for r in records] == [(2.0, "timeout")] * 2
