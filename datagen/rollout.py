"""Run one episode of a controller in an `Env` and keep what a dataset stores.

Frame t pairs the observation o_t with the action a_t chosen after seeing it; the observation that
follows the last action is not kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from lcdp.datagen.dataset import IMAGE_KEYS, LOWDIM_KEYS
from lcdp.envs.monitor import EpisodeOutcome


@dataclass
class Episode:
    frames: dict[str, np.ndarray]
    initial_condition: dict
    mode: str
    seed: int
    outcome: dict  # `episode_record`: the stored outcome, clipped actions and duration
    info: dict = field(default_factory=dict)

    @property
    def task_success(self) -> bool:
        return bool(self.outcome["task_success"])

    @property
    def n_frames(self) -> int:
        return len(self.frames["action"])


class FrameRecorder:
    """Pairs each observation o_t with the action a_t chosen after seeing it (a dataset's frame t).

    Only the keys a dataset stores are kept (images, proprio, state); `frames()` stacks them.
    """

    def __init__(self):
        self._frames: dict[str, list] = {}

    def add(self, obs: dict, action: np.ndarray) -> None:
        if not self._frames:
            self._frames = {k: [] for k in (*IMAGE_KEYS, "proprio", "state") if k in obs}
            self._frames["action"] = []
        for k, v in self._frames.items():
            v.append(np.asarray(action, dtype=np.float32) if k == "action" else obs[k])

    def __len__(self) -> int:
        return len(self._frames.get("action", ()))

    def frames(self) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self._frames.items()}


def episode_record(info: dict) -> dict:
    """The outcome kept with a recorded episode, from an `Env` step's info (the monitor's one outcome)."""
    outcome = EpisodeOutcome.from_record(info)
    return {**outcome.to_record(clipped_actions=info["clipped_actions"]), "duration": info["t"]}


@dataclass(frozen=True)
class ExecutionNoise:
    """Perturb the executed action, record the expert's own (DART: Laskey et al., 2017).

    A scripted expert that never errs shows a policy no way back from the small errors it will make;
    with its commands perturbed while it still corrects closed loop, the demos visit states just
    off the expert's path, labelled with the expert's correction. The perturbation is an
    Ornstein-Uhlenbeck process (stationary standard deviation `std`, correlation time `tau` seconds)
    on the first `dims` action entries, the commanded position (2 for the pusher, 3 for the arm).
    A command repeated from the previous step (the expert holding still, e.g. resting at neutral) is
    executed as it is, so rests stay rests and the memory gap keeps its meaning (`Perturbation`).
    """

    std: float
    dims: int
    tau: float = 0.5

    def __post_init__(self):
        if not (self.std >= 0 and math.isfinite(self.std)):
            raise ValueError(f"execution noise std must be a finite number >= 0, got {self.std!r}")
        if not (self.tau > 0 and math.isfinite(self.tau)):
            raise ValueError(f"execution noise correlation time must be > 0 s, got {self.tau!r}")
        if self.dims < 1:
            raise ValueError(f"execution noise needs at least one action entry, got dims={self.dims!r}")

    def sequence(self, dt: float, rng: np.random.Generator):
        """An endless stream of offsets, one per control step, starting from the stationary distribution."""
        keep = math.exp(-dt / self.tau)
        offset = rng.normal(0.0, self.std, self.dims)
        while True:
            yield offset
            offset = keep * offset + math.sqrt(1.0 - keep * keep) * rng.normal(0.0, self.std, self.dims)


class Perturbation:
    """`ExecutionNoise` applied to one episode: `executed(action, controller)` is what the env runs.

    Perturbed: every action that moves (a repeat of the previous one is a hold, run as it is), unless
    the controller's `perturbable` says no (an expert marks the moments where noise would leave a
    trace it must not, e.g. the end of a push into a place whose pose must not reveal the side)."""

    def __init__(self, noise: ExecutionNoise, dt: float, seed: int):
        self.noise = noise
        self._offsets = noise.sequence(dt, np.random.default_rng([seed, 2]))
        self._previous = None

    def executed(self, action: np.ndarray, controller) -> np.ndarray:
        offset = next(self._offsets)  # drawn every step, so where noise is off does not shift the rest
        moving = self._previous is None or not np.array_equal(action, self._previous)
        self._previous = action
        if not moving or not getattr(controller, "perturbable", True):
            return action
        executed = action.copy()
        executed[:self.noise.dims] += offset
        return executed


def run_episode(env, controller, *, seed: int | None = None, mode: str | None = None, initial_condition=None,
                controller_rng: np.random.Generator | None = None, max_steps: int | None = None,
                noise: ExecutionNoise | None = None) -> Episode:
    """Roll out `controller` (with `reset(ic, rng)` and `act(obs)`) until the episode is done.

    With `noise`, actions are executed perturbed (`Perturbation`); the recorded ones are the controller's."""
    obs, info = env.reset(seed=seed, mode=mode, initial_condition=initial_condition)
    ic = env.initial_condition
    controller.reset(ic, controller_rng if controller_rng is not None else np.random.default_rng([seed or 0, 1]))
    perturb = (Perturbation(noise, env.scene.control_period, seed or 0)
               if noise is not None and noise.std > 0 else None)
    recorder = FrameRecorder()
    while not info["done"] and (max_steps is None or len(recorder) < max_steps):
        action = np.asarray(controller.act(obs), dtype=np.float32)
        recorder.add(obs, action)
        obs, info = env.step(action if perturb is None else perturb.executed(action, controller))
    return Episode(
        frames=recorder.frames(),
        initial_condition=ic.to_dict(),
        mode=ic.mode,
        seed=-1 if seed is None else int(seed),
        outcome=episode_record(info),
    )


def dataset_keys(episode: Episode) -> dict[str, np.ndarray]:
    return {k: v for k, v in episode.frames.items() if k in (*IMAGE_KEYS, *LOWDIM_KEYS)}
