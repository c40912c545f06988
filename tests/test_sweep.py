"""`lcdp sweep`: a two-cell grid end to end, skipping finished cells, and its printed commands."""

import json
import subprocess
import sys

import yaml


def lcdp(*args):
    proc = subprocess.run([sys.executable, "-m", "lcdp.cli", *args], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return proc.stdout


def _config(out):
    return {
        "task": "push-return",
        "out": str(out),
        "data": {"n": [2], "seed": 0, "images": False},
        "train": {"arch": ["unet_xattn"], "obs": "state", "preset": "tiny", "context": [2, 4], "steps": 20,
                  "batch_size": 8, "extra": ["--warmup-steps", "5", "--val-every", "10", "--threads", "1"]},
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


def test_example_grids_load_and_expand():
    """The shipped grids (eval/sweeps/*.yaml) parse, and each expands to datagen + one line per cell."""
    from pathlib import Path

    from lcdp.eval.sweep import SweepConfig, cells, print_commands

    grids = sorted((Path(__file__).resolve().parents[1] / "eval" / "sweeps").glob("*.yaml"))
    assert len(grids) >= 4
    for path in grids:
        config = SweepConfig.load(path)
        lines = print_commands(config)
        assert len(lines) == len(config.data.n) + len(cells(config)), path.name
        assert all(" --context " in line and "; lcdp eval " in line for line in lines[len(config.data.n):])
