"""Sweeps that chain stages: `groups`, `encoder_from`, the `past` and `verify` axes, and the shipped grids."""

import json
from pathlib import Path

import pytest
import yaml
from safetensors.numpy import load_file

from lcdp.eval.experiments.sweep import SweepConfig, cells, print_commands, run_sweep, units
from lcdp.policy.config import RunConfig

GRIDS = Path(__file__).resolve().parents[1] / "eval" / "experiments" / "sweeps"


def _chain(out, **groups):
    return {"task": "grasp-return", "out": str(out), "data": {"n": [2, 4]},
            "train": {"obs": "image", "context": [8], "policy": {"preset": "tiny"}, "train": {"steps": 4}},
            "groups": groups}


def _line_of(lines, name):
    return next(i for i, line in enumerate(lines) if f"/cells/{name}/train.yaml" in line or f"--cell {name}" in line)


@pytest.mark.parametrize("path", sorted(GRIDS.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_grid_expands_and_every_chain_resolves(tmp_path, path):
    config = SweepConfig.load(path)
    config.out = str(tmp_path)
    runs = units(config)
    order = list(runs)
    lines = print_commands(config, path)
    assert len(lines) == len(config.data.n) + len(runs)
    for name, unit in runs.items():
        first = unit[0]
        assert {c.name for c in unit} == {name} and len({c.verify for c in unit}) == len(unit)
        if first.encoder_from:  # the source exists, is an image run, trains (and prints) before its users
            assert first.encoder_from in runs and order.index(first.encoder_from) < order.index(name)
            assert _line_of(lines, first.encoder_from) < _line_of(lines, name)
            assert first.obs == "image" and runs[first.encoder_from][0].data == first.data
        if first.encoder_from and first.encoder_checkpoint == "latest":
            train = RunConfig.from_yaml(tmp_path / "cells" / name / "train.yaml").train
            assert train.freeze_encoder and train.encoder_from == str(
                tmp_path / "cells" / first.encoder_from / "train" / "checkpoints" / "latest")
    for cell in cells(config):
        if cell.verify:
            assert f"--verify {cell.verify}" in lines[_line_of(lines, cell.name)] or cell.encoder_checkpoint == "best"


def test_sources_come_first_whatever_the_group_order(tmp_path):
    config = SweepConfig.from_dict(_chain(tmp_path, late={"context": [12], "encoder_from": "middle"},
                                          middle={"context": [8], "encoder_from": "first"},
                                          first={"context": [2], "evaluate": False}))
    order = [name.split("-")[0] + name.split("-")[1] for name in units(config)]
    assert order.index("firstn2") < order.index("middlen2") < order.index("laten2")
    assert order.index("firstn4") < order.index("middlen4") < order.index("laten4")
    lines = print_commands(config)
    assert lines[0].startswith("lcdp datagen") and lines[1].startswith("lcdp datagen")
    assert "; lcdp eval" not in lines[_line_of(lines, "first-n2-unet_xattn-image-T2-fixed-s0")]  # evaluate: false
    for cell in cells(config):  # each cell takes the source with its own data scale
        if cell.encoder_from:
            assert f"-n{cell.data}-" in cell.encoder_from


@pytest.mark.parametrize("groups, message", [
    ({"a": {"encoder_from": "b"}, "b": {"encoder_from": "a"}}, "cycle"),
    ({"a": {"encoder_from": "a"}}, "cycle"),
    ({"a": {"encoder_from": "nowhere"}}, "neither a group"),
    ({"a": {"context": [2, 4]}, "b": {"encoder_from": "a"}}, "must match one cell"),
    ({"a": {"obs": "state"}, "b": {"encoder_from": "a"}}, "image policies"),
    ({"a": {"policy": {"preset": "paper"}}, "b": {"encoder_from": "a"}}, "resnet_width"),
    ({"a": {"evaluate": False}, "b": {"encoder_from": "a", "encoder_checkpoint": "best"}}, "evaluated"),
    ({"a": {"encoder_from": "x", "encoder_checkpoint": "newest"}, "x": {}}, "latest` or `best"),
    ({"a": {"verify": [1]}}, "verify"),
    ({"a-b": {}}, "group name"),
])
def test_bad_chains_are_refused_with_a_message(tmp_path, groups, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig.from_dict(_chain(tmp_path, **groups))


def test_past_and_verify_axes(tmp_path):
    grid = {"task": "push-return", "out": str(tmp_path), "data": {"n": [2]},
            "train": {"obs": "state", "context": [4, 12], "past": ["full", "short:8"], "policy": {"preset": "tiny"}},
            "eval": {"verify": [0, 5]}}
    config = SweepConfig.from_dict(grid)
    runs = units(config)
    # T_o = 4 is within short:8, so it predicts its full past either way: one run, not two
    assert sorted(runs) == ["n2-unet_xattn-state-T12-fixed-s0-pfull", "n2-unet_xattn-state-T12-fixed-s0-pshort8",
                            "n2-unet_xattn-state-T4-fixed-s0-pfull"]
    lines = print_commands(config)
    for name, unit in runs.items():
        line = lines[_line_of(lines, name)]
        assert line.count("lcdp train ") == 1 and line.count("lcdp eval ") == 2  # one training, two evaluations
        assert f"--out {tmp_path}/cells/{name}/eval-verify5 --quiet --resume --verify 5" in line
        assert RunConfig.from_yaml(tmp_path / "cells" / name / "train.yaml").policy.past == name.split("-p")[-1].replace(
            "short", "short:")
    with pytest.raises(ValueError, match="axis"):
        SweepConfig.from_dict({**grid, "train": {**grid["train"], "policy": {"past": "full"}}})


def test_a_frozen_encoder_chain_runs_source_first_and_keeps_its_encoder(tmp_path):
    """Stage 1 trains a short image policy (not evaluated), stage 2 freezes its encoder and is evaluated."""
    config = SweepConfig.from_dict({
        "task": "push-return", "out": str(tmp_path / "sweep"), "data": {"n": [2], "images": True},
        "train": {"obs": "image", "context": [2], "policy": {"preset": "tiny"},
                  "train": {"steps": 2, "batch_size": 2, "warmup_steps": 1, "val_windows": 2,
                            "action_val_windows": 1}, "threads": 1},
        "eval": {"trials": 1, "checkpoints": "latest", "time_limit": 0.5},
        "groups": {"denoiser": {"context": [4], "encoder_from": "encoder"},
                   "encoder": {"evaluate": False}}})
    table = run_sweep(config, progress=False)
    assert [c["cell"] for c in table["cells"]] == ["denoiser-n2-unet_xattn-image-T4-fixed-s0"]
    assert table["cells"][0]["frozen_encoder"] and "missing" not in table
    assert set(table["cells"][0]["seconds"]) == {"train", "eval"}  # each stage's wall time, recorded
    cells_dir = tmp_path / "sweep" / "cells"
    source = load_file(str(cells_dir / "encoder-n2-unet_xattn-image-T2-fixed-s0/train/checkpoints/latest/model.safetensors"))
    user = load_file(str(cells_dir / "denoiser-n2-unet_xattn-image-T4-fixed-s0/train/checkpoints/latest/model.safetensors"))
    encoder = [k for k in source if k.startswith("encoder.")]
    assert encoder and all((source[k] == user[k]).all() for k in encoder)  # copied, then frozen
    log = (cells_dir / "denoiser-n2-unet_xattn-image-T4-fixed-s0" / "log.txt").read_text()
    assert "encoder initialised from" in log and "frames encoded in" in log
    assert json.loads((tmp_path / "sweep" / "results.json").read_text())["cells"] == table["cells"]
    rows = (tmp_path / "sweep" / "success_vs_context_loss_vs_success.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("push-return,denoiser unet_xattn image frozen data 2,4,latest,2,")
    assert yaml.safe_load((tmp_path / "sweep" / "sweep_config.yaml").read_text())["task"] == "push-return"


def test_one_cell_waits_for_its_encoder_source(tmp_path):
    from lcdp.tests.helpers import run_lcdp

    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(_chain(tmp_path / "out", short={"context": [2]},
                                          long={"context": [8], "encoder_from": "short", "encoder_checkpoint": "best"})))
    lines = run_lcdp("sweep", str(path), "--print-commands", timeout=120, check=True).stdout.strip().splitlines()
    user = "long-n2-unet_xattn-image-T8-fixed-s0"
    line = lines[_line_of(lines, user)]
    assert line.endswith(f"--cell {user}") and line.startswith(f"lcdp sweep {path} --out ")
    assert _line_of(lines, "short-n2-unet_xattn-image-T2-fixed-s0") < _line_of(lines, user)
    early = run_lcdp("sweep", str(path), "--cell", user, timeout=120)
    assert early.returncode == 2 and "short-n2-unet_xattn-image-T2-fixed-s0, which has not finished" in early.stderr
    unknown = run_lcdp("sweep", str(path), "--cell", "nope", timeout=120)
    assert unknown.returncode == 2 and "--cell nope: no such cell" in unknown.stderr
