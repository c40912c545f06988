"""`lcdp report` on a small real run: the contact-offset table (expert row included), the per-checkpoint
loss-vs-success table joined with the run's metrics.csv, and `--label`."""

import csv
import json

import pytest

from lcdp.tests.helpers import run_lcdp


def lcdp(*args):
    return run_lcdp(*args, timeout=600, check=True).stdout


@pytest.fixture(scope="module")
def evaluations(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    lcdp("datagen", "grasp-return", "--n", "2", "--no-images", "--out", str(root / "data.zarr"), "--quiet")
    lcdp("train", "--data", str(root / "data.zarr"), "--obs", "state", "--preset", "tiny", "--steps", "4",
         "--batch-size", "4", "--warmup-steps", "1", "--val-every", "2", "--val-windows", "4",
         "--action-val-windows", "2", "--threads", "1", "--out", str(root / "run"))
    lcdp("eval", "grasp-return", "--ckpt", str(root / "run"), "--trials", "2", "--time-limit", "1",
         "--out", str(root / "eval"), "--quiet")
    lcdp("eval", "grasp-return", "--policy", "expert", "--trials", "2", "--out", str(root / "expert"), "--quiet")
    return root


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_report_writes_the_contact_offset_and_loss_vs_success_tables(evaluations, tmp_path):
    root = evaluations
    out = lcdp("report", str(root / "eval"), str(root / "expert"), "--out", str(tmp_path / "fig.png"),
               "--label", "run A", "--label", "scripted")
    assert "fig_contact_offset.md" in out and "fig_loss_vs_success.md" in out
    assert (tmp_path / "fig.png").exists() and (tmp_path / "fig_loss_vs_success.png").exists()

    offsets = _rows(tmp_path / "fig_contact_offset.csv")
    assert [(r["series"], r["T_o"]) for r in offsets] == [("expert scripted", ""), ("unet_xattn state run A", "2")]
    expert = json.loads((root / "expert" / "summary.json").read_text())["contact_offset_mm"]
    assert offsets[0]["contacts"] == "2" and float(offsets[0]["mean |offset| mm"]) == pytest.approx(expert["mean"])
    assert float(offsets[0]["median |offset| mm"]) == pytest.approx(expert["median"]) and expert["mean"] < 1.0

    table = _rows(tmp_path / "fig_loss_vs_success.csv")
    summary = json.loads((root / "eval" / "summary.json").read_text())
    assert sorted(r["checkpoint"] for r in table) == sorted(s["policy"] for s in summary["checkpoints"])
    assert len(table) == 3  # steps 2, 3, 4 (validated every 2 steps and at the 3 end steps)
    validation = {int(r["step"]): r for r in _rows(root / "run" / "metrics.csv") if r["val_loss"]}
    for row in table:
        assert float(row["val_loss"]) == pytest.approx(float(validation[int(row["step"])]["val_loss"]))
        assert float(row["action_mse"]) == pytest.approx(float(validation[int(row["step"])]["action_mse"]))
        assert row["trials"] == "2" and row["series"] == "unet_xattn state run A" and row["T_o"] == "2"
    # the success plot leaves the expert out (it has no context length)
    assert {r["series"] for r in _rows(tmp_path / "fig.csv")} == {"unet_xattn state run A"}


def test_label_count_must_fit_the_results(evaluations, tmp_path):
    root = evaluations
    result = run_lcdp("report", str(root / "eval"), str(root / "expert"), "--out", str(tmp_path / "f.png"),
                      "--label", "a", "--label", "b", "--label", "c", timeout=120)
    assert result.returncode == 2 and "--label given 3 times for 2 results" in result.stderr
    lcdp("report", str(root / "eval"), "--out", str(tmp_path / "g.png"))
    assert not (tmp_path / "g_contact_offset.csv").exists()  # no trial touched the brick: no table
    assert (tmp_path / "g_loss_vs_success.csv").exists()
