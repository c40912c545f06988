"""Scripted grasp-and-return expert: keyframes on the privileged state, smooth end-effector moves.

pick (pre-grasp, descend, close, lift) -> carry -> place at the center -> release -> retreat ->
neutral -> wait -> pick at the center -> carry -> place on the mat it came from -> release.

Each move is one segment between two keyframes (end-effector pose and gripper opening) with a
minimum-jerk time scaling (position interpolated linearly, rotation by slerp), so velocity and
acceleration are zero at every keyframe; a segment is planned when the previous one ends, from
the state observed then. Grasps come from the heuristic grasp generator
(`datagen/experts/grasp_generator.py`). The place poses are planned from the brick-in-hand pose measured
after the lift, so the brick lands where it was meant to.

Nothing but memory tells the side: the brick's target pose at the center (offset and yaw) is drawn
from the controller's random generator independently of the mode, the neutral target is the
end-effector pose of q_neutral (the scene's controller reaches q_neutral itself in joint space
there), and the expert waits there a fixed number of frames after the arm has arrived.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from lcdp.datagen.experts.grasp_generator import GraspGenerator
from lcdp.envs.geometry import brick_pose_from_state, pose_to_vector, vector_to_pose


@dataclass
class GraspExpertConfig:
    transit_speed: float = 0.35  # m/s, average over a free move
    carry_speed: float = 0.22  # m/s, average with the brick in hand
    turn_speed: float = 1.0  # rad/s, average (min-jerk peak 1.9: under the wrist's limit)
    min_move: float = 0.5  # s, shortest segment
    pre_grasp_height: float = 0.07  # m above the grasp along the approach
    descend_time: float = 0.5
    close_time: float = 0.4
    squeeze_time: float = 0.2
    lift_height: float = 0.05
    lift_time: float = 0.5
    carry_height: float = 0.10  # m, brick bottom above the surface while carried
    lower_time: float = 0.8
    drop_height: float = 0.0015  # m, the brick's bottom above the surface when let go
    release_time: float = 0.5
    retreat_height: float = 0.08
    retreat_time: float = 0.6
    open_margin: float = 0.02  # per side, opening beyond the brick before closing
    closed_width: float = 0.0  # commanded while holding (the fingers stop on the brick)
    center_offset: float = 0.02  # m, uniform per axis around the center region's middle
    center_yaw_deg: float = 45.0  # uniform in [-this, this], drawn independently of the mode
    wait_frames: int = 9  # frames held at neutral after the arm has arrived
    arrived_tolerance: float = 5e-4  # |proprio - neutral| (13-vector norm) that counts as arrived


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    d = float(q0 @ q1)
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


class Segment:
    def __init__(self, name: str, X0: RigidTransform, w0: float, X1: RigidTransform, w1: float, duration: float, dt: float):
        self.name = name
        self.p0, self.p1 = X0.translation().copy(), X1.translation().copy()
        self.q0 = X0.rotation().ToQuaternion().wxyz()
        self.q1 = X1.rotation().ToQuaternion().wxyz()
        self.w0, self.w1 = w0, w1
        self.X1, self.w1 = X1, w1
        self.steps = max(1, int(round(duration / dt)))
        self.k = 0

    def next(self) -> tuple[RigidTransform, float]:
        """The target for the end of the coming period."""
        self.k += 1
        s = _min_jerk(self.k / self.steps)
        q = _slerp(self.q0, self.q1, s)
        R = RotationMatrix(Quaternion(q / np.linalg.norm(q)))
        return RigidTransform(R, self.p0 + s * (self.p1 - self.p0)), self.w0 + s * (self.w1 - self.w0)

    @property
    def done(self) -> bool:
        return self.k >= self.steps


def _up(X: RigidTransform, dz: float) -> RigidTransform:
    return RigidTransform(X.rotation(), X.translation() + [0, 0, dz])


def _wrap_full_turn(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


class GraspReturnExpert:
    """Call `reset(initial_condition, rng)` once per episode, then `act(obs)` every policy step."""

    def __init__(self, scene, config: GraspExpertConfig | None = None):
        self.scene = scene
        self.config = config or GraspExpertConfig()
        self.dt = scene.control_period
        self.size = scene.brick_size
        self._mat_bounds = [m.bounds for m in scene.mats.values()]  # axis-aligned rectangles
        self.generator = GraspGenerator(self.size, support_height=self._support_height)
        self.X_home = scene.X_home
        self.home_width = scene.home_width
        self.open_width = min(scene.width_range[1], float(self.size.min()) + 2 * self.config.open_margin)

    def _support_height(self, x: float, y: float) -> float:
        on_mat = any(b[0] <= x <= b[2] and b[1] <= y <= b[3] for b in self._mat_bounds)
        return self.scene.mat_z if on_mat else self.scene.table_z

    # ---- episode -----------------------------------------------------------------------------
    def reset(self, ic, rng: np.random.Generator) -> None:
        c = self.config
        self.ic = ic
        center = np.array(self.scene.params["center_region"]["center"], dtype=float)
        # Drawn in a fixed order from the controller's generator: the same for both modes.
        self.center_target = (center[0] + rng.uniform(-c.center_offset, c.center_offset),
                              center[1] + rng.uniform(-c.center_offset, c.center_offset),
                              float(np.deg2rad(rng.uniform(-c.center_yaw_deg, c.center_yaw_deg))))
        self.grasp_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=2)]
        self.return_target = (ic.brick_xy[0], ic.brick_xy[1], float(ic.brick_yaw))
        self.command = (self.scene.ik.fk(np.asarray(ic.q_arm, dtype=float)), float(ic.gripper_width))
        self.plan = ["pick_a", "place_a", "neutral", "wait", "pick_b", "place_b", "hold"]
        self.queue: list = []
        self.segment: Segment | None = None
        self.wait_left = None
        self.log: list[tuple[str, int]] = []
        self.frame = 0

    # ---- planning ------------------------------------------------------------------------------
    def _move(self, name, X1, w1, duration=None, speed=None):
        X0, w0 = self._queued_end()
        c = self.config
        if duration is None:
            d = np.linalg.norm(X1.translation() - X0.translation())
            angle = (X0.rotation().inverse() @ X1.rotation()).ToAngleAxis().angle()
            duration = max(c.min_move, d / (speed or c.transit_speed), abs(angle) / c.turn_speed)
        self.queue.append((name, X1, w1, duration))

    def _queued_end(self):
        if self.queue:
            return self.queue[-1][1], self.queue[-1][2]
        return self.command

    def _plan_pick(self, obs, tag: str, seed: int) -> None:
        c = self.config
        X_WB = brick_pose_from_state(obs["state"])
        grasp = self.generator.best(X_WB, seed)
        X_grasp = grasp.X_WG
        pre = RigidTransform(X_grasp.rotation(), X_grasp.translation() - c.pre_grasp_height * X_grasp.rotation().col(2))
        self._move(f"pre_grasp_{tag}", pre, self.open_width)
        self._move(f"descend_{tag}", X_grasp, self.open_width, duration=c.descend_time)
        self._move(f"close_{tag}", X_grasp, c.closed_width, duration=c.close_time)
        self._move(f"squeeze_{tag}", X_grasp, c.closed_width, duration=c.squeeze_time)
        self._move(f"lift_{tag}", _up(X_grasp, c.lift_height), c.closed_width, duration=c.lift_time)
        self.grasp = grasp

    def _plan_place(self, obs, tag: str, target, surface_z: float) -> None:
        """Carry the brick so that it lands at planar pose `target` on the surface at `surface_z`."""
        c = self.config
        X_WB = brick_pose_from_state(obs["state"])
        X_WG, _ = vector_to_pose(obs["proprio"])
        X_GB = X_WG.InvertAndCompose(X_WB)
        yaw_now = float(RollPitchYaw(X_WB.rotation()).yaw_angle())
        # The brick is symmetric under a half turn: of the two equivalent target yaws take the one
        # that leaves the gripper's closing axis within a quarter turn of its home direction (+y),
        # so the wrist (joint 7) never nears its limits.
        x_G = X_WG.rotation().col(0)
        gripper_yaw = float(np.arctan2(x_G[1], x_G[0]) - np.pi / 2)
        yaw = min((target[2] + k * np.pi for k in (-1, 0, 1, 2)),
                  key=lambda y: abs(_wrap_full_turn(gripper_yaw + _wrap_full_turn(y - yaw_now))))
        yaw = yaw_now + _wrap_full_turn(yaw - yaw_now)
        X_WB_place = RigidTransform(RollPitchYaw(0, 0, yaw),
                                    [target[0], target[1], surface_z + self.size[2] / 2 + c.drop_height])
        X_place = X_WB_place @ X_GB.inverse()
        above = _up(X_place, c.carry_height)
        self._move(f"carry_{tag}", above, c.closed_width, speed=c.carry_speed)
        self._move(f"lower_{tag}", X_place, c.closed_width, duration=c.lower_time)
        self._move(f"release_{tag}", X_place, self.open_width, duration=c.release_time)
        self._move(f"retreat_{tag}", _up(X_place, c.retreat_height), self.open_width, duration=c.retreat_time)

    def _next_stage(self, obs) -> None:
        stage = self.plan.pop(0)
        self.log.append((stage, self.frame))
        if stage == "pick_a":
            self._plan_pick(obs, "a", self.grasp_seeds[0])
        elif stage == "place_a":
            self._plan_place(obs, "a", self.center_target, self.scene.table_z)
        elif stage == "neutral":
            self._move("neutral", self.X_home, self.home_width)
        elif stage == "wait":
            self.wait_left = self.config.wait_frames
        elif stage == "pick_b":
            self._plan_pick(obs, "b", self.grasp_seeds[1])
        elif stage == "place_b":
            self._plan_place(obs, "b", self.return_target, self.scene.mat_z)
        elif stage == "hold":
            self.plan.append("hold")

    # ---- acting --------------------------------------------------------------------------------
    def act(self, obs: dict) -> np.ndarray:
        while True:
            if self.segment is not None and not self.segment.done:
                self.command = self.segment.next()
                break
            if self.queue:
                name, X1, w1, duration = self.queue.pop(0)
                X0, w0 = self.command
                self.segment = Segment(name, X0, w0, X1, w1, duration, self.dt)
                continue
            self.segment = None
            if self.wait_left is not None:
                arrived = np.linalg.norm(np.asarray(obs["proprio"], dtype=float) - self.scene.neutral_vector)
                if arrived <= self.config.arrived_tolerance or self.wait_left < self.config.wait_frames:
                    self.wait_left -= 1
                if self.wait_left >= 0:
                    self.command = (self.X_home, self.home_width)
                    break
                self.wait_left = None
            if self.plan == ["hold"]:
                break
            self._next_stage(obs)
        self.frame += 1
        X, w = self.command
        return pose_to_vector(X, w)


def run_until_segment(env, expert, seed, mode, segment):
    """Roll the expert out until its first step of the named segment; returns the obs there."""
    obs, _ = env.reset(seed=seed, mode=mode)
    expert.reset(env.initial_condition, np.random.default_rng([seed, 1]))
    while True:
        action = expert.act(obs)
        if expert.segment is not None and expert.segment.name == segment:
            return obs
        obs, info = env.step(action)
        if info["done"]:
            raise RuntimeError(f"seed {seed} ({mode}): the episode ended before segment {segment!r}")


def release_poses(jobs, task: str = "grasp-return") -> np.ndarray:
    """For (seed, mode) jobs: the brick's pose once the expert has let it go at the center, and the
    center target it aimed for (x, y, z, yaw, target x, y, yaw per row). A module-level function so
    a process pool can run it (the side-independence check of the center pose)."""
    import lcdp.envs

    env = lcdp.envs.make(task, cameras=False)
    expert = GraspReturnExpert(env.scene)
    out = []
    for seed, mode in jobs:
        # The brick has been let go at the center (the release ramp is over; it rests there).
        obs = run_until_segment(env, expert, seed, mode, "retreat_a")
        if not env.monitor.has("center") or env.scene.places(obs)["held"]:
            raise RuntimeError(f"seed {seed} ({mode}): the brick was not released at the center")
        X = brick_pose_from_state(obs["state"])
        yaw = np.arctan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0])
        tx, ty, tyaw = expert.center_target
        out.append([*X.translation(), yaw, tx, ty, tyaw])
    return np.array(out)
