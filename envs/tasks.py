"""The task registry: everything a task is, in one place.

    import lcdp.envs
    task = lcdp.envs.get_task("push-return")      # a TaskDef
    env = task.make_env(cameras=False)
    task.spec.dims, task.modes, task.memory, task.robot

`TASKS` maps each task name to its `TaskDef` (a read-only mapping). The built-in tasks are complete without plugins; a
package installed beside lcdp adds tasks through the entry-point group `lcdp.tasks`, each entry's
object a `TaskDef`. Plugins load on the first lookup (not on import), so a plugin module may itself
import `lcdp.envs`, e.g. to derive its task from a built-in one:

    # my_tasks.py, with  [project.entry-points."lcdp.tasks"]  wide = "my_tasks:WIDE"
    import dataclasses, lcdp.envs
    WIDE = dataclasses.replace(lcdp.envs.TASKS["push-return"], name="push-return-wide",
                               scenario="/path/to/push_return_wide.yaml")

Words used across lcdp: a *task* is a `TaskDef` (this registry's entry) and is named by its string;
its `TaskSpec` is the task's shapes and rates (`task.spec`); a *mode* is one of the initial-condition
families a task mirrors between (`task.modes`); on the memory tasks the modes are the two sides the
object starts on, so evaluation outputs say *side* for a memory task's mode (origin side, returned side).

References to code (`scene`, `expert`, `mirror`) may be objects or "module:attribute" strings, which
are imported only when used: `import lcdp.envs` needs neither Drake nor torch.
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

ENTRY_POINT_GROUP = "lcdp.tasks"

PUSHER = "planar_pusher"  # a cylindrical pusher moving in the table plane (2-D actions)
ARM = "arm"  # a 7-joint arm with a parallel-jaw gripper (13-D end-effector actions)
ROBOTS = (PUSHER, ARM)
POSITION_DIMS = {PUSHER: 2, ARM: 3}  # the leading action entries that are a commanded position (m)


@dataclass(frozen=True)
class TeleopView:
    """How teleop shows a task in Meshcat: the camera's eye and target, and where the status light sits."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    status_light: tuple[float, float, float]


@dataclass(frozen=True)
class TaskDef:
    """One task. Built-in tasks are below; plugins add more (see the module docstring).

    name         the task's name on the command line and in datasets and checkpoints
    scene        the scene class (or "module:Class"), called as scene(scenario, name=, cameras=, meshcat=)
    scenario     a scenario name in lcdp's models/scenarios/, or the path of a scenario YAML
    robot        PUSHER or ARM: decides the teleop bindings and what can be deployed
    memory       a center-neutral-return memory task (three metrics) or not (task success only)
    expert       the scripted expert class (or "module:Class"), called with the scene; None: no expert
    mirror       a function of the scene (or "module:function") giving its `Mirror`; None: the task is
                 not mirror-symmetric and demos are not mirrored
    teleop_view  the Meshcat view for teleop
    deployable   `lcdp deploy` / `lcdp sim-robot` can run it against Drake's LCM drivers
    """

    name: str
    scene: Any
    scenario: str
    robot: str
    memory: bool
    teleop_view: TeleopView
    expert: Any = None
    mirror: Any = None
    deployable: bool = False
    description: str = ""

    def __post_init__(self):
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"a task needs a name, got {self.name!r}")
        if self.robot not in ROBOTS:
            raise ValueError(f"task {self.name!r}: robot {self.robot!r} is not one of {ROBOTS}")
        if self.deployable and self.robot != ARM:
            raise ValueError(f"task {self.name!r}: only arm tasks can be deployed")

    # ---- building -------------------------------------------------------------------------------
    def scenario_path(self) -> Path:
        from lcdp.models import scenario_path

        path = Path(self.scenario)
        return path if path.suffix else scenario_path(self.scenario)

    def make_scene(self, *, cameras: bool = True, meshcat=None):
        return resolve(self.scene)(self.scenario_path(), name=self.name, cameras=cameras, meshcat=meshcat)

    def make_env(self, *, cameras: bool = True, meshcat=None):
        from lcdp.envs.env import Env

        return Env(self.make_scene(cameras=cameras, meshcat=meshcat))

    def make_expert(self, scene):
        if self.expert is None:
            with_expert = ", ".join(name for name, t in TASKS.items() if t.expert is not None)
            raise ValueError(f"task {self.name!r} has no scripted expert (tasks with one: {with_expert})")
        return resolve(self.expert)(scene)

    def mirror_for(self, scene):
        """The scene's `Mirror` (reflections of initial conditions, actions, states), or None."""
        return None if self.mirror is None else resolve(self.mirror)(scene)

    # ---- facts ------------------------------------------------------------------------------------
    @property
    def spec(self):
        """The task's `TaskSpec` (dims, modes, rate, time limit), read off its scene built without cameras."""
        return _spec(self)

    @property
    def modes(self) -> tuple[str, ...]:
        """The spawn modes, read from the scenario file (no scene is built)."""
        return tuple(self.constants["modes"])

    @property
    def constants(self) -> dict:
        """The scenario file's `task:` block (modes, markers, thresholds, time limit...), read without Drake."""
        return dict(_task_block(str(self.scenario_path())))

    @property
    def has_expert(self) -> bool:
        return self.expert is not None


def resolve(ref: Any) -> Any:
    """An object, or the object a "module:attribute" string names."""
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    if not attr:
        raise ValueError(f"{ref!r} is not a 'module:attribute' reference")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


@lru_cache(maxsize=None)
def _spec(task: TaskDef):
    return task.make_scene(cameras=False).spec


@lru_cache(maxsize=None)
def _task_block(path: str) -> dict:
    """A scenario's `task:` block, read without Drake (its `!Tags` elsewhere in the file are skipped)."""
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    _Loader.add_multi_constructor("!", lambda *_: None)
    with open(path) as f:
        scenario = yaml.load(f, Loader=_Loader)
    task = scenario.get("task") if isinstance(scenario, dict) else None
    if not isinstance(task, dict):
        raise ValueError(f"{path}: a scenario needs a `task:` block of task constants")
    return task


# ---- the registry ---------------------------------------------------------------------------------
class TaskRegistry(Mapping):
    """name -> TaskDef: the built-in tasks, then the `lcdp.tasks` entry points, loaded on first lookup.

    A read-only mapping (a dict underneath); `register` adds a task at run time (tests, notebooks).
    """

    def __init__(self, *builtin: TaskDef):
        self._tasks = {task.name: task for task in builtin}
        self._plugins_loaded = False

    def _all(self) -> dict[str, TaskDef]:
        if not self._plugins_loaded:
            self._plugins_loaded = True
            self._load_plugins()
        return self._tasks

    def _load_plugins(self) -> None:
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                task = ep.load()
            except (Exception, SystemExit) as err:  # a broken plugin must not break lcdp for every other task
                warnings.warn(f"lcdp: task plugin {ep.name!r} ({ep.value}) failed to load: "
                              f"{type(err).__name__}: {err}", stacklevel=4)
                continue
            if not isinstance(task, TaskDef):
                warnings.warn(f"lcdp: task plugin {ep.name!r} ({ep.value}) is a {type(task).__name__}, "
                              "not a lcdp.envs.TaskDef; ignored", stacklevel=4)
            elif task.name in self._tasks:
                warnings.warn(f"lcdp: task plugin {ep.name!r} ({ep.value}) redefines task {task.name!r}; "
                              "ignored", stacklevel=4)
            else:
                self._tasks[task.name] = task

    def register(self, task: TaskDef) -> TaskDef:
        if not isinstance(task, TaskDef):
            raise TypeError(f"expected a TaskDef, got {type(task).__name__}")
        self._all()[task.name] = task
        return task

    def unregister(self, name: str) -> TaskDef:
        """Remove a task (one `register` added, in a test or a notebook); returns its TaskDef."""
        task = self[name]
        del self._tasks[name]
        return task

    def __getitem__(self, name: str) -> TaskDef:
        tasks = self._all()
        if name not in tasks:
            raise UnknownTask(name, list(tasks))
        return tasks[name]

    def __iter__(self):
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())

    def names(self, where: Callable[[TaskDef], bool] | None = None) -> list[str]:
        """Task names (for `--help` choices), optionally only those `where(task)` accepts."""
        return [name for name, task in self._all().items() if where is None or where(task)]


class UnknownTask(KeyError, ValueError):
    """A task name that is not registered (a ValueError, so the CLI reports it as a message)."""

    def __init__(self, name, known):
        self.name, self.known = name, list(known)
        super().__init__(name)

    def __str__(self) -> str:
        return f"unknown task {self.name!r}; known tasks: {', '.join(self.known)}"


_PUSHING_VIEW = TeleopView(eye=(0.0, -0.32, 0.62), target=(0.0, 0.0, 0.0), status_light=(0.40, 0.28, 0.03))
_ARM_VIEW = TeleopView(eye=(1.30, 0.0, 0.85), target=(0.45, 0.0, 0.05), status_light=(0.75, 0.38, 0.03))

TASKS = TaskRegistry(
    TaskDef("push-t", "lcdp.envs.pushing:PushTScene", "push_t", PUSHER, memory=False, teleop_view=_PUSHING_VIEW,
            expert="lcdp.datagen.experts.push_t:PushTExpert",
            description="push the T block onto its goal pose (>= 95% of the goal covered)"),
    TaskDef("push-return", "lcdp.envs.pushing:PushReturnScene", "push_return", PUSHER, memory=True,
            teleop_view=_PUSHING_VIEW, expert="lcdp.datagen.experts.push_return:PushReturnExpert",
            mirror="lcdp.envs.mirror:planar_mirror",
            description="push the block to the center, wait at neutral, push it back to the marker it came from"),
    TaskDef("grasp-return", "lcdp.envs.grasping:GraspScene", "grasp_return", ARM, memory=True,
            teleop_view=_ARM_VIEW, expert="lcdp.datagen.experts.grasp_return:GraspReturnExpert",
            mirror="lcdp.envs.mirror:arm_mirror", deployable=True,
            description="carry the brick to the center, wait at neutral, carry it back to the mat it came from"),
)


def get_task(name: str) -> TaskDef:
    """The TaskDef of `name`; an unknown name raises `UnknownTask` listing the known ones."""
    return TASKS[name]
