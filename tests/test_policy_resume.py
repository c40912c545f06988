"""--resume: a run stopped at step k and resumed reaches exactly the weights of an uninterrupted run."""

import json

import pytest
import torch
from safetensors.torch import load_file

from lcdp.policy.checkpoint import CheckpointError, load_policy
from lcdp.policy.config import ConfigError
from lcdp.policy.synthetic import make_dataset
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("res") / "ds.zarr", n_episodes=4, length=24, image_size=32)


def _args(ds, out, *extra):
    return ["--data", str(ds), "--out", str(out), "--arch", "unet_film", "--context", "3", "--steps", "8",
            "--batch-size", "4", "--warmup-steps", "2", "--val-every", "4", "--log-every", "1",
            "--history", "random_sprinkle", "--min-context", "1", "--val-windows", "4",
            "--action-val-windows", "2", "--num-inference-steps", "2", *extra]


def test_resume_matches_uninterrupted(dataset, tmp_path):
    full = tmp_path / "full"
    part = tmp_path / "part"
    train_from_argv(_args(dataset, full))
    s1 = train_from_argv(_args(dataset, part, "--stop-after", "3", "--workers", "2"))
    assert s1["step"] == 3
    with pytest.raises(ConfigError, match="--resume"):
        train_from_argv(_args(dataset, part))  # refuses to overwrite a run
    s2 = train_from_argv(_args(dataset, part, "--resume", "--workers", "1"))
    assert s2["step"] == 8
    a = load_file(str(full / "checkpoints/latest/train_state.safetensors"))
    b = load_file(str(part / "checkpoints/latest/train_state.safetensors"))
    assert set(a) == set(b)
    for k in a:
        if k.startswith(("model/", "ema/", "opt/")):
            assert torch.equal(a[k], b[k]), k
    ja = json.loads((full / "checkpoints/latest/train_state.json").read_text())
    jb = json.loads((part / "checkpoints/latest/train_state.json").read_text())
    assert ja["step"] == jb["step"] == 8 and ja["ema_updates"] == jb["ema_updates"]
    # kept checkpoints: validated at 4 and 8; end steps {8, 7, 6}
    index = json.loads((full / "checkpoints/index.json").read_text())["entries"]
    assert "step_0000008" in index and "end" in index["step_0000008"]["kept_for"]
    assert (full / "config.yaml").is_file() and (full / "config.json").is_file()
    policy = load_policy(full / "checkpoints/step_0000008", expect_task="push-return", expect_arch="unet_film")
    assert policy.cfg.context == 3 and policy.cfg.min_context == 1
    with pytest.raises(CheckpointError, match="arch 'dit'"):
        load_policy(full, expect_arch="dit")


def test_resumed_metrics_of_an_older_run_keep_every_value_under_its_column(tmp_path):
    """A run begun before a metrics column existed (state_mse) resumes into one table, not shifted rows."""
    import csv

    from lcdp.policy.train import MetricsLog

    path = tmp_path / "metrics.csv"
    old = ["step", "loss", "lr", "m", "val_loss", "action_mse", "samples_per_s", "elapsed_s"]
    path.write_text("\r\n".join([",".join(old), "10,0.5,0.001,2,,,90.0,3.1", "10,,,,0.3,0.29,,3.3",
                                 "20,0.4,0.001,2,,,91.0,6.0"]) + "\r\n")
    log = MetricsLog(path, resume=True, start=10)
    log.write({"step": 20, "loss": 0.35, "val_loss": 0.25, "state_mse": 0.01})
    log.close()
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == MetricsLog.FIELDS
    assert [r["step"] for r in rows] == ["10", "10", "20"]  # the row past the resumed step is dropped
    assert rows[0]["samples_per_s"] == "90.0" and rows[1]["action_mse"] == "0.29" and rows[1]["state_mse"] == ""
    assert rows[2]["state_mse"] == "0.01" and rows[2]["loss"] == "0.35"


def test_a_metrics_file_a_kill_left_empty_or_with_half_a_header_gets_the_whole_header(tmp_path):
    from lcdp.policy.resume import trim_metrics
    from lcdp.policy.train import MetricsLog

    for text in ("", "step,loss,l"):
        path = tmp_path / "metrics.csv"
        path.write_text(text)
        trim_metrics(path, 0, MetricsLog.FIELDS)
        assert path.read_text().splitlines() == [",".join(MetricsLog.FIELDS)]


def test_resuming_a_run_from_before_a_field_existed_compares_it_as_the_run_had_it(dataset, tmp_path):
    """A run whose stored config predates `state_aux` was trained without the head: resuming it with
    the head is refused by name, not by a missing tensor."""
    out = tmp_path / "run"
    train_from_argv(_args(dataset, out, "--stop-after", "4"))
    latest = out / "checkpoints" / "latest"
    for path in (latest / "config.json", out / "config.json"):
        meta = json.loads(path.read_text())
        meta["policy"].pop("state_aux")
        path.write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="state-aux 1.0 \\(trained with 0.0\\)"):
        train_from_argv(_args(dataset, out, "--resume", "--obs", "image", "--state-aux", "1"))
    train_from_argv(_args(dataset, out, "--resume"))  # as trained: resumes
