"""Scenes as Drake diagrams and the task registry.

    lcdp.envs.TASKS            name -> TaskDef (built-in tasks, then `lcdp.tasks` entry-point plugins)
    lcdp.envs.get_task(name)   one TaskDef; an unknown name lists the known ones
    lcdp.envs.make(name)       an `Env` over the task's scene
"""

from __future__ import annotations

from lcdp.envs.tasks import ARM, POSITION_DIMS, PUSHER, TASKS, TaskDef, TeleopView, UnknownTask, get_task

__all__ = ["ARM", "PUSHER", "TASKS", "TaskDef", "TeleopView", "UnknownTask", "get_task", "make", "make_scene",
           "task_spec"]


def make_scene(task: str, *, cameras: bool = True, meshcat=None):
    return get_task(task).make_scene(cameras=cameras, meshcat=meshcat)


def make(task: str, *, cameras: bool = True, meshcat=None):
    """An `Env` for `task`; `cameras=False` skips rendering (state-only work is much faster)."""
    return get_task(task).make_env(cameras=cameras, meshcat=meshcat)


def task_spec(task: str):
    """The task's `TaskSpec` (read off its scene built without cameras; cached)."""
    return get_task(task).spec
