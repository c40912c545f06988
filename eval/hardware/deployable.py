"""Which registered tasks have a hardware counterpart (`TaskDef.deployable`): the task argument of
`lcdp deploy` and `lcdp sim-robot`, and the refusal of every other task."""

from __future__ import annotations

import lcdp.envs
from lcdp.envs import TaskDef


def deployable_names() -> list[str]:
    return lcdp.envs.TASKS.names(lambda task: task.deployable)


def add_task_argument(parser, what: str) -> None:
    """The positional `task`, its choices (shown in --help) the deployable tasks of the registry."""
    names = deployable_names()
    parser.add_argument("task", metavar="{" + ",".join(names) + "}", help=f"{what} (a deployable task: "
                        f"an iiwa arm + Schunk WSG cell)")


def deployable_task(name: str, command: str) -> TaskDef:
    """The TaskDef of `name`; a clear ValueError for an unknown task or one with no hardware counterpart."""
    task = lcdp.envs.get_task(name)
    if not task.deployable:
        kind = "a planar pusher scene" if task.robot == lcdp.envs.PUSHER else "an arm task not marked deployable"
        raise ValueError(f"task {name!r} is {kind} with no hardware counterpart: `lcdp {command}` drives an iiwa "
                         f"arm + Schunk WSG over LCM (deployable tasks: {', '.join(deployable_names()) or 'none'})")
    return task
