"""What a task looks like from outside a scene: shapes, names, rates. Stored in datasets and checkpoints."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

CAMERAS = ("overhead", "wrist")


@dataclass(frozen=True)
class TaskSpec:
    name: str
    modes: tuple[str, ...]
    fps: float
    time_limit: float
    dims: dict = field(default_factory=dict)  # {"proprio": P, "action": A, "state": S}
    cameras: tuple[str, ...] = CAMERAS
    image_shape: tuple[int, int, int] = (128, 128, 3)
    scene_version: str = "1"
    # Human-readable meaning of each entry of the low-dimensional vectors.
    layout: dict = field(default_factory=dict)

    def to_meta(self) -> dict:
        """The task metadata written into a dataset's attributes (and, by training, a checkpoint)."""
        meta = asdict(self)
        meta["task"] = meta.pop("name")
        meta["modes"] = list(self.modes)
        meta["cameras"] = list(self.cameras)
        meta["image_shape"] = list(self.image_shape)
        return meta
