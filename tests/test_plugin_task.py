"""A task from outside the package: the example plugin, installed beside lcdp, through datagen -> train -> eval.

examples/lcdp_wide_push is copied to a temporary folder and pip-installed (non-editable) into a
temporary target that is put on PYTHONPATH; its entry point in the `lcdp.tasks` group adds the task
`push-return-wide` (push-and-return with the spawn markers 0.25 m from the center, from its own
scenario YAML and markers SDF). Nothing in lcdp names it. A plugin whose module raises on import
is reported by name and the built-in tasks keep working.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lcdp.datagen.dataset import Dataset
from lcdp.tests.helpers import run_lcdp

ROOT = Path(__file__).resolve().parents[1]
TASK = "push-return-wide"


def install(source: Path, target: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                           "--target", str(target), str(source)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def beside_lcdp(target: Path) -> dict:
    """The environment with `target` on PYTHONPATH, ahead of whatever lcdp is already importable."""
    paths = [str(target), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(paths))


def lcdp(env: dict, *args, check=True, timeout=300):
    return run_lcdp(*args, timeout=timeout, env=env, check=check)


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("plugin")
    source = tmp / "lcdp_wide_push"
    shutil.copytree(ROOT / "examples" / "lcdp_wide_push", source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    install(source, tmp / "site")
    return beside_lcdp(tmp / "site")


@pytest.fixture(scope="module")
def dataset(plugin_env, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wide") / "demos.zarr"
    lcdp(plugin_env, "datagen", TASK, "--n", "2", "--no-images", "--out", str(out), "--quiet")
    return out


@pytest.fixture(scope="module")
def run_dir(plugin_env, dataset) -> Path:
    out = dataset.parent / "run"
    lcdp(plugin_env, "train", "--data", str(dataset), "--obs", "state", "--preset", "tiny", "--context", "2",
         "--steps", "4", "--batch-size", "8", "--val-every", "4", "--val-windows", "8", "--action-val-windows", "2",
         "--threads", "1", "--out", str(out))
    return out


def test_the_plugin_task_is_listed_beside_the_built_in_ones(plugin_env):
    out = lcdp(plugin_env, "teleop", "--help").stdout
    assert TASK in out.split("positional arguments")[0]  # a choice of the task argument
    assert f"push-return, {TASK}" in out  # with the planar pusher's bindings


def test_datagen_writes_expert_demos_of_the_plugin_task_from_its_own_scenario(dataset):
    ds = Dataset(dataset)
    assert ds.attrs["task"] == TASK and ds.n_episodes == 2 and sorted(ds.modes()) == ["left", "right"]
    for i in range(ds.n_episodes):
        meta = ds.episode_meta(i)
        assert meta.task_success and meta.source == "scripted"
        x0 = ds.episode(i)["state"][0, 0]  # the block starts on its spawn marker, 0.25 m out (lcdp's: 0.15 m)
        assert abs(abs(x0) - 0.25) < 0.02, x0


def test_train_and_eval_carry_the_plugin_task(plugin_env, run_dir, tmp_path):
    config = json.loads((run_dir / "checkpoints" / "latest" / "config.json").read_text())
    assert config["task"]["task"] == TASK
    out = tmp_path / "eval"
    lcdp(plugin_env, "eval", TASK, "--ckpt", str(run_dir), "--trials", "2", "--time-limit", "3", "--threads", "1",
         "--out", str(out), "--quiet")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == TASK and {c["task"] for c in summary["checkpoints"]} == {TASK}
    # A memory task (its TaskDef says so, not its name) is scored with the three metrics.
    assert {"task_success", "manipulation_completion", "contextual_success"} <= set(summary["metrics"])


def test_a_plugin_that_fails_to_import_is_named_and_the_built_in_tasks_still_work(tmp_path):
    source = tmp_path / "broken"
    source.mkdir()
    (source / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=68"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "lcdp-broken-plugin"\nversion = "0.0.1"\n'
        '[project.entry-points."lcdp.tasks"]\nbroken-task = "lcdp_broken_plugin:TASK"\n'
        '[tool.setuptools]\npy-modules = ["lcdp_broken_plugin"]\n')
    (source / "lcdp_broken_plugin.py").write_text('raise RuntimeError("this plugin is broken on purpose")\n')
    install(source, tmp_path / "site")
    env = beside_lcdp(tmp_path / "site")
    out = tmp_path / "demos.zarr"
    proc = lcdp(env, "datagen", "push-return", "--n", "2", "--no-images", "--out", str(out), "--quiet")
    assert "task plugin 'broken-task'" in proc.stderr and "broken on purpose" in proc.stderr, proc.stderr
    ds = Dataset(out)
    assert ds.attrs["task"] == "push-return" and ds.n_episodes == 2
