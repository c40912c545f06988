"""Mirroring a saved demo into the other mode: replay its mirrored actions from the mirrored initial state.

A task is mirrored when its TaskDef gives a `Mirror` (`TaskDef.mirror_for(scene)`, see
`lcdp.envs.mirror`): push-and-return reflects across x = 0, so a demo from the left spawn marker
becomes one from the right; grasp-and-return reflects across y = 0, so a demo from the left mat
becomes one from the right mat. A task without one (push-T, whose goal T at 45 degrees would face
the wrong way reflected) keeps its demos as they are. The session mirrors only demos that are a task
success.

The replay runs in its own `Env` with cameras (no Meshcat), so observations are re-rendered, and it
runs until the task monitor says the episode is over or the original's number of steps is used.
The mirrored demo is kept only if the monitor scores it a task success.
"""

from __future__ import annotations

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


def why_not_mirrored(task) -> str:
    """The operator's one line on why demos of `task` (a TaskDef without a mirror) are not mirrored."""
    return f"{task.name} has no mirror (its TaskDef's mirror is None): demos are not mirrored"


class Mirrorer:
    """Replays mirrored demos of `task` (a TaskDef) through its `mirror` in a private camera-equipped Env
    (built on first use)."""

    def __init__(self, task, mirror, env=None):
        self.task = task
        self.reflect = mirror
        self._env = env

    @property
    def env(self):
        if self._env is None:
            self._env = self.task.make_env(cameras=True)
        return self._env

    def mirror(self, initial_condition, actions: np.ndarray, seed: int) -> Episode:
        ic = self.reflect.initial_condition(initial_condition)
        mirrored_actions = np.asarray(self.reflect.action(np.asarray(actions)), dtype=np.float32)
        return run_episode(self.env, _Replay(mirrored_actions), seed=seed, initial_condition=ic,
                           max_steps=len(mirrored_actions))
