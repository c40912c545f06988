"""Per-demo analytics of recorded frames: the memory gap, the side gap, the finger contact offset.

Memory gap G: the number of frames between the last observation that still reveals the
spawn side and the first action that depends on it. For the memory tasks the side is hidden exactly
while the robot rests at its neutral configuration (the object sits at the center, placed
independently of the side), so:
  t_last = the last frame, before the robot leaves neutral, whose robot position is off neutral;
  t_dep  = the first action after t_last that commands a position off neutral;
  G = t_dep - t_last.
A policy whose context holds fewer than G + 1 frames cannot see the side when it must act on it.
For grasp-and-return the gap that counts is longer (`side_gap`).
"""

from __future__ import annotations

import numpy as np

from lcdp.envs.tasks import ARM
from lcdp.envs.geometry import brick_pose_from_state, extent_along, vector_to_pose


def final_rest(robot_positions: np.ndarray, commands: np.ndarray, neutral: np.ndarray,
               tol: float = 1e-3) -> tuple[int, int] | None:
    """(first, last) frame of the demo's final rest: the last run of frames in which both the robot
    and its command are at neutral (within `tol`); None if they never are. A robot that also starts
    at neutral rests there once before the first manipulation: that run is not the final one."""
    at_rest = ~_off_neutral(robot_positions, neutral, tol) & ~_off_neutral(commands, neutral, tol)
    frames = np.flatnonzero(at_rest)
    if len(frames) == 0:
        return None
    start = end = int(frames[-1])
    while start > 0 and at_rest[start - 1]:
        start -= 1
    return start, end


def _off_neutral(values: np.ndarray, neutral: np.ndarray, tol: float) -> np.ndarray:
    return np.linalg.norm(values - neutral, axis=1) > tol


def memory_gap_frames(robot_positions: np.ndarray, commands: np.ndarray, neutral: np.ndarray,
                      tol: float = 1e-3) -> tuple[int, int]:
    """(t_last, t_dep) of one demo (module docstring). `robot_positions[t]` is observed at frame t;
    `commands[t]` is the action there; the wait is the `final_rest`."""
    rest = final_rest(robot_positions, commands, neutral, tol)
    if rest is None:
        raise ValueError("the demo never rests at the neutral configuration")
    start, end = rest
    leaving = np.flatnonzero(_off_neutral(commands, neutral, tol)[end + 1 :])
    before = np.flatnonzero(_off_neutral(robot_positions, neutral, tol)[:start])
    if len(leaving) == 0 or len(before) == 0:
        raise ValueError("the demo does not arrive at and then leave the neutral configuration")
    return int(before[-1]), int(end + 1 + leaving[0])


def memory_gap(robot_positions: np.ndarray, commands: np.ndarray, neutral: np.ndarray, tol: float = 1e-3) -> int:
    """G for one demo: t_dep - t_last (`memory_gap_frames`)."""
    t_last, t_dep = memory_gap_frames(robot_positions, commands, neutral, tol)
    return t_dep - t_last


def summarize(gaps: list[int]) -> dict:
    g = np.asarray(gaps)
    return {"min": int(g.min()), "mean": float(g.mean()), "max": int(g.max()), "n": len(g)}


def first_contact_offset(scene, frames: dict, margin: float = 0.002) -> dict | None:
    """Where the fingers first touched the brick, relative to its center, in the contacted face.

    The first frame where the gripper, within 6 cm of the brick, has closed to the brick's extent
    along the closing axis (+ `margin`): the pads touch the faces there. The pads are centered on
    the grasp frame, so the contact location is the grasp frame's position relative to the brick's
    center, split into `lateral` (in the face, horizontal: along the brick's long axis for the usual
    grasp) and `vertical` (along the approach axis); `contact_offset` is |lateral| (the paper's
    measure: the expert grasps at the center of the long side), `contact_offset_norm` both together.
    """
    for t in range(len(frames["action"])):
        X_WB = brick_pose_from_state(frames["state"][t])
        X_WG, width = vector_to_pose(frames["proprio"][t])
        d = X_WG.translation() - X_WB.translation()
        x_G, z_G = X_WG.rotation().col(0), X_WG.rotation().col(2)
        if np.linalg.norm(d) > 0.06:
            continue
        if width <= extent_along(X_WB.rotation().matrix(), scene.brick_size, x_G) + margin:
            lateral = float(d @ X_WG.rotation().col(1))
            vertical = float(-(d @ z_G))  # + when the pads' center is above the brick's center
            return {"contact_offset": abs(lateral), "contact_offset_lateral": lateral,
                    "contact_offset_vertical": vertical, "contact_offset_norm": float(np.hypot(lateral, vertical)),
                    "contact_frame": t}
    return None


def side_gap_frames(scene, frames: dict, closed: float = 0.02, move: float = 5e-4) -> tuple[int, int] | None:
    """(t_shown, t_dep) for grasp-and-return: the last observation that shows the side (the last frame
    before the final rest at neutral in which the brick moved by more than `move`, i.e. the end of the
    carry to the center) and the first action after the rest that moves the closed gripper at all
    (commanded opening below `closed`, commanded position changed by more than a micrometre): the
    start of the carry back, the first action that depends on the side (its lift already does: the
    carry's duration, and so the lift's speed, depends on the mat it goes to). None if the demo has
    no such pair.

    An earlier version took the first commanded sideways step above `move` (0.5 mm), one or two
    frames into the carry: the frames before it then showed the lift and the first tenths of a
    millimetre toward the mat, which `lcdp dataset side-cue` read as a cue (K = 24: 0.67-0.70).

    Everything in between is side-independent by construction (lowering at the center, release,
    retreat, the move to neutral, the rest, the re-grasp at the center), so this gap is much longer
    than `memory_gap`'s G, which spans the rest alone. Both take the rest from `final_rest`."""
    robot, command, neutral = scene.robot_and_command(frames)
    rest = final_rest(robot, command, neutral)
    if rest is None:
        return None
    start, end = rest
    brick_xy = frames["state"][:, :2].astype(float)
    slid = np.linalg.norm(np.diff(brick_xy, axis=0), axis=1) > move  # slid[i]: the brick moved from i to i + 1
    shown = np.flatnonzero(slid[:start]) + 1
    t = np.arange(len(command))
    step = np.abs(np.diff(command[:, :3], axis=0, prepend=command[:1, :3])).max(axis=1)
    carrying = (t > end + 1) & (command[:, 12] < closed) & (step > 1e-6)
    side = np.flatnonzero(carrying)
    if len(shown) == 0 or len(side) == 0:
        return None
    return int(shown[-1]), int(side[0])


def side_gap(scene, frames: dict, closed: float = 0.02, move: float = 5e-4) -> int | None:
    """The memory gap that matters for grasp-and-return, in frames: t_dep - t_shown (`side_gap_frames`)."""
    pair = side_gap_frames(scene, frames, closed, move)
    return None if pair is None else pair[1] - pair[0]


def first_side_dependent_action(task, scene, frames: dict) -> int | None:
    """The frame of a memory-task demo's first action that depends on its mode: the carry back for an
    arm task (`side_gap_frames`), the departure from neutral for a pushing one (`memory_gap_frames`)."""
    if task.robot == ARM:
        pair = side_gap_frames(scene, frames)
        return None if pair is None else pair[1]
    return memory_gap_frames(*scene.robot_and_command(frames))[1]


def episode_analytics(task, scene, frames: dict) -> dict:
    """What datagen records in a successful demo's info: `memory_gap` for memory tasks and, for arm
    tasks, the side gap (`memory_gap_side`) and where the fingers first touched the object."""
    info: dict = {}
    if task.memory:
        info["memory_gap"] = memory_gap(*scene.robot_and_command(frames))
    if task.robot == ARM:
        contact = first_contact_offset(scene, frames)
        if contact is not None:
            info.update(contact)
        gap = side_gap(scene, frames)
        if gap is not None:
            info["memory_gap_side"] = gap
    return info
