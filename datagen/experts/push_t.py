"""Scripted push-T expert: greedy contact selection on a quasi-static pushing model, closed loop.

Every time the pusher is free to choose (at the start and after each push) the expert scores
candidate pushes on the T's real footprint: contact points every few millimetres along each edge
of the footprint the scene reads from its model file (points the round pusher can touch without
meeting another edge, and back away from along the edge's normal), each pushed along the inward
normal or a few degrees off it. Each candidate is rolled out with a quasi-static pushing model
(ellipsoidal limit surface, sticking or sliding point contact: `QuasiStaticPush`) and scored by how
much it shrinks the pose error to the goal, per second of time it costs (the move there, around
the T, plus the push). So far from the goal the expert mostly translates, pushing through the
centre of friction; with a yaw error it pushes at lever points far from it; near the goal the same
rule makes the short, slow pushes of a final alignment. A push runs for the predicted best
distance, measured on the pusher's own position, then the expert plans again from the state it
sees. Moves between contacts go around the T (a visibility graph on its footprint grown by the
pusher's radius), never through it.

The pose error is the mean squared displacement of the T's area between its pose and the goal:
|Δcentroid|² + 2 (1 − cos Δyaw) · I, with I the footprint's polar moment per unit area about its
centroid; it is zero exactly at the goal and shrinks with the goal coverage near it.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import shapely
import shapely.ops
from shapely.geometry.polygon import orient


@dataclass
class PushTExpertConfig:
    move_speed: float = 0.15  # m/s, free moves
    push_speed: float = 0.04  # m/s, the fastest push
    min_push_speed: float = 0.004  # m/s, the slowest (fine alignment)
    push_seconds: float = 0.8  # a push of distance d runs at d / push_seconds, within the two speeds
    standoff: float = 0.008  # m, gap before a push
    clearance: float = 0.004  # m, closest a free move passes to the T, beyond the pusher's radius
    waypoint_margin: float = 0.014  # m, corners of the path around the T, beyond the pusher's radius
    contact_spacing: float = 0.005  # m, candidate contacts along each edge
    push_angles_deg: tuple = (-12.0, 0.0, 12.0)  # push directions about the inward normal
    max_push: float = 0.05  # m, longest push rolled out
    rollout_step: float = 0.002  # m
    rotation_radius_scale: float = 0.8  # limit-surface radius relative to the supports' (see QuasiStaticPush)
    plan_overhead: float = 0.4  # s charged to every new contact (settling, standoff)
    min_gain: float = 1e-3  # smallest relative error decrease worth a push


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _perp(v):
    return np.stack([-v[..., 1], v[..., 0]], -1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


class QuasiStaticPush:
    """Quasi-static point pushing of a planar object with an ellipsoidal limit surface.

    The object's twist under a contact force f at r (from the centre of friction) is proportional
    to (f, (r × f) / c²), c being the ratio of the largest friction moment to the largest friction
    force. Those two come from the support points the object rests on (their loads balance its
    weight about its centre of mass); `radius_scale` shrinks c toward what the simulator shows for
    an ellipsoid fitted to a few supports. The contact sticks when the force that makes the contact
    point follow the pusher lies in the friction cone, and slides along the cone's edge otherwise.
    """

    def __init__(self, footprint, com, supports, mu_contact: float, pusher_radius: float, radius_scale: float = 1.0):
        self.footprint = orient(footprint)  # counter-clockwise
        self.com = np.asarray(com, dtype=float)[:2]
        self.mu = float(mu_contact)
        self.radius = float(pusher_radius)
        P = np.asarray(supports, dtype=float)[:, :2]
        A = np.column_stack([np.ones(len(P)), P]).T
        loads = A.T @ np.linalg.solve(A @ A.T, np.array([1.0, *self.com]))
        self.c = radius_scale * float(np.sum(loads * np.linalg.norm(P - self.com, axis=1)))
        # the area's centroid and polar moment per unit area (for the pose error)
        lo, hi = np.array(self.footprint.bounds[:2]), np.array(self.footprint.bounds[2:])
        grid = np.stack(np.meshgrid(*[np.arange(a, b, 5e-4) + 2.5e-4 for a, b in zip(lo, hi)]), -1).reshape(-1, 2)
        inside = grid[shapely.contains_xy(self.footprint, grid[:, 0], grid[:, 1])]
        self.centroid = inside.mean(0)
        self.inertia = float(np.mean(np.sum((inside - self.centroid) ** 2, 1)))

    def pose_error(self, q, goal) -> np.ndarray:
        """Mean squared displacement of the footprint's area between pose(s) q and the goal pose."""
        q = np.atleast_2d(q)
        dtheta = q[:, 2] - goal[2]
        cq = q[:, :2] + (_rot(q[:, 2]) @ self.centroid)
        cg = np.asarray(goal[:2]) + _rot(goal[2]) @ self.centroid
        return np.sum((cq - cg) ** 2, 1) + 2 * (1 - np.cos(dtheta)) * self.inertia

    def contacts(self, spacing: float, standoff: float, clearance: float,
                 back_off: float = 0.04) -> dict[str, np.ndarray]:
        """Candidate contacts in the body frame: point, inward normal, edge start, tangent and length,
        for points the pusher can touch alone and come in to along the normal, from `back_off` away,
        keeping `clearance` from the rest of the T until `standoff` away."""
        xy = np.asarray(self.footprint.exterior.coords)
        out = {k: [] for k in ("point", "normal", "edge_start", "tangent", "length")}
        for a, b in zip(xy[:-1], xy[1:]):
            length = float(np.linalg.norm(b - a))
            t = (b - a) / length
            inward = _perp(t)  # left of a counter-clockwise edge
            for s in np.arange(spacing / 2, length, spacing):
                point = a + t * s
                touch = shapely.LineString([point - inward * self.radius, point - inward * (self.radius + standoff)])
                come_in = shapely.LineString([point - inward * (self.radius + standoff),
                                              point - inward * (self.radius + back_off)])
                if (self.footprint.distance(touch) < self.radius - 1e-6
                        or self.footprint.distance(come_in) < self.radius + clearance + 5e-4):
                    continue
                for key, value in zip(out, (point, inward, a, t, length)):
                    out[key].append(value)
        return {k: np.array(v, dtype=float) for k, v in out.items()}

    def rollout(self, q0, pushes: dict, goal, distance: float, step: float):
        """Push each candidate from touching, in a straight line, for up to `distance`; returns the
        lowest pose error reached along each push and the push distance that reaches it."""
        n_steps = int(round(distance / step))
        k = len(pushes["point"])
        q = np.tile(np.asarray(q0, dtype=float), (k, 1))
        normal, tangent = pushes["normal"], pushes["tangent"]
        u = pushes["direction"]
        p = q[:, :2] + (_rot(q[:, 2]) @ (pushes["point"] - normal * self.radius)[..., None])[..., 0]
        alive = np.ones(k, dtype=bool)
        best = self.pose_error(q, goal)
        best_at = np.zeros(k)
        c2 = self.c**2
        for i in range(1, n_steps + 1):
            R = _rot(q[:, 2])
            pb = (np.swapaxes(R, 1, 2) @ (p - q[:, :2])[..., None])[..., 0]
            r_body = pb + normal * self.radius
            along = np.sum((r_body - pushes["edge_start"]) * tangent, 1)
            nw = (R @ normal[..., None])[..., 0]
            un = np.sum(u * nw, 1)
            alive &= (along >= -1e-4) & (along <= pushes["length"] + 1e-4) & (un > 0)
            r = (R @ (r_body - self.com)[..., None])[..., 0]
            pr = _perp(r)
            fs = u - pr * (np.sum(pr * u, 1) / (c2 + np.sum(r * r, 1)))[:, None]  # M^-1 u (Sherman-Morrison)
            tw = _perp(nw)
            fn, ft = np.sum(fs * nw, 1), np.sum(fs * tw, 1)
            stick = (fn > 0) & (np.abs(ft) <= self.mu * fn)
            f_slide = nw + np.sign(ft)[:, None] * self.mu * tw
            vc = f_slide + pr * (_cross(r, f_slide) / c2)[:, None]
            f = np.where(stick[:, None], fs, f_slide * (un / np.maximum(np.sum(vc * nw, 1), 1e-9))[:, None])
            omega = _cross(r, f) / c2
            v_origin = f + omega[:, None] * _perp(-(R @ self.com))
            move = alive[:, None] * np.column_stack([v_origin, omega]) * step
            q = q + move
            p = p + u * step * alive[:, None]
            e = self.pose_error(q, goal)
            better = alive & (e < best)
            best = np.where(better, e, best)
            best_at = np.where(better, i * step, best_at)
            if not alive.any():
                break
        return best, best_at


def scene_push_model(scene, radius_scale: float) -> QuasiStaticPush:
    """The pushing model of a pushing scene, read off its plant and scene graph: the object's
    footprint, centre of mass and support spheres, the pusher's radius, their contact friction
    (Drake's combination of the two geometries' dynamic coefficients)."""
    from pydrake.geometry import Cylinder, Role, Sphere

    inspector = scene.scene_graph.model_inspector()

    def geometries(body):
        return [(g, inspector.GetShape(g)) for g in
                inspector.GetGeometries(scene.plant.GetBodyFrameIdOrThrow(body.index()), Role.kProximity)]

    def friction(g):
        return inspector.GetProximityProperties(g).GetProperty("material", "coulomb_friction").dynamic_friction()

    obj = geometries(scene.object_body)
    supports = [inspector.GetPoseInFrame(g).translation() for g, s in obj if isinstance(s, Sphere)]
    sides = [g for g, s in obj if not isinstance(s, Sphere)]
    rod = [(g, s) for g, s in geometries(scene.pusher_body) if isinstance(s, Cylinder)]
    if not supports or not sides or not rod:
        raise ValueError("push model: the object needs support spheres and side boxes, the pusher a cylinder")
    a, b = friction(sides[0]), friction(rod[0][0])
    return QuasiStaticPush(scene.object_footprint, scene.object_body.default_com(), supports,
                           mu_contact=2 * a * b / (a + b), pusher_radius=rod[0][1].radius(), radius_scale=radius_scale)


def path_around(start, goal, collision, corners, workspace) -> list[np.ndarray]:
    """Waypoints from `start` to `goal` that keep out of the `collision` polygon: straight when the
    segment is clear, else the shortest path over the `corners` polygon's vertices (inside the
    workspace), or None when there is none. Both ends must lie outside `collision`."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)

    def clear(a, b):
        return not collision.intersects(shapely.LineString([a, b]))

    if clear(start, goal):
        return [goal]
    nodes = [start, goal] + [np.array(v) for v in corners.exterior.coords[:-1]
                             if np.all(v >= workspace.lo) and np.all(v <= workspace.hi)]
    dist = {0: 0.0}
    previous: dict[int, int] = {}
    heap = [(0.0, 0)]
    while heap:
        d, i = heapq.heappop(heap)
        if i == 1:
            break
        if d > dist.get(i, np.inf):
            continue
        for j in range(1, len(nodes)):
            if j != i and clear(nodes[i], nodes[j]):
                dj = d + float(np.linalg.norm(nodes[j] - nodes[i]))
                if dj < dist.get(j, np.inf):
                    dist[j], previous[j] = dj, i
                    heapq.heappush(heap, (dj, j))
    if 1 not in previous:
        return None
    path, i = [], 1
    while i != 0:
        path.append(nodes[i])
        i = previous[i]
    return path[::-1]


def _length(start, path) -> float:
    points = [np.asarray(start)] + list(path)
    return float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))


class PushTExpert:
    """Call `reset(initial_condition, rng)` once per episode, then `act(obs)` every policy step."""

    def __init__(self, scene, config: PushTExpertConfig | None = None):
        c = self.config = config or PushTExpertConfig()
        self.dt = scene.control_period
        self.goal = np.array(scene.goal_pose, dtype=float)
        self.workspace = scene.workspace
        self.model = scene_push_model(scene, c.rotation_radius_scale)
        base = self.model.contacts(c.contact_spacing, c.standoff, c.clearance)
        angles = np.deg2rad(np.asarray(c.push_angles_deg, dtype=float))
        self.candidates = {k: np.repeat(v, len(angles), axis=0) for k, v in base.items()}
        self.candidates["angle"] = np.tile(angles, len(base["point"]))
        self.footprint = self.model.footprint

    def reset(self, initial_condition, rng: np.random.Generator) -> None:
        self.command = np.array(initial_condition.robot_xy, dtype=float)
        self.phase = "plan"
        self.waypoints: list[np.ndarray] = []
        self.push: dict | None = None

    # ---- geometry --------------------------------------------------------------------------------
    def _placed(self, q, grow: float = 0.0, join_style: str = "round"):
        from lcdp.envs.monitor import place

        poly = place(self.footprint, q[0], q[1], q[2])
        return poly.buffer(grow, join_style=join_style) if grow else poly

    def _move_toward(self, target: np.ndarray, speed: float) -> bool:
        delta = target - self.command
        dist = float(np.linalg.norm(delta))
        step = speed * self.dt
        self.command = target.copy() if dist <= step else self.command + delta / dist * step
        return dist <= step

    # ---- planning --------------------------------------------------------------------------------
    def _plan(self, q: np.ndarray, pusher: np.ndarray) -> None:
        c, m = self.config, self.model
        cand = self.candidates
        R = _rot(q[2])
        normal_w = (R @ cand["normal"].T).T
        direction = (_rot(cand["angle"]) @ normal_w[..., None])[..., 0]
        best, at = m.rollout(q, {**cand, "direction": direction}, self.goal, c.max_push, c.rollout_step)
        e0 = float(m.pose_error(q, self.goal)[0])
        gain = np.log(max(e0, 1e-12)) - np.log(np.maximum(best, 1e-12))
        touch = q[:2] + (R @ (cand["point"] - cand["normal"] * m.radius).T).T
        pre = touch - direction * c.standoff
        here = np.linalg.norm(touch - pusher, axis=1) < 0.003
        speed = np.clip(at / c.push_seconds, c.min_push_speed, c.push_speed)
        push_time = at / speed
        travel = np.where(here, 0.0, np.linalg.norm(pre - pusher, axis=1) / c.move_speed + c.plan_overhead)
        score = np.where((gain > c.min_gain) & (at > 0), gain / (push_time + travel + 1e-3), -np.inf)
        order = np.argsort(-score)[:8]
        collision = self._placed(q, m.radius + c.clearance)
        corners = self._placed(q, m.radius + c.waypoint_margin, join_style="mitre")
        start = self._clear_start(q, pusher, collision)
        chosen, chosen_score, chosen_path = None, -np.inf, []
        for i in order:
            if not np.isfinite(score[i]):
                break
            if here[i]:
                path, t = [], 0.0
            else:
                path = path_around(pusher if start is None else start, pre[i], collision, corners, self.workspace)
                if path is None:
                    continue
                path = ([] if start is None else [start]) + path
                t = _length(pusher, path) / c.move_speed + c.plan_overhead
            s = gain[i] / (push_time[i] + t + 1e-3)
            if s > chosen_score:
                chosen, chosen_score, chosen_path = i, s, path
        if chosen is None:  # nothing predicted to help, or no way there: back off and look again
            self.waypoints = [] if start is None else [start]
            self.push = None
            self.phase = "retreat"
            return
        i = chosen
        start_point = pusher.copy() if here[i] else pre[i]
        self.waypoints = chosen_path
        gap = 0.0 if here[i] else c.standoff
        self.push = {"u": direction[i], "start": start_point, "length": gap + max(at[i], c.rollout_step),
                     "speed": float(speed[i]), "steps": 0}
        self.command = pusher.copy() if here[i] else self.command
        self.phase = "push" if here[i] else "approach"

    def _clear_start(self, q, pusher, collision):
        """A point just outside the collision zone to retreat to first, when the pusher is inside it."""
        if not collision.contains(shapely.Point(pusher)):
            return None
        poly = self._placed(q)
        nearest = np.array(shapely.ops.nearest_points(poly, shapely.Point(pusher))[0].coords[0])
        away = pusher - nearest
        away = away / max(np.linalg.norm(away), 1e-9)
        for extra in (0.004, 0.008, 0.016, 0.03):
            point = nearest + away * (self.model.radius + self.config.clearance + extra)
            if not collision.contains(shapely.Point(point)):
                break
        return point

    # ---- acting ----------------------------------------------------------------------------------
    def act(self, obs: dict) -> np.ndarray:
        state = np.asarray(obs["state"], dtype=float)
        q, pusher = state[:3], state[3:5]
        if self.phase == "plan":
            self._plan(q, pusher)
        if self.phase == "retreat":
            if not self.waypoints or self._move_toward(self.waypoints[0], self.config.move_speed):
                self.phase = "plan"
        elif self.phase == "approach":
            while self.waypoints and self._move_toward(self.waypoints[0], self.config.move_speed):
                self.waypoints.pop(0)
                break
            if not self.waypoints:
                self.push["settle"] = self.push.get("settle", 0) + 1
                if np.linalg.norm(pusher - self.command) < 0.002 or self.push["settle"] > 10:
                    self.phase = "push"
        elif self.phase == "push":
            push = self.push
            push["steps"] += 1
            ahead = float((self.command - push["start"]) @ push["u"])
            if ahead < push["length"] + 0.015:
                self.command = self.command + push["u"] * push["speed"] * self.dt
            travelled = float((pusher - push["start"]) @ push["u"])
            limit = (push["length"] + 0.015) / (push["speed"] * self.dt) + 10
            if travelled >= push["length"] or push["steps"] > limit:
                self.command = pusher.copy()
                self.phase = "plan"
        return self.command.copy()
