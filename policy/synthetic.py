"""Small synthetic datasets in the lcdp format, for tests and `bench_train` without real data.

Smooth planar trajectories: the pusher position (proprio) follows a per-episode curve, the action is
the next position (the target the pusher moves to), the state adds a block pose. Images draw the pusher
as a bright disc (overhead) and a position-dependent shading (wrist), so they carry the same
information as the proprio.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..datagen.dataset import DatasetWriter
from ..envs.spec import TaskSpec


def synthetic_spec(task: str = "push-return", image_size: int = 128, proprio: int = 2, action: int = 2,
                   state: int = 5) -> TaskSpec:
    """The TaskSpec of a synthetic dataset: two modes, 10 fps, the usual two cameras at image_size."""
    return TaskSpec(name=task, modes=("left", "right"), fps=10, time_limit=10.0,
                    dims={"proprio": proprio, "action": action, "state": state},
                    image_shape=(image_size, image_size, 3), scene_version="synthetic-1")


def task_meta(task: str = "push-return", image_size: int = 128, proprio: int = 2, action: int = 2, state: int = 5) -> dict:
    """The task metadata (and observation schema) a synthetic dataset's attributes hold."""
    return synthetic_spec(task, image_size, proprio, action, state).to_meta()


def _render(pos: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    t = len(pos)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / (size - 1) * 2 - 1
    over = np.zeros((t, size, size, 3), np.uint8)
    wrist = np.zeros((t, size, size, 3), np.uint8)
    for i, (x, y) in enumerate(pos[:, :2]):
        d2 = (xx - x) ** 2 + (yy - y) ** 2
        disc = np.clip(1.0 - d2 / 0.08, 0.0, 1.0)
        over[i, ..., 0] = (255 * disc).astype(np.uint8)
        over[i, ..., 1] = (80 + 60 * xx).astype(np.uint8)
        shade = 0.5 + 0.25 * (xx * x + yy * y)
        wrist[i, ..., 1] = np.clip(255 * shade, 0, 255).astype(np.uint8)
        wrist[i, ..., 2] = np.clip(255 * disc * 0.5, 0, 255).astype(np.uint8)
    return over, wrist


def make_dataset(path: str | Path, n_episodes: int = 6, length: int = 40, image_size: int = 32, seed: int = 0,
                 task: str = "push-return", proprio_dim: int = 2, images: bool = True,
                 lengths: list[int] | None = None, drop_keys: tuple[str, ...] = ()) -> Path:
    rng = np.random.default_rng(seed)
    meta = task_meta(task, image_size, proprio_dim, proprio_dim, 5)
    with DatasetWriter(path, meta) as w:
        for e in range(n_episodes):
            n = lengths[e] if lengths else length
            mode = meta["modes"][e % 2]
            sign = -1.0 if mode == "left" else 1.0
            phase = rng.uniform(0, 2 * np.pi)
            tt = np.arange(n + 1) / 10.0
            base = np.stack([0.6 * np.sin(0.8 * tt + phase) * sign, 0.5 * np.cos(0.6 * tt + phase)], axis=1)
            if proprio_dim > 2:
                extra = np.stack([np.sin(0.3 * (k + 1) * tt + phase) * 0.5 for k in range(proprio_dim - 2)], axis=1)
                base = np.concatenate([base, extra], axis=1)
            pos = base.astype(np.float32)
            proprio = pos[:-1]
            action = pos[1:]  # the next position: action = future proprio
            block = np.stack([0.3 * sign * np.ones(n), 0.1 * np.sin(tt[:-1]), 0.05 * tt[:-1]], axis=1)
            state = np.concatenate([proprio[:, :2], block], axis=1).astype(np.float32)
            frames = {"proprio": proprio, "action": action, "state": state}
            if images:
                frames["overhead_image"], frames["wrist_image"] = _render(proprio, image_size)
            for k in drop_keys:
                frames.pop(k, None)
            w.add_episode(frames, mode=mode, seed=int(seed * 1000 + e), source="scripted", task_success=True,
                          manipulation_completion=True)
    return Path(path)
