"""Per-robot-kind mapping from operator input to the task's action (the commanded target).

The target persists between steps: each key event nudges it by a fixed step, the gamepad moves it
at a speed proportional to the stick. `PlanarMapping` (`lcdp.envs.PUSHER` tasks): a 2-D xy target,
kept in the workspace and at most `max_lead` from the pusher so the pusher stops soon after the
keys are released. `ArmMapping` (`lcdp.envs.ARM` tasks): a 13-D end-effector target, xyz + row-major
rotation + gripper width; horizontal moves, up/down, yaw about the world z axis and a gripper
open/close toggle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcdp.envs import ARM
from lcdp.teleop import bindings as B
from lcdp.teleop.inputs import InputFrame

_SIGN = {"+": 1.0, "-": -1.0}
_AXIS = {"x": 0, "y": 1}


def _screen_to_world(frame: InputFrame, world: dict[str, str], step: float, speed_dt: float) -> np.ndarray:
    """xy displacement (m) from the four screen-direction nudges and the stick."""
    delta = np.zeros(2)
    for motion in (B.UP, B.DOWN, B.LEFT, B.RIGHT):
        sign, axis = world[motion][0], world[motion][1]
        delta[_AXIS[axis]] += _SIGN[sign] * step * frame.nudges.get(motion, 0)
    for motion, value in (("right", frame.analog.get("right", 0.0)), ("up", frame.analog.get("up", 0.0))):
        sign, axis = world[motion][0], world[motion][1]
        delta[_AXIS[axis]] += _SIGN[sign] * speed_dt * value
    return delta


@dataclass
class PlanarMapping:
    lo: np.ndarray
    hi: np.ndarray
    dt: float
    step: float = 0.005  # m per key event
    speed: float = 0.15  # m/s at full stick
    max_lead: float = 0.04  # m, how far the target may run ahead of the pusher

    @classmethod
    def for_scene(cls, scene) -> "PlanarMapping":
        return cls(np.asarray(scene.workspace.lo), np.asarray(scene.workspace.hi), scene.control_period)

    def update(self, target: np.ndarray, frame: InputFrame, obs: dict) -> np.ndarray:
        if frame.target is not None:
            return np.asarray(frame.target, dtype=float).copy()
        new = np.asarray(target, dtype=float) + _screen_to_world(frame, B.PLANAR_AXES, self.step, self.speed * self.dt)
        pusher = np.asarray(obs["proprio"][:2], dtype=float)
        lead = new - pusher
        dist = float(np.linalg.norm(lead))
        if dist > self.max_lead:
            new = pusher + lead / dist * self.max_lead
        return np.clip(new, self.lo, self.hi)

    def marker_xyz(self, target: np.ndarray) -> np.ndarray:
        return np.array([target[0], target[1], 0.0])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class ArmMapping:
    """13-D targets: p (3), R row-major (9), gripper width (1)."""

    dt: float
    open_width: float = 0.10
    closed_width: float = 0.0
    step: float = 0.005  # m per key event
    yaw_step: float = np.deg2rad(3.0)  # rad per key event
    speed: float = 0.15  # m/s at full stick
    yaw_rate: float = np.deg2rad(45.0)  # rad/s at full trigger
    max_lead: float = 0.05  # m, how far the target may run ahead of the measured gripper position
    lo: np.ndarray | None = None  # optional xyz box
    hi: np.ndarray | None = None

    @classmethod
    def for_scene(cls, scene) -> "ArmMapping":
        params = getattr(scene, "params", {}) or {}
        width_range = params.get("wsg_opening_range", [0.0, 0.11])
        box = params.get("workspace", {})
        lo = hi = None
        if all(k in box for k in ("x", "y", "z")):
            lo = np.array([box[k][0] for k in "xyz"], dtype=float)
            hi = np.array([box[k][1] for k in "xyz"], dtype=float)
        return cls(scene.control_period, open_width=float(params.get("wsg_home_opening", width_range[1])),
                   closed_width=float(width_range[0]), lo=lo, hi=hi)

    def update(self, target: np.ndarray, frame: InputFrame, obs: dict) -> np.ndarray:
        if frame.target is not None:
            return np.asarray(frame.target, dtype=float).copy()
        target = np.asarray(target, dtype=float)
        p, R, width = target[:3].copy(), target[3:12].reshape(3, 3), float(target[12])
        p[:2] += _screen_to_world(frame, B.ARM_AXES, self.step, self.speed * self.dt)
        p[2] += self.step * (frame.nudges.get(B.RAISE, 0) - frame.nudges.get(B.LOWER, 0))
        p[2] += self.speed * self.dt * frame.analog.get("raise", 0.0)
        proprio = obs.get("proprio") if isinstance(obs, dict) else None
        if proprio is not None and len(proprio) >= 3:
            lead = p - np.asarray(proprio[:3], dtype=float)
            dist = float(np.linalg.norm(lead))
            if dist > self.max_lead:
                p = np.asarray(proprio[:3], dtype=float) + lead / dist * self.max_lead
        if self.lo is not None:
            p = np.clip(p, self.lo, self.hi)
        yaw = self.yaw_step * (frame.nudges.get(B.YAW_PLUS, 0) - frame.nudges.get(B.YAW_MINUS, 0))
        yaw += self.yaw_rate * self.dt * frame.analog.get("yaw", 0.0)
        R = _rot_z(yaw) @ R
        if frame.commands.get(B.GRIPPER, 0) % 2 == 1:
            mid = 0.5 * (self.open_width + self.closed_width)
            width = self.closed_width if width > mid else self.open_width
        return np.concatenate([p, R.reshape(-1), [width]])

    def marker_xyz(self, target: np.ndarray) -> np.ndarray:
        return np.asarray(target[:3], dtype=float)


def mapping_for(robot: str, scene):
    """The mapping for a task's robot kind (`TaskDef.robot`), sized from its scene."""
    return ArmMapping.for_scene(scene) if robot == ARM else PlanarMapping.for_scene(scene)
