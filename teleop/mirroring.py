"""Mirroring a saved demo into the other mode: replay its mirrored actions from the mirrored initial state.

push-and-return is symmetric about x = 0 (`lcdp.envs.mirror`), so a demo from the left spawn marker
reflects into one from the right. push-T is not: its goal is a T at 45 degrees, so a reflected T
would face the wrong way; push-T demos are never mirrored. grasp-and-return is symmetric about
y = 0; its scene mirrors when it provides `mirror_initial_condition(ic)` and `mirror_action(actions)`.

The replay runs in its own `Env` with cameras (no Meshcat), so observations are re-rendered, and it
runs until the task monitor says the episode is over or the original's number of steps is used.
The mirrored demo is kept only if the monitor scores it a task success.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcdp.datagen.rollout import Episode, run_episode


class _Replay:
    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, dtype=np.float32)

    def reset(self, ic, rng) -> None:
        self.k = 0

    def act(self, obs) -> np.ndarray:
        a = self.actions[min(self.k, len(self.actions) - 1)]
        self.k += 1
        return a


@dataclass
class MirrorFunctions:
    initial_condition: object  # ic -> mirrored ic
    action: object  # (T x A) actions -> mirrored actions


def mirror_functions(task: str, scene) -> MirrorFunctions | None:
    """How to mirror demos of `task`, or None when the task is not mirror-symmetric (push-T)."""
    import lcdp.envs

    mirror = lcdp.envs.get_task(task).mirror_for(scene)
    if mirror is not None:
        return MirrorFunctions(mirror.initial_condition, mirror.action)
    if hasattr(scene, "mirror_initial_condition") and hasattr(scene, "mirror_action"):
        return MirrorFunctions(scene.mirror_initial_condition, scene.mirror_action)
    return None


def why_not_mirrored(task: str) -> str:
    if task == "push-t":
        return "push-T is not mirror-symmetric (its goal T is at 45 degrees): demos are not mirrored"
    return f"{task}: its scene provides no mirroring functions: demos are not mirrored"


class Mirrorer:
    """Replays mirrored demos in a private camera-equipped Env (built on first use)."""

    def __init__(self, task: str, functions: MirrorFunctions, env=None):
        self.task = task
        self.functions = functions
        self._env = env

    @property
    def env(self):
        if self._env is None:
            import lcdp.envs

            self._env = lcdp.envs.make(self.task, cameras=True)
        return self._env

    def mirror(self, initial_condition, actions: np.ndarray, seed: int) -> Episode:
        ic = self.functions.initial_condition(initial_condition)
        mirrored_actions = np.asarray(self.functions.action(np.asarray(actions)), dtype=np.float32)
        return run_episode(self.env, _Replay(mirrored_actions), seed=seed, initial_condition=ic,
                           max_steps=len(mirrored_actions))
