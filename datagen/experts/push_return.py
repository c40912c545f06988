"""Scripted push-and-return expert: a phase machine over the privileged state.

approach -> push to center -> retreat -> neutral -> wait -> approach the far side -> push back.

In scene version 2 the markers are the corners of a right isosceles triangle and the block sits at
45 degrees, so every push is one straight push on a face: into the center up and inward, back down
and outward. A push continued through the center heads away from the other spawn marker, and
pushing into the center (the pusher below the block) and out of it (the pusher above) move the block
90 degrees apart (out to the other marker) or 180 (back to its own).

Pushing is closed-loop at the policy rate: the pusher aims behind the block along the line to the
goal, slides along the contacted face to cancel the block's yaw error, and advances at a bounded
speed, slowing near the goal. The center target gets a random offset drawn independently of the
mode, so the block's pose at the center carries no trace of the side it came from; the neutral
position is one fixed point reached at the end of every retreat, and the expert waits there for a
fixed time before it leaves for the return push.

With datagen's execution noise (DART), `perturbable` keeps the end of each push and the retreat
from it noise-free: a pusher can only push, so noise there would carry the block on past the
goal, in the direction it came from, and the block's pose at the center would reveal the side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BLOCK_HALF = 0.03
PUSHER_RADIUS = 0.015


@dataclass
class PushExpertConfig:
    move_speed: float = 0.12  # m/s, free moves
    push_speed: float = 0.05  # m/s, while in contact
    standoff: float = 0.02  # m, gap between pusher and block before a push
    push_depth: float = 0.012  # m, how far ahead of the contact point the target leads
    yaw_gain: float = 0.05  # m of contact offset per rad of heading error
    cross_gain: float = 20.0  # rad of desired heading per m of distance off the push line
    max_heading: float = 0.15  # rad
    max_contact_offset: float = 0.015
    final_speed: float = 0.01  # m/s, the crawl that ends a push
    center_noise: float = 0.005  # m, uniform per axis, same distribution for both modes
    wait_steps: int = 20  # policy steps held at neutral (2 s at 10 Hz)
    clearance: float = 0.08  # m, how far below the block free moves pass
    clean_finish: float = 0.05  # m from a push's goal on, actions are not perturbed (`perturbable`)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.array([1.0, 0.0])


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


class PushReturnExpert:
    """Call `reset(initial_condition, rng)` once per episode, then `act(obs)` every policy step."""

    def __init__(self, scene, config: PushExpertConfig | None = None):
        self.config = config or PushExpertConfig()
        self.dt = scene.control_period
        self.center = np.array(scene.center_marker.centroid.coords[0])
        self.spawn = {m: np.array(p.centroid.coords[0]) for m, p in scene.spawn_markers.items()}
        self.neutral = np.array(scene.neutral_xy)

    def reset(self, initial_condition, rng: np.random.Generator) -> None:
        c = self.config
        self.mode = initial_condition.mode
        self.center_goal = self.center + rng.uniform(-c.center_noise, c.center_noise, size=2)
        self.return_goal = self.spawn[self.mode]
        self.phase = "approach_center"
        self.waypoints: list[np.ndarray] = []
        self.command = np.array(initial_condition.robot_xy, dtype=float)
        self.wait_left = c.wait_steps
        self._finishing = False

    # ---- helpers -------------------------------------------------------------------------------
    def _move_toward(self, target: np.ndarray, speed: float) -> bool:
        """Advance the command toward `target`; True once there."""
        delta = target - self.command
        step = speed * self.dt
        dist = np.linalg.norm(delta)
        self.command = target.copy() if dist <= step else self.command + delta / dist * step
        return dist <= step

    def _follow_waypoints(self) -> bool:
        """One step along the waypoints; True once past the last. A waypoint the command is already at
        takes no step: a step that moved the command by a rounding error would count as a move (and
        execution noise would perturb it)."""
        while self.waypoints and np.linalg.norm(self.waypoints[0] - self.command) < 1e-6:
            self.waypoints.pop(0)
        if self.waypoints and self._move_toward(self.waypoints[0], self.config.move_speed):
            self.waypoints.pop(0)
        return not self.waypoints

    def _approach_path(self, block: np.ndarray, goal: np.ndarray, pusher: np.ndarray) -> list[np.ndarray]:
        """Waypoints to the staging point behind the block. A push that runs down (scene version 2's
        push back) is staged above the block, reached through a lane beside it on the staging point's
        side, clear of its corners; any other (pushes up, or along x as in a scene with the markers on
        one line) from below the block (toward -y)."""
        c = self.config
        u = _unit(goal - block)
        stage = block - u * (BLOCK_HALF + PUSHER_RADIUS + c.standoff)
        self.push_line = (block.copy(), goal.copy())
        if u[1] > -0.5:
            low_y = min(block[1] - c.clearance, pusher[1])
            return [np.array([pusher[0], low_y]), np.array([stage[0], low_y]), stage]
        side = np.sign(stage[0] - block[0])
        lane = block[0] + side * (np.sqrt(2) * BLOCK_HALF + PUSHER_RADIUS + c.standoff)
        return [np.array([lane, block[1]]), np.array([lane, stage[1]]), stage]

    def _push(self, block: np.ndarray, yaw: float, goal: np.ndarray, pusher: np.ndarray) -> bool:
        """One step of closed-loop pushing along the line fixed at approach; True once at `goal`.

        In the push frame (x along the line) the block's yaw is steered toward a heading that
        brings it back onto the line, by sliding the contact along the pushed face: a contact at
        face coordinate s turns the block at a rate proportional to -s.
        """
        c = self.config
        start, _ = self.push_line
        u = _unit(goal - start)
        n = np.array([-u[1], u[0]])
        along, cross = float((block - goal) @ u), float((block - goal) @ n)
        speed = min(c.push_speed, max(c.final_speed, 1.5 * -along))
        self._finishing = along >= -c.clean_finish
        if along >= -0.5 * speed * self.dt:
            # Stop within half a step of the goal (no bias toward the side pushed from) and stop
            # pressing: the PD lag behind the command would otherwise push the block on.
            self.command = pusher.copy()
            return True
        heading = np.arctan2(u[1], u[0])
        rel_yaw = _wrap(4 * (yaw - heading)) / 4  # the square's face nearest to the push direction
        desired = np.clip(-c.cross_gain * cross, -c.max_heading, c.max_heading)
        s = np.clip(c.yaw_gain * (rel_yaw - desired), -c.max_contact_offset, c.max_contact_offset)
        face = heading + rel_yaw
        normal = np.array([np.cos(face), np.sin(face)])
        tangent = np.array([-normal[1], normal[0]])
        contact = block - normal * (BLOCK_HALF + PUSHER_RADIUS) + tangent * s
        self._move_toward(contact + normal * c.push_depth, speed)
        return False

    @property
    def perturbable(self) -> bool:
        """Whether datagen's execution noise may perturb the command just returned: not from the
        last `clean_finish` of a push on, through the retreat to neutral and the wait there."""
        if self.phase in ("push_center", "push_return"):
            return not self._finishing
        return self.phase in ("approach_center", "approach_return")

    # ---- the phase machine ---------------------------------------------------------------------
    def _approach(self, block: np.ndarray, goal: np.ndarray, pusher: np.ndarray, push_phase: str) -> None:
        """One step toward the staging point behind the block for a push to `goal`; there, `push_phase`."""
        if not self.waypoints:
            self.waypoints = self._approach_path(block, goal, pusher)
        if self._follow_waypoints():
            self.phase = push_phase

    def act(self, obs: dict) -> np.ndarray:
        state = np.asarray(obs["state"], dtype=float)
        block, yaw, pusher = state[:2], float(state[2]), state[3:5]
        if self.phase == "approach_center":
            self._approach(block, self.center_goal, pusher, "push_center")
        elif self.phase == "push_center":
            if self._push(block, yaw, self.center_goal, pusher):
                start, goal = self.push_line
                away = -_unit(goal - start) * 0.03
                self.waypoints = [
                    self.command + away,
                    np.array([self.command[0] + away[0], self.neutral[1]]),
                    self.neutral.copy(),
                ]
                self.phase = "to_neutral"
        elif self.phase == "to_neutral":
            if self._follow_waypoints():
                self.phase = "wait"
        elif self.phase == "wait":
            self.wait_left -= 1
            if self.wait_left <= 0:
                self.phase = "approach_return"
        elif self.phase == "approach_return":
            self._approach(block, self.return_goal, pusher, "push_return")
        elif self.phase == "push_return":
            if self._push(block, yaw, self.return_goal, pusher):
                self.phase = "done"
        return self.command.copy()


def departure_windows(jobs, frames: int = 8, task: str = "push-return", noise_std: float = 0.0) -> np.ndarray:
    """For (seed, mode) jobs: the `frames` observations (state, then proprio) ending at each demo's first
    side-dependent action (the departure from neutral, `analytics.first_side_dependent_action`), what a
    T_o = `frames` policy sees when it must act on the side, with datagen's execution noise of
    `noise_std` (m) as datagen runs it. With noise, a demo whose block misses the center marker is left
    out, as datagen would drop it; without, that is an error. A module-level function so a process
    pool can run it (the side-independence checks)."""
    import lcdp.envs
    from lcdp.datagen.analytics import first_side_dependent_action
    from lcdp.datagen.rollout import ExecutionNoise, Perturbation

    env = lcdp.envs.make(task, cameras=False)
    expert = PushReturnExpert(env.scene)
    out = []
    for seed, mode in jobs:
        obs, info = env.reset(seed=seed, mode=mode)
        expert.reset(env.initial_condition, np.random.default_rng([seed, 1]))
        perturb = Perturbation(ExecutionNoise(noise_std, 2), env.scene.control_period, seed) if noise_std else None
        recorded = {"state": [], "proprio": [], "action": []}
        while True:
            action = expert.act(obs)
            for key, value in (("state", obs["state"]), ("proprio", obs["proprio"]), ("action", action)):
                recorded[key].append(value)
            if expert.phase == "approach_return" and np.linalg.norm(action - expert.neutral) > 1e-3:
                break  # the departure: recorded, not executed
            obs, info = env.step(action if perturb is None else perturb.executed(action, expert))
            if info["done"]:
                raise RuntimeError(f"seed {seed} ({mode}): the episode ended before the departure from neutral")
        if [e["event"] for e in info["events"]] != ["center", "neutral"]:
            if noise_std:
                continue
            raise RuntimeError(f"seed {seed} ({mode}): events {info['events']} before the departure")
        recorded = {k: np.asarray(v, dtype=float) for k, v in recorded.items()}
        t_dep = first_side_dependent_action(lcdp.envs.get_task(task), env.scene, recorded)
        rows = np.arange(t_dep - frames + 1, t_dep + 1)
        out.append(np.concatenate([recorded["state"][rows], recorded["proprio"][rows]], axis=1))
    return np.array(out)
