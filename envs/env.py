"""A stepping API over a scene's diagram, the same for every task.

    env = lcdp.envs.make("push-return")
    obs, info = env.reset(seed=3, mode="left")
    while not info["done"]:
        obs, info = env.step(action)

`obs` holds `proprio` and `state` (float32) and, with cameras on, `overhead_image` and
`wrist_image` (uint8 H x W x 3). `info` holds the time, the step, the task monitor's outcome so far,
whether the episode is over and why, and how many actions were clipped to the workspace.
The diagram (`env.diagram`) stays available so other code can wire into the same scene.

A scene provides: `spec` (TaskSpec), `diagram` (input port `action`; output ports `proprio`,
`state` and, with `cameras`, `<camera>_image`), `plant`, `cameras`, `control_period`,
`sample_initial_condition(rng, mode)`, `set_initial_condition(root_context, ic)`,
`initial_action(ic)` (the action that holds the robot where it starts), `prepare_action(a)`
(returns the command sent to the diagram and whether it had to be clipped), `new_monitor(mode)`,
`update_monitor(monitor, t, obs)` and `robot_and_command(frames)` (for the memory gap).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from lcdp.envs.monitor import episode_outcome
from lcdp.envs.scene import rgb, scene_tick_offset


class InvalidActionError(ValueError):
    """An action that cannot be executed (wrong shape or non-finite)."""


class Env:
    def __init__(self, scene):
        self.scene = scene
        self.spec = scene.spec
        self.diagram = scene.diagram
        self.plant = scene.plant
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        # the policy ticks this long after each multiple of the period (envs.scene.tick_offset)
        self.tick_offset = scene_tick_offset(scene)
        self._action_port = self.diagram.GetInputPort("action")
        self._ports = {name: self.diagram.GetOutputPort(name) for name in ("proprio", "state")}
        if scene.cameras:
            for camera in self.spec.cameras:
                self._ports[f"{camera}_image"] = self.diagram.GetOutputPort(f"{camera}_image")
        self.monitor = None
        self.initial_condition = None
        self._step = 0
        self._clipped = 0

    @property
    def time(self) -> float:
        """The current tick's time, a whole number of control periods (the simulator's clock is
        `tick_offset` ahead of it)."""
        return self._step * self.scene.control_period

    def reset(self, seed: int | None = None, mode: str | None = None, initial_condition=None):
        """Start an episode from `initial_condition`, or one sampled from `seed` (and `mode`)."""
        if initial_condition is None:
            rng = np.random.default_rng(seed)
            mode = mode if mode is not None else self.spec.modes[int(rng.integers(len(self.spec.modes)))]
            initial_condition = self.scene.sample_initial_condition(rng, mode)
        self.initial_condition = initial_condition
        self.context.SetTime(0.0)
        self.diagram.SetDefaultContext(self.context)
        self.scene.set_initial_condition(self.context, initial_condition)
        self._action_port.FixValue(self.context, self.scene.initial_action(initial_condition))
        self.simulator.Initialize()
        self.monitor = self.scene.new_monitor(initial_condition.mode)
        self._step = 0
        self._clipped = 0
        obs = self.observe()
        self.scene.update_monitor(self.monitor, self.time, obs)
        return obs, self._info()

    def step(self, action):
        if self.monitor is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (self.spec.dims["action"],):
            raise InvalidActionError(
                f"step {self._step}: action has shape {np.shape(action)}, expected ({self.spec.dims['action']},)"
            )
        if not np.all(np.isfinite(a)):
            raise InvalidActionError(f"step {self._step}: action {a.tolist()} is not finite")
        command, was_clipped = self.scene.prepare_action(a)
        self._clipped += int(was_clipped)
        self._action_port.FixValue(self.context, command)
        self._step += 1
        self.simulator.AdvanceTo(self._step * self.scene.control_period + self.tick_offset)
        obs = self.observe()
        self.scene.update_monitor(self.monitor, self.time, obs)
        return obs, self._info()

    def observe(self) -> dict[str, np.ndarray]:
        obs = {}
        for name, port in self._ports.items():
            value = port.Eval(self.context)
            obs[name] = rgb(value) if name.endswith("_image") else np.asarray(value, dtype=np.float32)
        return obs

    def _info(self) -> dict:
        outcome = episode_outcome(self.monitor, self.time, self.spec.time_limit)
        return {
            "t": self.time,
            "step": self._step,
            "mode": self.initial_condition.mode,
            "clipped_actions": self._clipped,
            **outcome.to_record(),
            "done": outcome.done,
        }
