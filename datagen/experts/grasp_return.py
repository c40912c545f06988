"""Scripted grasp-and-return expert: keyframes on the privileged state, smooth end-effector moves.

pick (approach, descend, close, squeeze, lift) -> carry down to just above the center -> lower
straight down -> release -> neutral -> wait -> descend onto the brick at the center -> close, squeeze
-> lift-and-carry back over its mat -> lower -> release.

Each move is one segment between two keyframes (end-effector pose and gripper opening) with a
minimum-jerk time scaling (position interpolated linearly, rotation by slerp), so velocity and
acceleration are zero at every keyframe. A segment may run its vertical part (z) and its
horizontal part (x, y and the rotation) over different windows of its duration: the move from the
center to neutral rises first and turns once the fingers are above the brick, the descent from
neutral onto the brick turns and aligns first and comes down last, and the carry back lifts first
and travels sideways a moment later, so each of those is one segment instead of two or three. A
segment is planned when the previous one ends, from the state observed then; segment durations
follow from average speeds, the window they run in and a minimum (the min-jerk peak is 1.875x the
average, which the speeds keep under the arm's joint-velocity limits). Grasps come from the
heuristic grasp generator (`datagen/experts/grasp_generator.py`). Both places are planned from the
brick-in-hand pose measured at the end of the carry before them, so the brick lands where it was
meant to.

Nothing the carry to the center did may survive the release: the carry arrives from +y or -y, and
whatever it leaves behind points the way it came. Planned from the pose measured after the lift (the
brick shifts in hand during the carry) and ending in a sideways deceleration, the brick landed about
0.1 mm further along its travel (left minus right, same seeds: -0.10 mm in y, 0.1 mrad in yaw), and
everything after the release follows the brick's pose, so that offset carried the side to the
re-grasp. So the carry ends 1 cm above the center with its last fifth straight down, and the lowering
and release are planned from the brick in hand measured there: the same seed in both modes now lands
within a few micrometres (README, "Grasp-and-return").

Nothing but memory tells the side: the brick's target pose at the center (offset and yaw) is drawn
from the controller's random generator independently of the mode, the neutral target is the
end-effector pose of q_neutral (the scene's controller reaches q_neutral itself in joint space
there), and the expert waits there a fixed number of frames after the arm has arrived.

Timing of the side gap (README, "Grasp-and-return"): the last frame that shows the side is the end of
the carry to the center's sideways part; the first side-dependent action is the start of the carry
back. Between them: the straight-down end of the carry, the lowering, release, the move to neutral
(close above the center), the rest there, the descent onto the brick, close and squeeze: about 4 s
at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from lcdp.datagen.experts.grasp_generator import GraspGenerator
from lcdp.envs.geometry import brick_pose_from_state, pose_to_vector, vector_to_pose

FULL = (0.0, 1.0)
PLAIN = (FULL, FULL, FULL)  # windows (x-y, z, rotation) of a straight move


@dataclass
class GraspExpertConfig:
    transit_speed: float = 0.35  # m/s, average over a free move
    carry_speed: float = 0.25  # m/s, average with the brick in hand
    turn_speed: float = 1.0  # rad/s, average over the window the rotation runs in (wrist-limited)
    min_move: float = 0.5  # s, shortest free move or carry
    pre_grasp_height: float = 0.06  # m above the grasp along the approach (the first pick)
    descend_time: float = 0.5
    close_time: float = 0.4
    squeeze_time: float = 0.1
    lift_height: float = 0.04  # m, straight up off the mat before the carry to the center
    lift_time: float = 0.4
    carry_height: float = 0.06  # m, brick bottom above the mat at the end of the carry back
    lower_time: float = 0.6
    drop_height: float = 0.0015  # m, the brick's bottom above the surface when let go
    release_time: float = 0.3  # (the brick has been lowered straight down onto the surface: the arm is still)
    retreat_height: float = 0.08
    retreat_time: float = 0.6
    open_margin: float = 0.02  # per side, opening beyond the brick before closing
    closed_width: float = 0.0  # commanded while holding (the fingers stop on the brick)
    center_offset: float = 0.02  # m, uniform per axis around the center region's middle
    center_yaw_deg: float = 45.0  # uniform in [-this, this], drawn independently of the mode
    wait_frames: int = 9  # frames held at neutral after the arm has arrived
    arrived_tolerance: float = 5e-4  # |proprio - neutral| (13-vector norm) that counts as arrived
    near_speed: float = 0.2  # m/s, average of the moves between neutral and the center (the elbow is bent there)
    release_width: float = 0.10  # m: let go this wide, so the fingers clear the brick's corners while turning
    # Windows (fractions of a segment) of its x-y, z and rotation parts.
    to_neutral: tuple = ((0.25, 1.0), (0.0, 0.85), (0.0, 1.0))  # rise first, sideways once clear of the brick
    onto_brick: tuple = ((0.0, 0.7), (0.1, 1.0), (0.0, 0.85))  # align first, come down last
    lift_and_carry: tuple = ((0.05, 1.0), (0.0, 0.4), (0.05, 1.0))  # lift first, sideways a moment later
    onto_center: tuple = ((0.0, 0.8), FULL, (0.0, 0.8))  # the carry to the center: sideways first, the last fifth straight down
    hover_height: float = 0.01  # m above the release pose at the end of the carry to the center
    lower_a_time: float = 0.3


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _in_window(t: float, window) -> float:
    a, b = window
    return _min_jerk((t - a) / (b - a))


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
    """A min-jerk move from (X0, w0) to (X1, w1) in `duration`; its x-y, z and rotation parts each run in
    their own window (fractions of the duration), the gripper over the whole of it."""

    def __init__(self, name: str, X0: RigidTransform, w0: float, X1: RigidTransform, w1: float, duration: float,
                 dt: float, windows=PLAIN):
        self.name = name
        self.p0, self.p1 = X0.translation().copy(), X1.translation().copy()
        self.q0 = X0.rotation().ToQuaternion().wxyz()
        self.q1 = X1.rotation().ToQuaternion().wxyz()
        self.w0, self.w1 = w0, w1
        self.windows = windows
        self.steps = max(1, int(round(duration / dt)))
        self.k = 0

    def next(self) -> tuple[RigidTransform, float]:
        """The target for the end of the coming period."""
        self.k += 1
        t = self.k / self.steps
        sxy, sz, srot = (_in_window(t, w) for w in self.windows)
        q = _slerp(self.q0, self.q1, srot)
        R = RotationMatrix(Quaternion(q / np.linalg.norm(q)))
        d = self.p1 - self.p0
        p = self.p0 + np.array([sxy * d[0], sxy * d[1], sz * d[2]])
        return RigidTransform(R, p), self.w0 + _min_jerk(t) * (self.w1 - self.w0)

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
        self.plan = ["pick_a", "carry_a", "place_a", "neutral", "wait", "pick_b", "carry_b", "place_b", "hold"]
        self.queue: list = []
        self.segment: Segment | None = None
        self.wait_left = None
        self.log: list[tuple[str, int]] = []
        self.frame = 0

    # ---- planning ------------------------------------------------------------------------------
    def _move(self, name, X1, w1, duration=None, speed=None, windows=PLAIN):
        """Queue a segment to (X1, w1); without a `duration`, as long as the average speeds need over
        the windows its parts run in (and at least `min_move`). The turn is timed by what the wrist
        must do: the rotation less the swing of the arm about the vertical through its base."""
        X0, w0 = self._queued_end()
        c = self.config
        if duration is None:
            p0, p1 = X0.translation(), X1.translation()
            swing = np.arctan2(p1[1], p1[0]) - np.arctan2(p0[1], p0[0])
            wrist = (X0.rotation().inverse() @ RotationMatrix.MakeZRotation(-swing) @ X1.rotation()).ToAngleAxis()
            lengths = [b - a for a, b in windows]
            speed = speed or c.transit_speed
            duration = max(c.min_move, np.linalg.norm(p1[:2] - p0[:2]) / speed / lengths[0],
                           abs(p1[2] - p0[2]) / speed / lengths[1], abs(wrist.angle()) / c.turn_speed / lengths[2])
        self.queue.append((name, X1, w1, duration, windows))

    def _queued_end(self):
        if self.queue:
            return self.queue[-1][1], self.queue[-1][2]
        return self.command

    def _plan_pick(self, obs, tag: str, seed: int, from_above: bool) -> None:
        """Grasp the brick; `from_above`: come down onto it in one segment from where the arm is (the
        re-grasp from neutral, straight above the center), else through a pre-grasp pose."""
        c = self.config
        X_WB = brick_pose_from_state(obs["state"])
        grasp = self.generator.best(X_WB, seed)
        X_grasp = grasp.X_WG
        if from_above:
            self._move(f"descend_{tag}", X_grasp, self.open_width, speed=c.near_speed, windows=c.onto_brick)
        else:
            pre = RigidTransform(X_grasp.rotation(), X_grasp.translation() - c.pre_grasp_height * X_grasp.rotation().col(2))
            self._move(f"pre_grasp_{tag}", pre, self.open_width, speed=c.near_speed)
            self._move(f"descend_{tag}", X_grasp, self.open_width, duration=c.descend_time)
        self._move(f"close_{tag}", X_grasp, c.closed_width, duration=c.close_time)
        self._move(f"squeeze_{tag}", X_grasp, c.closed_width, duration=c.squeeze_time)
        self.grasp = grasp

    def _place_pose(self, obs, target, surface_z: float) -> RigidTransform:
        """The grasp-frame pose that puts the brick in hand (as observed now) at planar pose `target`,
        `drop_height` above the surface at `surface_z`."""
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
                                    [target[0], target[1], surface_z + self.size[2] / 2 + self.config.drop_height])
        return X_WB_place @ X_GB.inverse()

    def _release(self, tag: str, X_place: RigidTransform) -> None:
        c = self.config
        self._move(f"release_{tag}", X_place, c.release_width, duration=c.release_time)

    def _next_stage(self, obs) -> None:
        c = self.config
        stage = self.plan.pop(0)
        self.log.append((stage, self.frame))
        if stage == "pick_a":
            self._plan_pick(obs, "a", self.grasp_seeds[0], from_above=False)
            X_grasp = self.grasp.X_WG
            self._move("lift_a", _up(X_grasp, c.lift_height), c.closed_width, duration=c.lift_time)
        elif stage == "carry_a":
            # Straight from above the mat down to just above the center: the brick clears the mat's
            # inner edge with centimetres to spare, and its last sideways motion is this segment's.
            X_place = self._place_pose(obs, self.center_target, self.scene.table_z)
            self._move("carry_a", _up(X_place, c.hover_height), c.closed_width, speed=c.carry_speed,
                       windows=c.onto_center)
        elif stage == "place_a":
            # Planned from the brick-in-hand pose measured at the end of the carry, so what the carry
            # did to the brick in hand (which depends on the direction it came from) does not land.
            X_place = self._place_pose(obs, self.center_target, self.scene.table_z)
            self._move("lower_a", X_place, c.closed_width, duration=c.lower_a_time)
            self._release("a", X_place)
        elif stage == "neutral":
            self._move("neutral", self.X_home, self.home_width, speed=c.near_speed, windows=c.to_neutral)
        elif stage == "wait":
            self.wait_left = c.wait_frames
        elif stage == "pick_b":
            self._plan_pick(obs, "b", self.grasp_seeds[1], from_above=True)
        elif stage == "carry_b":
            X_place = self._place_pose(obs, self.return_target, self.scene.mat_z)
            self._move("carry_b", _up(X_place, c.carry_height), c.closed_width, speed=c.carry_speed,
                       windows=c.lift_and_carry)
        elif stage == "place_b":
            # Planned from the brick-in-hand pose measured at the end of the carry.
            X_place = self._place_pose(obs, self.return_target, self.scene.mat_z)
            self._move("lower_b", X_place, c.closed_width, duration=c.lower_time)
            self._release("b", X_place)
            self._move("retreat_b", _up(X_place, c.retreat_height), self.open_width, duration=c.retreat_time)
        elif stage == "hold":
            self.plan.append("hold")

    # ---- acting --------------------------------------------------------------------------------
    def act(self, obs: dict) -> np.ndarray:
        while True:
            if self.segment is not None and not self.segment.done:
                self.command = self.segment.next()
                break
            if self.queue:
                name, X1, w1, duration, windows = self.queue.pop(0)
                X0, w0 = self.command
                self.segment = Segment(name, X0, w0, X1, w1, duration, self.dt, windows)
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


def run_until_segment(env, expert, seed, mode, segment, seen: list | None = None):
    """Roll the expert out until its first step of the named segment; returns the obs there (and
    appends every observation up to it to `seen`, if given)."""
    obs, _ = env.reset(seed=seed, mode=mode)
    expert.reset(env.initial_condition, np.random.default_rng([seed, 1]))
    while True:
        if seen is not None:
            seen.append(obs)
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
        obs = run_until_segment(env, expert, seed, mode, "neutral")
        if not env.monitor.has("center") or env.scene.places(obs)["held"]:
            raise RuntimeError(f"seed {seed} ({mode}): the brick was not released at the center")
        X = brick_pose_from_state(obs["state"])
        yaw = np.arctan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0])
        tx, ty, tyaw = expert.center_target
        out.append([*X.translation(), yaw, tx, ty, tyaw])
    return np.array(out)


def windows_before_carry_back(jobs, frames: int, task: str = "grasp-return") -> np.ndarray:
    """For (seed, mode) jobs: the `frames` observations (state then proprio per frame, n x frames x 30)
    ending at the first step of the carry back, the first action that depends on the side: what a
    T_o = `frames` policy sees when it must choose the mat. Module-level for a process pool."""
    import lcdp.envs

    env = lcdp.envs.make(task, cameras=False)
    expert = GraspReturnExpert(env.scene)
    out = []
    for seed, mode in jobs:
        seen: list = []
        run_until_segment(env, expert, seed, mode, "carry_b", seen)
        out.append(np.stack([np.concatenate([o["state"], o["proprio"]]) for o in seen[-frames:]]))
    return np.stack(out)


class CoinFlipGraspExpert(GraspReturnExpert):
    """The expert with its memory of the side replaced by a coin: it carries the brick back to the mat
    a fair coin from the controller's generator chose (at the same offset from that mat's center and
    the same yaw as where it came from), so what it returns to cannot depend on where the brick came
    from. A side-blind scripted "policy" for closed-loop checks."""

    def reset(self, ic, rng: np.random.Generator) -> None:
        super().reset(ic, rng)
        centers = self.scene.params["mat_centers"]
        coin = self.scene.spec.modes[int(rng.integers(2))]
        offset = np.asarray(ic.brick_xy) - np.asarray(centers[ic.mode])
        self.return_target = (centers[coin][0] + offset[0], centers[coin][1] + offset[1], float(ic.brick_yaw))


def closed_loop_records(jobs, coin: bool, task: str = "grasp-return") -> list[dict]:
    """For (seed, mode) jobs: each episode's outcome record (with its mode) under the expert, or under
    `CoinFlipGraspExpert` if `coin`. Module-level for a process pool."""
    import lcdp.envs
    from lcdp.datagen.rollout import run_episode

    env = lcdp.envs.make(task, cameras=False)
    expert = (CoinFlipGraspExpert if coin else GraspReturnExpert)(env.scene)
    return [{**run_episode(env, expert, seed=seed, mode=mode).outcome, "mode": mode} for seed, mode in jobs]
