"""Pose and box geometry shared by the arm scene, its controller, the expert and the analytics.

The 13-vector layout of arm actions and proprio: position (3, m), rotation matrix row-major (9),
gripper opening (1, m).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


def project_rotation(M: np.ndarray) -> tuple[np.ndarray, float]:
    """The rotation nearest to `M` (Frobenius norm, via SVD) and how far it moved (Frobenius).

    `RotationMatrix(M)` accepts a non-orthonormal M silently; every rotation of an action goes
    through here first. A degenerate M (e.g. all zeros) still gives a valid rotation.
    """
    M = np.asarray(M, dtype=float).reshape(3, 3)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, float(np.linalg.norm(R - M))


def pose_to_vector(X: RigidTransform, width: float) -> np.ndarray:
    """(position, rotation row-major, opening): the 13-vector layout of actions and proprio."""
    return np.concatenate([X.translation(), X.rotation().matrix().reshape(-1), [width]])


def vector_to_pose(v: np.ndarray) -> tuple[RigidTransform, float]:
    """The inverse of `pose_to_vector` (the rotation is projected first)."""
    v = np.asarray(v, dtype=float)
    R, _ = project_rotation(v[3:12])
    return RigidTransform(RotationMatrix(R), v[:3]), float(v[12])


def brick_pose_from_state(state: np.ndarray) -> RigidTransform:
    s = np.asarray(state, dtype=float)
    c1, c2 = s[3:6], s[6:9]
    R, _ = project_rotation(np.column_stack([c1, c2, np.cross(c1, c2)]))
    return RigidTransform(RotationMatrix(R), s[:3])


def pose_error(X: RigidTransform, Y: RigidTransform) -> tuple[float, float]:
    """(distance, rotation angle) between two poses."""
    angle = (X.rotation().inverse() @ Y.rotation()).ToAngleAxis().angle()
    return float(np.linalg.norm(X.translation() - Y.translation())), float(abs(angle))


def box_corners(X_WB: RigidTransform, size) -> np.ndarray:
    h = np.asarray(size, dtype=float) / 2
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return (X_WB.rotation().matrix() @ (signs * h).T).T + X_WB.translation()


def extent_along(R_WB: np.ndarray, size, axis_W: np.ndarray) -> float:
    """Width of a box (rotation R_WB, edge lengths `size`) measured along a world direction."""
    return float(np.sum(np.abs(R_WB.T @ axis_W) * np.asarray(size, dtype=float)))
