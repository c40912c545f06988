"""The memory gap G of a demo, in policy frames (SPEC §3).

G is the number of frames between the last observation that still reveals the spawn side and the
first action that depends on it. For the memory tasks the side is hidden exactly while the robot
rests at its neutral configuration (the object sits at the center, placed independently of the
side), so:
  t_last = the last frame, before the robot leaves neutral, whose robot position is off neutral;
  t_dep  = the first action after t_last that commands a position off neutral;
  G = t_dep - t_last.
A policy whose context holds fewer than G + 1 frames cannot see the side when it must act on it.
"""

from __future__ import annotations

import numpy as np


def memory_gap(robot_positions: np.ndarray, commands: np.ndarray, neutral: np.ndarray, tol: float = 1e-3) -> int:
    """G for one demo. `robot_positions[t]` is observed at frame t; `commands[t]` is the action there.

    The wait is the last run of frames with both the robot and its command at neutral (a robot
    that also starts at neutral rests there once before the first manipulation).
    """
    robot_off = np.linalg.norm(robot_positions - neutral, axis=1) > tol
    command_off = np.linalg.norm(commands - neutral, axis=1) > tol
    rest = np.flatnonzero(~robot_off & ~command_off)
    if len(rest) == 0:
        raise ValueError("the demo never rests at the neutral configuration")
    start = end = int(rest[-1])
    while start > 0 and not robot_off[start - 1] and not command_off[start - 1]:
        start -= 1
    leaving = np.flatnonzero(command_off[end + 1 :])
    before = np.flatnonzero(robot_off[:start])
    if len(leaving) == 0 or len(before) == 0:
        raise ValueError("the demo does not arrive at and then leave the neutral configuration")
    return int(end + 1 + leaving[0]) - int(before[-1])


def summarize(gaps: list[int]) -> dict:
    g = np.asarray(gaps)
    return {"min": int(g.min()), "mean": float(g.mean()), "max": int(g.max()), "n": len(g)}
