"""A kill at any write step of a checkpoint save loses nothing: `--resume` reaches the weights of an
uninterrupted run, bit for bit, and a plain rerun refuses to start over the killed run.

The trainer runs in a forked child with `LCDP_FAULT_AT_WRITE=k`, which ends it (os._exit, no clean-up)
just before its k-th filesystem write step, for every k from the first save's first step to past the
last save's last one.
"""

import json
import os
import traceback

import pytest
import torch
from safetensors.torch import load_file

from lcdp.policy.config import ConfigError
from lcdp.policy.synthetic import make_dataset
from lcdp.policy.train import MetricsLog, train_from_argv

torch.set_num_threads(1)
TIMING = {"samples_per_s", "elapsed_s", "samples_per_cpu_s"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("faults") / "ds.zarr", n_episodes=3, length=12, images=False)


def _args(ds, out, *extra):
    config = out.parent / "keep.yaml"
    # a very small network; step 1 is kept, then dropped at step 2
    config.write_text("policy: {down_dims: [8, 16, 32], n_groups: 4, step_embed_dim: 8}\n"
                      "train: {keep_top: 1, keep_end: 1}\n")
    return ["--data", str(ds), "--out", str(out), "--config", str(config), "--obs", "state", "--arch", "unet_film",
            "--context", "2", "--steps", "2", "--batch-size", "2", "--warmup-steps", "1", "--val-every", "1",
            "--log-every", "1", "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "1",
            "--seed", "3", *extra]


def _in_child(argv, env) -> int:
    """`train_from_argv(argv)` in a forked child with `env` set; its exit code."""
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            os.environ.update(env)
            train_from_argv(argv)
        except BaseException:
            traceback.print_exc()
            code = 1
        os._exit(code)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


def _run(out) -> dict:
    """What a run leaves that must not depend on a kill: weights, optimizer, kept checkpoints, metrics."""
    ck = out / "checkpoints"
    state = {k: v for k, v in load_file(str(ck / "latest" / "train_state.safetensors")).items()
             if k.startswith(("model/", "ema/", "opt/"))}
    kept = {p.name: load_file(str(p / "model.safetensors")) for p in sorted(ck.iterdir())
            if p.name.startswith("step_") and "." not in p.name}
    rows = [line.split(",") for line in (out / "metrics.csv").read_text().splitlines()]
    header = rows[0]
    metrics = [{k: v for k, v in zip(header, row) if k not in TIMING} for row in rows[1:]]
    index = json.loads((ck / "index.json").read_text())["entries"]
    return {"state": state, "kept": kept, "metrics": metrics, "index": index,
            "meta": json.loads((ck / "latest" / "train_state.json").read_text())}


def _same(a: dict, b: dict) -> None:
    assert a["state"].keys() == b["state"].keys()
    for k in a["state"]:
        assert torch.equal(a["state"][k], b["state"][k]), k
    assert a["kept"].keys() == b["kept"].keys()
    for name in a["kept"]:
        for k in a["kept"][name]:
            assert torch.equal(a["kept"][name][k], b["kept"][name][k]), (name, k)
    assert a["metrics"] == b["metrics"]  # no repeated or missing rows
    assert a["index"] == b["index"] and a["meta"] == b["meta"]


def test_a_kill_at_every_write_step_of_a_save_resumes_to_the_same_weights(dataset, tmp_path):
    from lcdp import durable
    from lcdp.policy.resume import RUN_FILES

    reference = tmp_path / "reference"
    train_from_argv(_args(dataset, reference))
    want = _run(reference)
    k, killed, starts = 0, 0, []
    while True:
        k += 1
        out = tmp_path / f"k{k}"
        code = _in_child(_args(dataset, out), {durable.FAULT_ENV: str(k)})
        if code == 0:
            break  # k is past the run's last write step
        assert code == durable.FAULT_EXIT, f"the trainer failed (exit {code}) instead of being killed at step {k}"
        killed += 1
        if any((out / name).exists() for name in RUN_FILES):
            with pytest.raises(ConfigError, match="already holds a run.*--resume"):
                train_from_argv(_args(dataset, out))  # never silently back to step 0
            starts.append(train_from_argv(_args(dataset, out, "--resume"))["start"])
        else:  # killed before the run wrote anything: a plain rerun is the way on
            with pytest.raises(ConfigError, match="holds no run"):
                train_from_argv(_args(dataset, out, "--resume"))
            starts.append(train_from_argv(_args(dataset, out))["start"])
        # a later kill never loses more: the step resumed from never goes back
        assert starts == sorted(starts), (k, starts)
        _same(_run(out), want)
        leftovers = [p.name for p in (out / "checkpoints").iterdir() if durable.is_leftover(p)]
        assert not leftovers, (k, leftovers)
    assert killed >= 20  # two validations, each saving a kept checkpoint, the index and `latest`
    assert starts[0] == 0 and starts[-1] == 2  # from killed in the first save to killed after the last


# ---- bad input on --resume and in config files: one line, exit 2 -----------------------------------
def _cli(capsys, argv):
    import argparse

    from lcdp.policy import train as train_mod

    parser = argparse.ArgumentParser()
    train_mod.add_arguments(parser)
    code = train_mod.run(parser.parse_args(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


@pytest.fixture(scope="module")
def stopped_run(dataset, tmp_path_factory):
    """A run stopped after step 1 of 2 (resumable)."""
    out = tmp_path_factory.mktemp("stopped") / "run"
    train_from_argv(_args(dataset, out, "--stop-after", "1"))
    return out


def test_resume_with_another_arch_context_or_task_is_refused_naming_it(dataset, stopped_run, tmp_path, capsys):
    other_task = make_dataset(tmp_path / "pusht.zarr", n_episodes=3, length=12, images=False, task="push-t",
                              proprio_dim=3)
    resume = ["--out", str(stopped_run), "--resume", "--threads", "1"]  # the rest from OUT/config.json
    for extra, named in ((["--arch", "dit"], "--arch 'dit'"), (["--context", "3"], "--context 3"),
                         (["--data", str(other_task)], "push-t")):
        code, err = _cli(capsys, resume + extra)
        assert code == 2 and named in err and "--resume" in err, (extra, err)
    config = stopped_run / "config.json"
    original = config.read_text()
    try:
        edited = json.loads(original)
        edited["policy"]["context"] = 4
        config.write_text(json.dumps(edited))
        code, err = _cli(capsys, resume)
        assert code == 2 and str(config) in err and "context: 4" in err, err
        config.write_text(original[:40])
        code, err = _cli(capsys, resume)
        assert code == 2 and str(config) in err and "corrupt" in err, err
    finally:
        config.write_text(original)


def test_config_files_malformed_yaml_and_quoted_numbers(dataset, tmp_path, capsys):
    from lcdp.policy.config import RunConfig

    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  steps: 3\n   lr: [1\n")
    code, err = _cli(capsys, ["--config", str(bad), "--dry-run", "--task", "push-return"])
    assert code == 2 and str(bad) in err and "line" in err, err
    # A float field takes a number written as a string (PyYAML reads an unquoted 1e-3 as one) ...
    quoted = tmp_path / "quoted.yaml"
    quoted.write_text('train: {lr: "1e-3", weight_decay: 1e-6}\n')
    cfg = RunConfig.from_yaml(quoted)
    assert cfg.train.lr == 1e-3 and cfg.train.weight_decay == 1e-6
    # ... an integer field does not, and the message names the key and the file.
    quoted.write_text('train: {steps: "10"}\n')
    code, err = _cli(capsys, ["--config", str(quoted), "--dry-run", "--task", "push-return"])
    assert code == 2 and "steps" in err and str(quoted) in err and "quotes" in err, err


def test_metrics_rows_past_the_resumed_step_are_not_repeated(dataset, tmp_path):
    out = tmp_path / "run"
    train_from_argv(_args(dataset, out, "--stop-after", "1"))
    metrics = out / "metrics.csv"
    rows = metrics.read_text().splitlines()
    # what a kill leaves when it comes after the metrics of step 2 but before its checkpoint
    def row(**values):
        return ",".join(str(values.get(k, "")) for k in MetricsLog.FIELDS)

    with open(metrics, "a") as f:
        f.write(row(step=2, loss=1.0, lr=0.001, m=2, samples_per_s=1.0, elapsed_s=1.0) + "\r\n"
                + row(step=2, val_loss=0.9, action_mse=0.5, elapsed_s=1.0) + "\r\n2,1.0")
    train_from_argv(_args(dataset, out, "--resume"))
    steps = [line.split(",")[0] for line in metrics.read_text().splitlines()[1:]]
    assert steps == sorted(steps) and steps.count("2") == 2, steps  # step 2: one train and one val row
    assert metrics.read_text().splitlines()[: len(rows)] == rows
