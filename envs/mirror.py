"""Mirroring a symmetric task into its other mode: the `Mirror` a TaskDef's `mirror` gives.

push-and-return reflects across its symmetry plane x = 0 (`planar_mirror`). The scene (table,
markers, pusher, block) is symmetric under x -> -x, which maps the left spawn marker onto the right
one. A planar pose (x, y, yaw) reflects to (-x, y, -yaw); a square block's yaw is only defined modulo
90 degrees, so the reflection writes it as 2 yaw0 - yaw, the same orientation, where yaw0 is the
block's nominal yaw on the spawn markers (the scenario's `spawn_yaw_deg`, itself a mirror image
modulo 90 degrees): mirrored demos then report the yaw the scene's own demos of that mode do (near
45 degrees in scene version 2, not near -45).

grasp-and-return reflects across y = 0 (`arm_mirror`), the plane through the arm's base between the
mats. With S = diag(1, -1, 1): a position p -> S p; arm joints q -> signs * q (the scenario's
`mirror_joint_signs`: the joints about axes in the plane keep their angle, the others change sign),
and then the forward kinematics of the mirrored joints is the mirrored end-effector pose, position
S p and rotation S R F, where F flips the gripper's closing axis (the reflection of a right-handed
frame is left-handed; the two-finger gripper is the same under that flip). F is read off the
scene's own kinematics. The gripper opening is unchanged. The brick is a box, symmetric about its
own planes, so its rotation reflects as S R S (a yaw psi -> -psi).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from lcdp.envs.grasping import GraspInitialCondition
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


def mirror_state(state: np.ndarray, *, yaw0: float) -> np.ndarray:
    """(T x) 5 privileged states: object x, y, yaw, pusher x, y; the yaw reflects about `yaw0`, the
    block's nominal yaw on the spawn markers (rad)."""
    out = np.asarray(state, dtype=np.float32) * _STATE_SIGNS
    out[..., 2] += np.float32(2 * yaw0)
    return out


def mirror_action(action: np.ndarray) -> np.ndarray:
    """(T x) 2 planar targets."""
    return np.asarray(action, dtype=np.float32) * _XY_SIGNS


def mirror_proprio(proprio: np.ndarray) -> np.ndarray:
    """(T x) 2 pusher positions."""
    return np.asarray(proprio, dtype=np.float32) * _XY_SIGNS


def mirror_initial_condition(ic: PlanarInitialCondition, *, yaw0: float) -> PlanarInitialCondition:
    return PlanarInitialCondition(
        mode=MIRRORED_MODE[ic.mode],
        object_xy=(-ic.object_xy[0], ic.object_xy[1]),
        object_yaw=2 * yaw0 - ic.object_yaw,
        robot_xy=(-ic.robot_xy[0], ic.robot_xy[1]),
    )


def planar_mirror(scene) -> Mirror:
    """push-and-return's reflection x -> -x, the block's yaw about its nominal yaw on the spawn markers."""
    yaw0 = float(np.deg2rad(scene.params.get("spawn_yaw_deg", 0.0)))
    return Mirror(partial(mirror_initial_condition, yaw0=yaw0), mirror_action, partial(mirror_state, yaw0=yaw0),
                  mirror_proprio)


# ---- grasp-and-return: across y = 0 ------------------------------------------------------------
_Y_REFLECT = np.diag([1.0, -1.0, 1.0])


def arm_mirror(scene) -> Mirror:
    """grasp-and-return's reflection y -> -y, for a scene with `ik` (forward kinematics), `q_neutral`
    and the scenario's `mirror_joint_signs`."""
    signs = np.asarray(scene.params["mirror_joint_signs"], dtype=float)
    S = _Y_REFLECT
    q = np.asarray(scene.q_neutral, dtype=float)
    # mirror(R) = S R F: F from any configuration and its mirror image (here the neutral one); a
    # signed permutation, diag(-1, 1, 1) for this gripper (its closing axis flips).
    flip = np.round((S @ scene.ik.fk(q).rotation().matrix()).T @ scene.ik.fk(signs * q).rotation().matrix())

    def pose(values: np.ndarray) -> np.ndarray:
        """(T x) 13 end-effector vectors: position, rotation row-major, opening (actions, proprio)."""
        v = np.array(values, dtype=float)
        w = v.reshape(-1, 13)
        w[:, :3] = w[:, :3] @ S
        w[:, 3:12] = (S @ w[:, 3:12].reshape(-1, 3, 3) @ flip).reshape(-1, 9)
        return v.astype(np.float32)

    def state(values: np.ndarray) -> np.ndarray:
        """(T x) 17 states: brick position, its rotation's first two columns, 7 joints, opening."""
        v = np.array(values, dtype=float)
        w = v.reshape(-1, 17)
        w[:, :3] = w[:, :3] @ S
        w[:, 3:6] = w[:, 3:6] @ S  # the columns of S R S: S c1 and -S c2 (S e1 = e1, S e2 = -e2)
        w[:, 6:9] = -(w[:, 6:9] @ S)
        w[:, 9:16] *= signs
        return v.astype(np.float32)

    def initial_condition(ic: GraspInitialCondition) -> GraspInitialCondition:
        return GraspInitialCondition(
            mode=MIRRORED_MODE[ic.mode], brick_xy=(ic.brick_xy[0], -ic.brick_xy[1]), brick_yaw=-ic.brick_yaw,
            q_arm=tuple(float(v) for v in signs * np.asarray(ic.q_arm, dtype=float)), gripper_width=ic.gripper_width)

    return Mirror(initial_condition=initial_condition, action=pose, state=state, proprio=pose)
