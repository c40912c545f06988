"""Scenes as Drake diagrams and the task registry: `make(task)` gives an `Env` over one of them."""

from __future__ import annotations

from typing import Callable

TASKS: dict[str, Callable] = {}


def register(name: str):
    def wrap(factory):
        TASKS[name] = factory
        return factory

    return wrap


@register("push-t")
def _push_t(cameras: bool = True, meshcat=None):
    from lcdp.envs.pushing import PushScene

    return PushScene("push_t", cameras=cameras, meshcat=meshcat)


@register("push-return")
def _push_return(cameras: bool = True, meshcat=None):
    from lcdp.envs.pushing import PushScene

    return PushScene("push_return", cameras=cameras, meshcat=meshcat)


@register("grasp-return")
def _grasp_return(cameras: bool = True, meshcat=None):
    from lcdp.envs.grasping import GraspScene

    return GraspScene("grasp_return", cameras=cameras, meshcat=meshcat)


def make_scene(task: str, *, cameras: bool = True, meshcat=None):
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return TASKS[task](cameras=cameras, meshcat=meshcat)


def make(task: str, *, cameras: bool = True, meshcat=None):
    """An `Env` for `task`; `cameras=False` skips rendering (state-only work is much faster)."""
    from lcdp.envs.env import Env

    return Env(make_scene(task, cameras=cameras, meshcat=meshcat))


def task_spec(task: str):
    """The task's `TaskSpec` (builds the scene without cameras)."""
    return make_scene(task, cameras=False).spec
