"""The task registry: built-in tasks, their facts read off their scenes, tasks added at run time, bad input."""

import argparse
import dataclasses
import shutil

import numpy as np
import pytest


import lcdp.envs  # noqa: E402
from lcdp.datagen.cli import add_arguments  # noqa: E402
from lcdp.datagen.dataset import Dataset  # noqa: E402
from lcdp.datagen.generate import generate  # noqa: E402
from lcdp.datagen.rollout import run_episode  # noqa: E402
from lcdp.envs import ARM, PUSHER, TASKS, TaskDef, UnknownTask, get_task  # noqa: E402
from lcdp.envs.tasks import resolve  # noqa: E402
from lcdp.models import scenario_path  # noqa: E402

BUILT_IN_DIMS = {
    "push-t": {"proprio": 3, "action": 2, "state": 5},
    "push-return": {"proprio": 2, "action": 2, "state": 5},
    "grasp-return": {"proprio": 13, "action": 13, "state": 17},
}


@pytest.fixture
def push_return_copy(tmp_path):
    """push-and-return under another name, from a copy of its scenario file (what a plugin does)."""
    scenario = tmp_path / "my_push_return.yaml"
    shutil.copy(scenario_path("push_return"), scenario)
    return dataclasses.replace(TASKS["push-return"], name="my-push-return", scenario=str(scenario))


@pytest.fixture
def registered(push_return_copy):
    TASKS.register(push_return_copy)
    try:
        yield push_return_copy
    finally:
        TASKS.unregister(push_return_copy.name)


@pytest.mark.parametrize("name", sorted(BUILT_IN_DIMS))
def test_every_built_in_task_builds_its_scene_and_its_facts_come_from_it(name):
    task = get_task(name)
    scene = task.make_scene(cameras=False)
    assert scene.spec.name == name
    assert scene.spec.dims == BUILT_IN_DIMS[name]
    assert task.spec == scene.spec  # the registry's spec is the scene's
    assert task.modes == scene.spec.modes  # read from the YAML without building the scene
    for key, dim in scene.spec.dims.items():
        assert len(scene.spec.layout[key]) == dim
    assert task.robot == (ARM if scene.spec.dims["action"] == 13 else PUSHER)


@pytest.fixture
def without_expert():
    """push-T with no scripted expert, registered at run time."""
    task = TASKS.register(dataclasses.replace(TASKS["push-t"], name="push-t-by-hand", expert=None))
    try:
        yield task
    finally:
        TASKS.unregister(task.name)


def test_built_in_tasks_are_complete_and_datagen_offers_those_with_an_expert(without_expert):
    assert set(BUILT_IN_DIMS) <= set(TASKS)
    assert TASKS.names(lambda t: t.has_expert)[:3] == ["push-t", "push-return", "grasp-return"]
    assert without_expert.name not in TASKS.names(lambda t: t.has_expert)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert "{" + ",".join(TASKS.names(lambda t: t.has_expert)) + "}" in parser.format_usage()
    for name in TASKS.names(lambda t: t.has_expert):
        assert parser.parse_args([name]).task == name
    with pytest.raises(SystemExit):
        parser.parse_args([without_expert.name])


def test_a_task_derived_from_a_built_in_one_builds_its_scene_and_its_expert_succeeds(push_return_copy):
    task = push_return_copy
    scene = task.make_scene(cameras=False)
    assert scene.spec.name == "my-push-return" and task.spec.name == "my-push-return"
    assert task.modes == scene.spec.modes == ("left", "right")
    env = task.make_env(cameras=False)
    episode = run_episode(env, task.make_expert(env.scene), seed=3, mode="right")
    assert episode.task_success, episode.outcome
    assert task.mirror_for(env.scene) is not None


def test_register_then_look_up_and_unregister(registered):
    assert get_task("my-push-return") is registered
    assert "my-push-return" in TASKS and "my-push-return" in TASKS.names()
    assert lcdp.envs.task_spec("my-push-return").name == "my-push-return"
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(["my-push-return"]).task == "my-push-return"
    with pytest.raises(TypeError, match="TaskDef"):
        TASKS.register({"name": "not-a-task"})


def test_unknown_task_is_a_value_error_naming_the_known_ones():
    with pytest.raises(UnknownTask) as err:
        get_task("push-x")
    assert isinstance(err.value, ValueError)
    message = str(err.value)
    assert "push-x" in message and all(name in message for name in BUILT_IN_DIMS)
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        TASKS.unregister("nope")


def test_bad_task_definitions_are_refused():
    base = TASKS["push-return"]
    with pytest.raises(ValueError, match="robot 'hexapod'"):
        dataclasses.replace(base, robot="hexapod")
    with pytest.raises(ValueError, match="only arm tasks can be deployed"):
        dataclasses.replace(base, deployable=True)
    with pytest.raises(ValueError, match="needs a name"):
        dataclasses.replace(base, name="")
    dataclasses.replace(TASKS["grasp-return"], name="arm-ok", deployable=True)  # an arm task may be deployed


def test_a_scenario_without_a_task_block_is_a_clear_error(tmp_path):
    text = scenario_path("push_return").read_text()
    scenario = tmp_path / "no_task.yaml"
    scenario.write_text(text[: text.index("\ntask:")] + "\n")
    task = dataclasses.replace(TASKS["push-return"], name="no-task", scenario=str(scenario))
    with pytest.raises(ValueError, match="needs a `task:` block"):
        task.make_scene(cameras=False)
    with pytest.raises(ValueError, match="needs a `task:` block"):
        _ = task.modes
    with pytest.raises(FileNotFoundError):
        dataclasses.replace(task, scenario=str(tmp_path / "missing.yaml")).make_scene(cameras=False)


def test_references_resolve_and_a_reference_without_a_colon_is_refused():
    assert resolve("lcdp.envs.tasks:TaskDef") is TaskDef
    assert resolve(TaskDef) is TaskDef
    with pytest.raises(ValueError, match="module:attribute"):
        resolve("no_colon")


def test_a_task_without_an_expert_is_refused_by_datagen(tmp_path, without_expert):
    with pytest.raises(ValueError, match="no scripted expert.*push-return"):
        generate(without_expert.name, 2, tmp_path / "t.zarr", progress=False)
    assert not (tmp_path / "t.zarr").exists()


def test_datagen_of_a_registered_task_writes_a_dataset_under_its_name(registered, tmp_path):
    """The worker process gets the TaskDef itself: a fresh process's registry has no run-time tasks."""
    out = tmp_path / "mine.zarr"
    summary = generate("my-push-return", 2, out, images=False, progress=False)
    assert summary["task"] == "my-push-return" and summary["episodes_per_mode"] == {"left": 1, "right": 1}
    # the same scene and expert as the built-in task: the same demos, so the same memory gap
    assert summary["memory_gap"] == generate("push-return", 2, tmp_path / "builtin.zarr", images=False,
                                             progress=False)["memory_gap"]
    ds = Dataset(out)
    assert ds.task == "my-push-return" and ds.attrs["task"] == "my-push-return"
    assert ds.attrs["dims"] == BUILT_IN_DIMS["push-return"] and ds.attrs["modes"] == ["left", "right"]
    assert ds.keys == ("proprio", "action", "state")
    assert all(ds.episode_meta(i).task_success for i in range(ds.n_episodes))
    assert np.all(np.isfinite(ds.array("state")[:]))
