"""Mirroring a symmetric task into its other mode: the `Mirror` a TaskDef's `mirror` gives.

push-and-return reflects across its symmetry plane x = 0 (`planar_mirror`). The scene (table, markers, pusher, block) is symmetric under x -> -x, which maps the left spawn
marker onto the right one. A planar pose (x, y, yaw) reflects to (-x, y, -yaw); a square block's
yaw is only defined modulo 90 degrees, which the reflection respects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from lcdp.envs.pushing import PlanarInitialCondition

MIRRORED_MODE = {"left": "right", "right": "left"}


@dataclass(frozen=True)
class Mirror:
    """Reflections of one scene into its mirror image; each array function takes (T x) D arrays."""

    initial_condition: Callable
    action: Callable
    state: Callable
    proprio: Callable
_STATE_SIGNS = np.array([-1.0, 1.0, -1.0, -1.0, 1.0], dtype=np.float32)  # object x, y, yaw, pusher x, y
_XY_SIGNS = np.array([-1.0, 1.0], dtype=np.float32)


def mirror_state(state: np.ndarray) -> np.ndarray:
    """(T x) 5 privileged states: object x, y, yaw, pusher x, y."""
    return np.asarray(state, dtype=np.float32) * _STATE_SIGNS


def mirror_action(action: np.ndarray) -> np.ndarray:
    """(T x) 2 planar targets."""
    return np.asarray(action, dtype=np.float32) * _XY_SIGNS


def mirror_proprio(proprio: np.ndarray) -> np.ndarray:
    """(T x) 2 pusher positions."""
    return np.asarray(proprio, dtype=np.float32) * _XY_SIGNS


def mirror_initial_condition(ic: PlanarInitialCondition) -> PlanarInitialCondition:
    return PlanarInitialCondition(
        mode=MIRRORED_MODE[ic.mode],
        object_xy=(-ic.object_xy[0], ic.object_xy[1]),
        object_yaw=-ic.object_yaw,
        robot_xy=(-ic.robot_xy[0], ic.robot_xy[1]),
    )


def planar_mirror(scene) -> Mirror:
    """push-and-return's reflection x -> -x (the scene is not needed: its symmetry is fixed)."""
    return Mirror(mirror_initial_condition, mirror_action, mirror_state, mirror_proprio)
