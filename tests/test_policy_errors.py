"""Bad input stops with a message that says what is wrong."""

import argparse
import json

import pytest
import torch

from lcdp.policy import train as train_mod
from lcdp.policy.checkpoint import CheckpointError, load_encoder_from, load_policy, save_checkpoint
from lcdp.policy.config import ConfigError, PolicyConfig
from lcdp.policy.policy import DiffusionPolicy
from lcdp.policy.synthetic import make_dataset, task_meta
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    root = tmp_path_factory.mktemp("err")
    policy = DiffusionPolicy(PolicyConfig(arch="unet_xattn", context=2), task_meta(image_size=32))
    save_checkpoint(root / "ck", policy, {"train": {}}, step=0)
    return root / "ck"


def _cli(capsys, argv):
    p = argparse.ArgumentParser()
    train_mod.add_arguments(p)
    code = train_mod.run(p.parse_args(argv))
    return code, capsys.readouterr().err


def test_dataset_missing_key(tmp_path, capsys):
    ds = make_dataset(tmp_path / "ds.zarr", n_episodes=2, length=20, image_size=32, drop_keys=("wrist_image",))
    with pytest.raises(ConfigError, match="wrist_image"):
        train_from_argv(["--data", str(ds), "--out", str(tmp_path / "o"), "--steps", "1"])
    code, err = _cli(capsys, ["--data", str(ds), "--out", str(tmp_path / "o2"), "--steps", "1"])
    assert code == 2 and "lacks data/wrist_image" in err
    # a state policy does not need the cameras
    train_from_argv(["--data", str(ds), "--out", str(tmp_path / "o3"), "--steps", "1", "--obs", "state",
                     "--batch-size", "2", "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "1"])


def test_context_longer_than_episodes(tmp_path):
    ds = make_dataset(tmp_path / "ds.zarr", n_episodes=2, length=20, image_size=32, images=False)
    with pytest.raises(ConfigError, match="longer than every episode.*20 frames"):
        train_from_argv(["--data", str(ds), "--out", str(tmp_path / "o"), "--obs", "state", "--context", "32"])
    with pytest.raises(ConfigError, match="holds task 'push-return'"):
        train_from_argv(["--data", str(ds), "--out", str(tmp_path / "o"), "--obs", "state", "--task", "grasp-return"])
    with pytest.raises(ConfigError, match="not an lcdp dataset"):
        train_from_argv(["--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")])


def test_checkpoint_of_other_task_or_arch(ckpt, tmp_path):
    assert load_policy(ckpt).cfg.arch == "unet_xattn"
    with pytest.raises(CheckpointError, match="task 'push-return' policy, but task 'grasp-return'"):
        load_policy(ckpt, expect_task="grasp-return")
    with pytest.raises(CheckpointError, match="arch 'unet_xattn' policy, but arch 'dit'"):
        load_policy(ckpt, expect_arch="dit")
    other = DiffusionPolicy(PolicyConfig(arch="dit", context=2), task_meta("grasp-return", 32, 13, 13))
    with pytest.raises(CheckpointError, match="trained on task 'push-return'"):
        load_encoder_from(other, ckpt)
    # same weights' shapes, another output stride: the keypoints would mean something else
    finer = DiffusionPolicy(PolicyConfig(arch="unet_xattn", context=2, trunk_stride=16), task_meta(image_size=32))
    with pytest.raises(CheckpointError, match="trunk_stride 32 differ from this run's 16"):
        load_encoder_from(finer, ckpt)
    # weights of another arch under this config
    dit = DiffusionPolicy(PolicyConfig(arch="dit", context=2), task_meta(image_size=32))
    save_checkpoint(tmp_path / "dit", dit, {"train": {}}, step=0)
    (tmp_path / "dit" / "config.json").write_text((ckpt / "config.json").read_text())
    with pytest.raises(CheckpointError, match="does not match its config"):
        load_policy(tmp_path / "dit")


def test_not_safetensors_or_corrupt(ckpt, tmp_path):
    pkl = tmp_path / "model.pt"
    pkl.write_bytes(b"\x80\x04\x95 pickled")
    with pytest.raises(CheckpointError, match="pickle"):
        load_policy(pkl)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "missing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((ckpt / "config.json").read_text())
    with pytest.raises(CheckpointError, match="model.safetensors is missing"):
        load_policy(bad)
    (bad / "model.safetensors").write_bytes(b"garbage" * 10)
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(bad)
    (bad / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(bad)
    (bad / "config.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError, match="not an lcdp policy"):
        load_policy(bad)


def test_bad_flags(capsys, tmp_path):
    code, err = _cli(capsys, ["--dry-run", "--task", "push-t", "--past", "short:5", "--context", "2"])
    assert code == 2 and "short:5" in err
    code, err = _cli(capsys, ["--freeze-encoder", "--data", "x", "--out", str(tmp_path)])
    assert code == 2 and "--encoder-from" in err
