"""Run one episode of a controller in an `Env` and keep what a dataset stores.

Frame t pairs the observation o_t with the action a_t chosen after seeing it; the observation that
follows the last action is not kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lcdp.datagen.dataset import IMAGE_KEYS, LOWDIM_KEYS


@dataclass
class Episode:
    frames: dict[str, np.ndarray]
    initial_condition: dict
    mode: str
    seed: int
    outcome: dict  # task monitor outcome plus failure reason and duration
    info: dict = field(default_factory=dict)

    @property
    def task_success(self) -> bool:
        return bool(self.outcome["task_success"])

    @property
    def n_frames(self) -> int:
        return len(self.frames["action"])


def run_episode(env, controller, *, seed: int | None = None, mode: str | None = None, initial_condition=None,
                controller_rng: np.random.Generator | None = None, max_steps: int | None = None) -> Episode:
    """Roll out `controller` (with `reset(ic, rng)` and `act(obs)`) until the episode is done."""
    obs, info = env.reset(seed=seed, mode=mode, initial_condition=initial_condition)
    ic = env.initial_condition
    controller.reset(ic, controller_rng if controller_rng is not None else np.random.default_rng([seed or 0, 1]))
    keys = [k for k in (*IMAGE_KEYS, "proprio", "state") if k in obs]
    frames: dict[str, list] = {k: [] for k in (*keys, "action")}
    steps = 0
    while not info["done"] and (max_steps is None or steps < max_steps):
        action = np.asarray(controller.act(obs), dtype=np.float32)
        for k in keys:
            frames[k].append(obs[k])
        frames["action"].append(action)
        obs, info = env.step(action)
        steps += 1
    outcome = {k: info[k] for k in ("task_success", "events", "failure_reason", "clipped_actions")}
    outcome["manipulation_completion"] = bool(info.get("manipulation_completion", info["task_success"]))
    outcome["duration"] = info["t"]
    return Episode(
        frames={k: np.stack(v) for k, v in frames.items()},
        initial_condition=ic.to_dict(),
        mode=ic.mode,
        seed=-1 if seed is None else int(seed),
        outcome=outcome,
    )


def dataset_keys(episode: Episode) -> dict[str, np.ndarray]:
    return {k: v for k, v in episode.frames.items() if k in (*IMAGE_KEYS, *LOWDIM_KEYS)}
