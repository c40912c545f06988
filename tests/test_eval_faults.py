"""Evaluation folders survive torn writes and are never mixed: a torn last record is dropped before the
next append, `--resume` refuses records another evaluation made, and one unreadable checkpoint of a
run does not stop the others."""

import json
import shutil

import pytest
import torch

from lcdp.cli import main as lcdp_main
from lcdp.eval.config import EvalConfig, PolicySpec
from lcdp.eval.evaluate import evaluate
from lcdp.eval.merge import merge
from lcdp.eval.records import append_record, read_records
from lcdp.tests.helpers import tiny_checkpoint

torch.set_num_threads(1)
TASK = "push-return"
EXPERT = PolicySpec(kind="expert")


def _config(out, **kw):
    return EvalConfig(**{"task": TASK, "policy": EXPERT, "out": str(out), "trials": 3, "time_limit": 0.3,
                         "progress": False, **kw})


def _lines(path):
    """Every line of a trials file as JSON (fails on any line that does not parse)."""
    text = path.read_text()
    assert text.endswith("\n")
    return [json.loads(line) for line in text.splitlines()]


def _strip(records):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in records]


@pytest.fixture(scope="module")
def expert_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "expert"
    evaluate(_config(out))
    return out


def test_a_torn_last_record_is_dropped_before_the_next_append_at_every_byte(expert_eval, tmp_path, capsys,
                                                                            monkeypatch):
    # A kill cannot tell whether a write was synced (the page cache outlives the process); here the
    # syncs would only cost ~10 ms for each of the ~400 cuts.
    monkeypatch.setattr("os.fsync", lambda fd: None)
    path = expert_eval / "trials.jsonl"
    whole = path.read_bytes()
    records = _lines(path)
    later = {**records[0], "trial": len(records)}
    start = whole.rstrip(b"\n").rfind(b"\n") + 1  # the last record's first byte
    assert len(whole) - start > 100
    folder = tmp_path / "cut"
    folder.mkdir()
    shutil.copy(expert_eval / "eval_config.json", folder)
    trials = folder / "trials.jsonl"
    for cut in range(start, len(whole)):
        trials.write_bytes(whole[:cut])
        done = read_records(trials)  # what --resume finds: the torn record is not among them
        complete = cut == len(whole) - 1  # only the newline is missing: the record itself is whole
        assert len(done) == len(records) - (0 if complete else 1), cut
        if not complete:
            append_record(trials, records[-1])  # the trial run again
        append_record(trials, later)  # and the next one
        assert ("torn last line" in capsys.readouterr().err) == (cut > start and not complete), cut
        got = _lines(trials)  # the whole file parses, one record per trial
        assert got == records + [later], cut
        merged = merge(tmp_path / "merged", [folder])  # its summary counts what the file holds
        assert merged["trials"] == len(got) == 4 and _lines(tmp_path / "merged" / "trials.jsonl") == got


@pytest.mark.parametrize("keep", [1, 150, -1])
def test_resume_after_a_torn_record_runs_that_trial_again(expert_eval, tmp_path, keep):
    """Through `evaluate`: the last record cut `keep` bytes in (-1: all but its newline)."""
    folder = tmp_path / "cut"
    shutil.copytree(expert_eval, folder)
    trials = folder / "trials.jsonl"
    whole = trials.read_bytes()
    start = whole.rstrip(b"\n").rfind(b"\n") + 1
    trials.write_bytes(whole[: len(whole) - 1 if keep == -1 else start + keep])
    summary = evaluate(_config(folder, resume=True))
    got = _lines(trials)
    assert _strip(got) == _strip(_lines(expert_eval / "trials.jsonl"))
    assert summary["trials"] == len(got) == 3
    assert summary["metrics"] == json.loads((expert_eval / "summary.json").read_text())["metrics"]


def test_resume_refuses_records_of_another_evaluation(expert_eval, tmp_path, tiny_push_ckpt):
    folder = tmp_path / "ev"
    shutil.copytree(expert_eval, folder)
    written = (folder / "eval_config.json").read_bytes()
    other_ckpt = tiny_checkpoint(tmp_path / "other", task=TASK, obs="state", seed=1)
    changes = [({"policy": PolicySpec(kind="checkpoint", ckpt=str(tiny_push_ckpt))}, "policy 'expert' there"),
               ({"seed": 5}, "seed 1000000 there, 5 now"),
               ({"time_limit": 0.4}, "time_limit 0.3 there, 0.4 now")]
    for change, named in changes:
        with pytest.raises(ValueError, match="--resume.*" + named.replace("(", r"\(")):
            evaluate(_config(folder, resume=True, **change))
        assert (folder / "eval_config.json").read_bytes() == written  # not rewritten by a refused resume
    evaluate(_config(folder, resume=True))  # the same evaluation resumes

    ckpt_folder = tmp_path / "ckpt"
    spec = PolicySpec(kind="checkpoint", ckpt=str(tiny_push_ckpt))
    evaluate(_config(ckpt_folder, policy=spec, trials=1))
    for other, named in ((PolicySpec(kind="checkpoint", ckpt=str(other_ckpt)), "checkpoint_sha256"),
                         (PolicySpec(kind="checkpoint", ckpt=str(tiny_push_ckpt), n_action_steps=4), "n_action_steps"),
                         (PolicySpec(kind="checkpoint", ckpt=str(tiny_push_ckpt), verify=2), "verify")):
        with pytest.raises(ValueError, match=f"--resume.*{named}"):
            evaluate(_config(ckpt_folder, policy=other, trials=1, resume=True))
    # a copy of the same checkpoint elsewhere is the same policy
    copy = tmp_path / "copy"
    shutil.copytree(tiny_push_ckpt, copy)
    evaluate(_config(ckpt_folder, policy=PolicySpec(kind="checkpoint", ckpt=str(copy)), trials=2, resume=True))
    assert len(_lines(ckpt_folder / "trials.jsonl")) == 2


def test_resume_refusal_through_the_command_line(expert_eval, tmp_path, capsys):
    folder = tmp_path / "ev"
    shutil.copytree(expert_eval, folder)
    code = lcdp_main(["eval", TASK, "--policy", "expert", "--trials", "3", "--time-limit", "0.3", "--seed", "5",
                      "--out", str(folder), "--resume", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "seed 1000000 there, 5 now" in err[0], err


def test_one_corrupt_checkpoint_of_a_run_is_named_and_the_others_still_run(tmp_path, capsys):
    run = tmp_path / "run" / "checkpoints"
    for name in ("step_0000001", "step_0000002"):
        tiny_checkpoint(run / name, task=TASK, obs="state")
    broken = run / "step_0000001" / "config.json"
    broken.write_text(broken.read_text()[:50])
    out = tmp_path / "ev"
    code = lcdp_main(["eval", TASK, "--ckpt", str(tmp_path / "run"), "--trials", "1", "--time-limit", "0.2",
                      "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and str(broken) in err[-1] and "Traceback" not in "\n".join(err), err
    summary = json.loads((out / "summary.json").read_text())
    assert [c["policy"] for c in summary["checkpoints"]] == ["step_0000002"]
    assert str(broken) in summary["skipped"][0]
    assert len(_lines(out / "step_0000002" / "trials.jsonl")) == 1
