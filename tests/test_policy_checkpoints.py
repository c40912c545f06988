"""list_checkpoints: one checkpoint, or every checkpoint a run kept (latest only when it adds a step)."""

import pytest
import torch

from lcdp.policy.checkpoint import CheckpointError, list_checkpoints, save_checkpoint
from lcdp.policy.config import PolicyConfig
from lcdp.policy.policy import DiffusionPolicy
from lcdp.policy.synthetic import task_meta

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def policy():
    return DiffusionPolicy(PolicyConfig(arch="unet_film", obs="state", context=2), task_meta())


def _save(policy, path, step):
    save_checkpoint(path, policy, {"train": {}}, step=step)
    return path


def test_a_checkpoint_folder_is_itself(policy, tmp_path):
    ck = _save(policy, tmp_path / "ck", 3)
    assert list_checkpoints(ck) == [ck]
    assert list_checkpoints(str(ck)) == [ck]


def test_a_run_lists_its_kept_checkpoints_and_latest_only_when_new(policy, tmp_path):
    run = tmp_path / "run"
    kept = [_save(policy, run / "checkpoints" / f"step_{s:07d}", s) for s in (8, 4)]
    _save(policy, run / "checkpoints" / "latest", 8)
    (run / "checkpoints" / "index.json").write_text("{}")
    assert list_checkpoints(run) == sorted(kept)
    _save(policy, run / "checkpoints" / "latest", 9)  # stopped after the last validation
    assert list_checkpoints(run) == sorted(kept) + [run / "checkpoints" / "latest"]
    assert list_checkpoints(run / "checkpoints") == list_checkpoints(run)  # the folder of checkpoints itself


def test_only_latest_and_no_checkpoint(policy, tmp_path):
    _save(policy, tmp_path / "run" / "checkpoints" / "latest", 2)
    assert list_checkpoints(tmp_path / "run") == [tmp_path / "run" / "checkpoints" / "latest"]
    (tmp_path / "empty").mkdir()
    for where in (tmp_path / "empty", tmp_path / "missing"):
        with pytest.raises(FileNotFoundError, match="no checkpoint"):
            list_checkpoints(where)
    bad = tmp_path / "bad"
    _save(policy, bad, 1)
    (bad / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        list_checkpoints(bad)
