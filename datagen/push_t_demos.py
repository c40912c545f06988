"""What push-T demos ask a policy to learn: their lengths, pushes and contact switches, and how
consistently the expert chooses between near-identical states.

Contact is read from the recorded frames alone: the pusher touches the T when its centre is within
the pusher's radius plus `margin` of the T's footprint (placed at the frame's state). A *push* is a
run of contact frames (gaps of at most `gap` frames joined); its *face* is the footprint edge nearest
the pusher at the push's first frame (the T has 8 edges). A *switch* is a push on another face than
the previous push's.

Consistency: every frame where the pusher is free has a *next face* (that of the demo's next push).
For pairs of such frames from different demos whose states are near-identical (T centroid within
`near_xy`, yaw within `near_yaw_deg`, pusher within `near_xy`), `next_face_differs` is the fraction
whose next faces differ, and `direction_reverses` the fraction (over all near pairs, free or not)
whose commanded motions (action minus pusher position) point more than 90 degrees apart, among
pairs where both move by at least 1 mm. `random_pairs` gives the same fractions for random pairs,
the level of no consistency at all.
"""

from __future__ import annotations

import numpy as np
import shapely


def _edges(footprint: shapely.Polygon) -> tuple[np.ndarray, np.ndarray]:
    coords = np.asarray(shapely.geometry.polygon.orient(footprint).exterior.coords)
    return coords[:-1], coords[1:]


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points p (N x 2) to the segments a[k]-b[k] (K x 2): N x K."""
    ab = b - a
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    return np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1)


def to_body(state: np.ndarray) -> np.ndarray:
    """The pusher's position in the T's frame, per frame (state: x, y, yaw, pusher x, pusher y, ...)."""
    c, s = np.cos(state[:, 2]), np.sin(state[:, 2])
    d = state[:, 3:5] - state[:, :2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def pushes(state: np.ndarray, footprint: shapely.Polygon, radius: float, margin: float = 0.002,
           gap: int = 1) -> list[tuple[int, int, int]]:
    """(first frame, end frame, face) of every push of one demo."""
    a, b = _edges(footprint)
    d = _segment_distance(to_body(state), a, b)
    touching = d.min(1) <= radius + margin
    runs, start, last = [], None, -10
    for i in np.flatnonzero(touching):
        if start is None or i - last > gap + 1:
            if start is not None:
                runs.append((start, last + 1))
            start = i
        last = i
    if start is not None:
        runs.append((start, last + 1))
    return [(s, e, int(d[s].argmin())) for s, e in runs]


def demo_stats(state: np.ndarray, footprint: shapely.Polygon, radius: float, **kw) -> dict:
    runs = pushes(state, footprint, radius, **kw)
    faces = [f for _, _, f in runs]
    return {"frames": len(state), "pushes": len(runs), "switches": int(sum(x != y for x, y in zip(faces, faces[1:]))),
            "contact_frames": int(sum(e - s for s, e, _ in runs))}


def _next_face(n: int, runs: list[tuple[int, int, int]]) -> np.ndarray:
    """Per frame: the face of the next push starting after it (-1: in contact, or no push follows)."""
    out = np.full(n, -1)
    following = -1
    starts = {s: f for s, _, f in runs}
    contact = np.zeros(n, bool)
    for s, e, _ in runs:
        contact[s:e] = True
    for i in range(n - 1, -1, -1):
        if i + 1 in starts:
            following = starts[i + 1]
        out[i] = -1 if contact[i] else following
    return out


def consistency(episodes: list[dict], footprint: shapely.Polygon, radius: float, goal, near_xy: float = 0.01,
                near_yaw_deg: float = 5.0, random_pairs: int = 20000, seed: int = 0) -> dict:
    """Episodes: dicts with `state` and `action` (frames x dims); goal: the goal pose (x, y, yaw). Near
    pairs are reported apart for states away from the goal and at it (`at_goal`: T centroid within
    3 cm and yaw within 15 degrees of the goal), where every demo ends. See the module docstring."""
    from scipy.spatial import cKDTree

    state = np.concatenate([e["state"] for e in episodes])
    action = np.concatenate([e["action"] for e in episodes])
    demo = np.concatenate([np.full(len(e["state"]), k) for k, e in enumerate(episodes)])
    face = np.concatenate([_next_face(len(e["state"]), pushes(e["state"], footprint, radius)) for e in episodes])
    motion = action[:, :2] - state[:, 3:5]
    moving = np.linalg.norm(motion, axis=1) >= 1e-3
    yaw = np.mod(state[:, 2] + np.pi, 2 * np.pi) - np.pi
    keys = np.column_stack([state[:, :2] / near_xy, yaw / np.deg2rad(near_yaw_deg), state[:, 3:5] / near_xy])
    pairs = cKDTree(keys).query_pairs(1.0, p=np.inf, output_type="ndarray")
    pairs = pairs[demo[pairs[:, 0]] != demo[pairs[:, 1]]]

    def fractions(i, j):
        free = (face[i] >= 0) & (face[j] >= 0)
        both = moving[i] & moving[j]
        cos = (motion[i] * motion[j]).sum(1) / np.maximum(
            np.linalg.norm(motion[i], axis=1) * np.linalg.norm(motion[j], axis=1), 1e-12)
        return {"free_pairs": int(free.sum()),
                "next_face_differs": float((face[i] != face[j])[free].mean()) if free.any() else None,
                "moving_pairs": int(both.sum()),
                "direction_reverses": float((cos < 0)[both].mean()) if both.any() else None}

    yaw_error = np.abs(np.mod(state[:, 2] - goal[2] + np.pi, 2 * np.pi) - np.pi)
    at_goal = (np.linalg.norm(state[:, :2] - np.asarray(goal[:2]), axis=1) < 0.03) & (yaw_error < np.deg2rad(15))
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, len(state), (2, random_pairs))
    keep = demo[i] != demo[j]
    report = {"near": {"xy_m": near_xy, "yaw_deg": near_yaw_deg}, "random_pairs": fractions(i[keep], j[keep])}
    for name, where in (("away_from_goal", ~at_goal), ("at_goal", at_goal)):
        sel = pairs[where[pairs[:, 0]] & where[pairs[:, 1]]]
        report["near"][name] = {"pairs": int(len(sel)), **fractions(sel[:, 0], sel[:, 1])}
    report["frames_at_goal"] = float(at_goal.mean())
    return report


def summarize(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "median": float(np.median(v)), "p10": float(np.percentile(v, 10)),
            "p90": float(np.percentile(v, 90)), "min": float(v.min()), "max": float(v.max())}


def push_t_demos(ds, scene) -> dict:
    """The whole report for a push-T dataset `ds` (lcdp Dataset) and its scene (for the T's footprint
    and the pusher's radius)."""
    from lcdp.datagen.experts.push_t import scene_push_model

    footprint = scene.object_footprint
    radius = scene_push_model(scene, 1.0).radius
    episodes = [ds.episode(k, ("state", "action")) for k in range(ds.n_episodes)]
    per = [demo_stats(e["state"], footprint, radius) for e in episodes]
    return {"task": ds.task, "demos": len(per), "control_hz": round(1.0 / scene.control_period, 3),
            **{k: summarize([p[k] for p in per]) for k in ("frames", "pushes", "switches", "contact_frames")},
            "consistency": consistency(episodes, footprint, radius, scene.goal_pose)}
