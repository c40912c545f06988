"""Trial videos: both cameras side by side with the outcome written on them (animated GIF)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw


def write_trial_video(folder: Path, trial, record: dict, frames: list[np.ndarray], scale: int = 2) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    outcome = "SUCCESS" if record["task_success"] else f"FAIL: {record.get('failure_reason')}"
    images = []
    for k, frame in enumerate(frames):
        image = Image.fromarray(frame).resize((frame.shape[1] * scale, frame.shape[0] * scale), Image.NEAREST)
        draw = ImageDraw.Draw(image)
        draw.rectangle([0, 0, image.width, 14], fill=(0, 0, 0))
        draw.text((3, 1), f"trial {trial.index} {trial.mode}  t={k / 10:4.1f}s  {outcome}", fill=(255, 255, 255))
        images.append(image)
    path = folder / f"trial_{trial.index:04d}_{trial.mode}.gif"
    images[0].save(path, save_all=True, append_images=images[1:], duration=100, loop=0, optimize=True)
    return path
