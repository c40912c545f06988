"""Heuristic antipodal grasps of a box (the brick) for the parallel-jaw gripper.

In the spirit of the grasp-candidate sampling and scoring of the MIT "manipulation" course,
written for this scene's gripper and for a box whose pose is known (privileged state):

1. sample candidates: a pair of opposite faces (the closing axis is their normal, so the finger
   forces are antipodal), an approach direction perpendicular to it, and a grasp point on the
   box (offset in the face from its center and along the approach);
2. reject those the gripper cannot take (box wider than the opening allows) or whose fingers
   would reach below the surface under them (table or mat, plus a clearance);
3. score the rest: closing across the box's shortest side, approaching from above, fingers
   clear of the support, grasp point centered on the face, and (a tie-break) little wrist
   rotation from the home orientation;
4. refine the best by snapping each of its parameters to its ideal value (most vertical
   approach, centered, shallowest depth that keeps the clearance) where that raises the score.

Deterministic for a given seed. Frames: the gripper's grasp frame G has x = closing axis,
z = approach direction (from the palm toward the finger tips), y = z x x; the finger pads are
centered on G.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


@dataclass(frozen=True)
class GripperGeometry:
    """What the scoring needs of the WSG-50-like gripper (models/wsg50/wsg50.sdf), in G."""

    max_opening: float = 0.110
    pre_grasp_margin: float = 0.02  # per side, opening beyond the box before closing
    finger_thickness: float = 0.016  # pad + finger, along x
    finger_width: float = 0.025  # along y
    finger_tip: float = 0.020  # how far the finger tips reach past G along +z
    finger_root: float = -0.050  # where the fingers start (toward the palm), along z


@dataclass
class GraspScoreWeights:
    short_side: float = 20.0  # per metre of box extent beyond its shortest side
    above: float = 2.0  # per unit of (1 - cos) between the approach and straight down
    clearance: float = 100.0  # per metre of clearance short of `preferred_clearance`
    centered: float = 60.0  # per metre of offset from the face center (in the face)
    depth: float = 30.0  # per metre of depth offset from the box center along the approach
    wrist: float = 0.05  # per radian of wrist rotation from the home closing direction


@dataclass
class GraspCandidate:
    X_WG: RigidTransform
    width: float  # the box's extent along the closing axis
    score: float
    axis: int  # the box axis the gripper closes along
    lateral: float  # offset of the grasp point in the face (m)
    depth: float  # offset along the approach (m, + toward the palm, i.e. up for a top grasp)
    clearance: float  # finger tips above the support surface at the pre-grasp opening (m)
    terms: dict = field(default_factory=dict)


class GraspGenerator:
    """`best(X_WB, rng)` -> the best-scoring antipodal grasp of a box at pose X_WB."""

    def __init__(self, size, *, support_height=None, gripper: GripperGeometry | None = None,
                 weights: GraspScoreWeights | None = None, n_samples: int = 200,
                 min_clearance: float = 0.006, preferred_clearance: float = 0.008,
                 home_closing_axis=(0.0, 1.0, 0.0)):
        """`support_height(x, y)` is the height of the surface under a point (default: the
        box's own bottom)."""
        self.size = np.asarray(size, dtype=float)
        self.support_height = support_height
        self.gripper = gripper or GripperGeometry()
        self.weights = weights or GraspScoreWeights()
        self.n_samples = n_samples
        self.min_clearance = min_clearance
        self.preferred_clearance = preferred_clearance
        self.home_closing_axis = np.asarray(home_closing_axis, dtype=float)

    # ---- geometry of one candidate --------------------------------------------------------------
    def _frame(self, X_WB: RigidTransform, axis: int, theta: float, lateral: float, depth: float):
        """Grasp frame for closing along box axis `axis`, approach at angle `theta` in the plane
        perpendicular to it (theta = 0: the most downward direction in that plane)."""
        R_WB = X_WB.rotation().matrix()
        n = R_WB[:, axis]
        down = np.array([0.0, 0.0, -1.0])
        a0 = down - (down @ n) * n
        if np.linalg.norm(a0) < 1e-9:  # closing axis vertical: any horizontal approach
            a0 = np.cross(n, R_WB[:, (axis + 1) % 3])
        a0 /= np.linalg.norm(a0)
        b0 = np.cross(n, a0)
        z = np.cos(theta) * a0 + np.sin(theta) * b0
        x = n if n @ self.home_closing_axis >= 0 else -n  # the wrist-friendlier of the two signs
        y = np.cross(z, x)
        R = np.column_stack([x, y, z])
        p = X_WB.translation() + lateral * y - depth * z
        return RigidTransform(RotationMatrix(R), p)

    def _clearance(self, X_WG: RigidTransform, width: float, X_WB: RigidTransform) -> float:
        g = self.gripper
        half = width / 2 + g.pre_grasp_margin
        xs = [half, half + g.finger_thickness]
        pts = np.array([[sx * x, y, z] for sx in (-1, 1) for x in xs
                        for y in (-g.finger_width / 2, g.finger_width / 2) for z in (g.finger_root, g.finger_tip)])
        W = (X_WG.rotation().matrix() @ pts.T).T + X_WG.translation()
        if self.support_height is None:
            bottom = X_WB.translation()[2] - extent_z(X_WB, self.size) / 2
            support = np.full(len(W), bottom)
        else:
            support = np.array([self.support_height(px, py) for px, py, _ in W])
        return float(np.min(W[:, 2] - support))

    def evaluate(self, X_WB: RigidTransform, axis: int, theta: float, lateral: float, depth: float) -> GraspCandidate:
        w = self.weights
        X_WG = self._frame(X_WB, axis, theta, lateral, depth)
        width = float(self.size[axis])
        clearance = self._clearance(X_WG, width, X_WB)
        z = X_WG.rotation().col(2)
        terms = {
            "short_side": -w.short_side * (width - self.size.min()),
            "above": -w.above * (1.0 - float(-z[2])),
            "clearance": -w.clearance * max(0.0, self.preferred_clearance - clearance),
            "centered": -w.centered * abs(lateral),
            "depth": -w.depth * abs(depth),
            "wrist": -w.wrist * float(np.arccos(np.clip(X_WG.rotation().col(0) @ self.home_closing_axis, -1, 1))),
        }
        feasible = width + 2 * self.gripper.pre_grasp_margin <= self.gripper.max_opening and clearance >= self.min_clearance
        score = float(sum(terms.values())) if feasible else -np.inf
        return GraspCandidate(X_WG, width, score, axis, lateral, depth, clearance, terms)

    # ---- sampling and selection -----------------------------------------------------------------
    def sample(self, X_WB: RigidTransform, rng: np.random.Generator) -> list[GraspCandidate]:
        out = []
        for _ in range(self.n_samples):
            axis = int(rng.integers(3))
            face = [i for i in range(3) if i != axis]
            theta = float(rng.uniform(-np.pi, np.pi))
            half = 0.5 * max(self.size[face])
            lateral = float(rng.uniform(-0.6, 0.6) * half)
            depth = float(rng.uniform(-0.015, 0.025))
            out.append(self.evaluate(X_WB, axis, theta, lateral, depth))
        return out

    def _min_depth(self, X_WB, axis, theta, lateral) -> float:
        """The shallowest-offset depth (closest to 0) that keeps the preferred clearance. Solved, not
        searched on a grid, where the clearance grows linearly with depth (flat support under the
        fingers): a grid step would make the grasp jump by the step for a micrometre's change of the
        box's pose (and so carry such changes, e.g. how the brick landed, into the grasp)."""
        width = self.size[axis]
        at_zero = self._clearance(self._frame(X_WB, axis, theta, lateral, 0.0), width, X_WB)
        if at_zero >= self.preferred_clearance:
            return 0.0
        rise = -float(self._frame(X_WB, axis, theta, lateral, 0.0).rotation().col(2)[2])  # clearance per metre of depth
        if rise > 1e-3:
            depth = (self.preferred_clearance - at_zero) / rise
            if depth <= 0.03 and self._clearance(self._frame(X_WB, axis, theta, lateral, depth), width,
                                                 X_WB) >= self.preferred_clearance - 1e-9:
                return float(depth)
        for depth in np.arange(0.0, 0.03, 0.0005):
            if self._clearance(self._frame(X_WB, axis, theta, lateral, depth), width, X_WB) >= self.preferred_clearance:
                return float(depth)
        return 0.03

    def refine(self, X_WB: RigidTransform, c: GraspCandidate, theta: float) -> GraspCandidate:
        params = {"theta": theta, "lateral": c.lateral, "depth": c.depth}
        best = c
        for name in ("theta", "lateral", "depth"):
            trial = dict(params)
            trial[name] = 0.0 if name != "depth" else self._min_depth(X_WB, c.axis, trial["theta"], trial["lateral"])
            candidate = self.evaluate(X_WB, c.axis, trial["theta"], trial["lateral"], trial["depth"])
            if candidate.score >= best.score:
                best, params = candidate, trial
        return best

    def best(self, X_WB: RigidTransform, rng: np.random.Generator | int | None = None) -> GraspCandidate:
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        candidates = self.sample(X_WB, rng)
        feasible = [c for c in candidates if np.isfinite(c.score)]
        if not feasible:
            raise RuntimeError("no feasible grasp candidate for the box at this pose")
        top = max(feasible, key=lambda c: c.score)
        # Recover the sampled approach angle of the winner from its frame.
        theta = self._theta_of(X_WB, top)
        return self.refine(X_WB, top, theta)

    def _theta_of(self, X_WB: RigidTransform, c: GraspCandidate) -> float:
        R_WB = X_WB.rotation().matrix()
        n = R_WB[:, c.axis]
        down = np.array([0.0, 0.0, -1.0])
        a0 = down - (down @ n) * n
        if np.linalg.norm(a0) < 1e-9:
            a0 = np.cross(n, R_WB[:, (c.axis + 1) % 3])
        a0 /= np.linalg.norm(a0)
        b0 = np.cross(n, a0)
        z = c.X_WG.rotation().col(2)
        return float(np.arctan2(z @ b0, z @ a0))


def extent_z(X_WB: RigidTransform, size) -> float:
    return float(np.sum(np.abs(X_WB.rotation().matrix()[2, :]) * np.asarray(size, dtype=float)))
