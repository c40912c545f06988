"""`lcdp sweep`: a two-cell grid end to end, skipping finished cells, and its printed commands; each cell's
training config written as a RunConfig."""

import json
import subprocess
import sys

import pytest
import yaml

from lcdp.eval.experiments.sweep import SweepConfig, cells, print_commands
from lcdp.policy.config import PolicyConfig, RunConfig, TrainConfig
from lcdp.tests.helpers import run_lcdp

def lcdp(*args):
    return run_lcdp(*args, timeout=900, check=True).stdout


def _config(out):
    return {
        "task": "push-return",
        "out": str(out),
        "data": {"n": [2], "seed": 0, "images": False},
        "train": {"arch": ["unet_xattn"], "obs": "state", "context": [2, 4],
                  "policy": {"preset": "tiny"},
                  "train": {"steps": 20, "batch_size": 8, "warmup_steps": 5, "val_every": 10}, "threads": 1},
        "eval": {"trials": 2, "checkpoints": "latest", "time_limit": 1.5, "batch": 2},
        "jobs": 2,  # both cells at once; the printed commands run them one after the other
    }


def test_two_cell_sweep_skips_finished_cells_and_matches_its_printed_commands(tmp_path):
    config = tmp_path / "sweep.yaml"
    config.write_text(yaml.safe_dump(_config(tmp_path / "a")))
    stdout = lcdp("sweep", str(config))
    table = json.loads(stdout.strip().splitlines()[-1])
    assert [(c["context"], c["arch"]) for c in table["cells"]] == [(2, "unet_xattn"), (4, "unet_xattn")]
    for cell in table["cells"]:
        assert cell["metrics"]["task_success"]["n"] == 2 and "contextual_success" in cell["metrics"]
    assert (tmp_path / "a" / "results.md").exists() and (tmp_path / "a" / "success_vs_context.png").exists()
    again = lcdp("sweep", str(config))
    assert "2 finished cells skipped" in again
    assert json.loads(again.strip().splitlines()[-1])["cells"] == table["cells"]

    # The same grid through its printed shell lines, then --collect.
    config_b = tmp_path / "sweep_b.yaml"
    config_b.write_text(yaml.safe_dump(_config(tmp_path / "b")))
    lines = lcdp("sweep", str(config_b), "--print-commands").strip().splitlines()
    assert len(lines) == 3 and lines[0].startswith("lcdp datagen") and "; lcdp eval" in lines[1]
    assert all(line.startswith("lcdp train --config ") for line in lines[1:])
    for line in lines:
        subprocess.run(line.replace("lcdp ", f"{sys.executable} -m lcdp.cli ", 1).replace(
            "; lcdp ", f"; {sys.executable} -m lcdp.cli "), shell=True, check=True, capture_output=True, timeout=900)
    collected = json.loads(lcdp("sweep", str(config_b), "--collect").strip().splitlines()[-1])
    assert [c["metrics"] for c in collected["cells"]] == [c["metrics"] for c in table["cells"]]
    for cell in ("n2-unet_xattn-state-T2-fixed-s0", "n2-unet_xattn-state-T4-fixed-s0"):
        final = [[json.loads(line)["final_state"] for line in (tmp_path / run / "cells" / cell / "eval" /
                                                               "trials.jsonl").read_text().splitlines()]
                 for run in ("a", "b")]
        assert final[0] == final[1]


def test_cell_train_yaml_is_the_run_config_the_grid_asks_for(tmp_path):
    grid = {"task": "push-return", "out": str(tmp_path), "data": {"n": [2]},
            "train": {"arch": "dit", "obs": "state", "context": [4, 12], "history": ["fixed", "progressive"],
                      "policy": {"preset": "tiny", "past": "short:8", "min_context": 2, "prediction_type": "sample"},
                      "train": {"steps": 30, "lr": "1e-3", "warmup_steps": 3}}}
    config = SweepConfig.from_dict(grid)
    lines = print_commands(config)
    assert len(lines) == 1 + 4
    for cell in cells(config):
        path = tmp_path / "cells" / cell.name / "train.yaml"
        assert f"lcdp train --config {path}; lcdp eval push-return " in "\n".join(lines)
        expected = RunConfig(
            policy=PolicyConfig(arch="dit", obs="state", context=cell.context, preset="tiny",
                                past="full" if cell.context <= 8 else "short:8",  # T_o <= K: all past actions
                                min_context=None if cell.history == "fixed" else 2, prediction_type="sample"),
            train=TrainConfig(data=str(tmp_path / "data" / "push-return-n2.zarr"), history=cell.history, seed=0,
                              steps=30, lr=0.001, warmup_steps=3, out=str(tmp_path / "cells" / cell.name / "train")))
        assert RunConfig.from_yaml(path) == expected, cell.name


@pytest.mark.parametrize("train, message", [
    ({"extra": ["--lr", "1e-3"]}, "train.train"),  # the old argv list
    ({"steps": 100}, "train.train"),  # a knob that moved into the overrides
    ({"train": {"stepz": 100}}, "stepz"),
    ({"train": {"seed": 3}}, "set by the sweep"),
    ({"policy": {"context": 8}}, "set by the sweep"),
    ({"train": {"steps": "many"}}, "expected int"),
    ({"train": {"lr": "fast"}}, "expected a number"),
    ({"policy": {"arch": "mlp"}}, "set by the sweep"),
    ({"arch": ["mlp"]}, "arch"),  # an axis value the policy config refuses
])
def test_bad_grids_are_refused_with_a_message(tmp_path, train, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig.from_dict({"task": "push-return", "out": str(tmp_path), "train": train})


# The shipped grids (eval/experiments/sweeps/*.yaml) are expanded, chains included, in test_sweep_chains.py.


def test_collect_shows_the_push_t_coverage_of_each_cell(tmp_path):
    from lcdp.eval.experiments.sweep import cell_folder, collect
    from lcdp.eval.metrics import rate

    config = SweepConfig.from_dict({"task": "push-t", "out": str(tmp_path), "data": {"n": [4]},
                                    "train": {"obs": "state", "context": [2, 20], "policy": {"preset": "tiny"}}})
    for cell, (k, final, score) in zip(cells(config), [(3, 0.71, 0.8), (1, 0.52, 0.6)]):
        summary = {"task": "push-t", "policy": "latest", "metrics": {"task_success": rate(k, 10)}, "per_mode": {},
                   "policy_info": {"kind": "checkpoint", "arch": cell.arch, "obs": cell.obs, "context": cell.context},
                   "coverage": {"n": 10, "final_mean": final, "max_mean": final, "threshold": 0.95, "score_mean": score}}
        (cell_folder(config, cell) / "eval").mkdir(parents=True)
        (cell_folder(config, cell) / "eval" / "summary.json").write_text(json.dumps(summary))
    table = collect(config)
    assert [c["coverage"]["final_mean"] for c in table["cells"]] == [0.71, 0.52]
    lines = (tmp_path / "results.md").read_text().splitlines()
    assert lines[0].endswith("| task success | mean coverage | score |")
    assert lines[2].endswith("| 0.71 | 0.8 |") and lines[3].endswith("| 0.52 | 0.6 |")
