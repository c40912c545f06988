"""What a task looks like from outside a scene: shapes, names, rates. Stored in datasets and checkpoints.

Words: a `TaskSpec` is this description (plain data, made by a scene); a `TaskDef` (tasks.py) is the
registry's entry, which also builds the scene, expert and mirror; a task's *name* is a string; the
*task metadata* is the dict `TaskSpec.to_meta()` gives, as a dataset's attributes hold it.

`ObsSchema` (`TaskSpec.schema()`) is the observation and action part of a TaskSpec, the role
diffusion_policy's `shape_meta` plays: per observation key its shape, dtype and kind (`rgb`: a
camera's H x W x 3 uint8 frames, key `<camera>_image`; `low_dim`: a float32 vector, `proprio` and
`state`), and the action's width. Datasets store it (attribute `schema`) and so do checkpoints
(config.json `schema`); data written before it was stored gets it from its dims, cameras and
image shape (`ObsSchema.from_meta`), the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

CAMERAS = ("overhead", "wrist")
IMAGE_SHAPE = (128, 128, 3)
RGB, LOW_DIM = "rgb", "low_dim"
IMAGE_SUFFIX = "_image"


def image_key(camera: str) -> str:
    """The observation key of a camera's frames."""
    return f"{camera}{IMAGE_SUFFIX}"


def camera_of(key: str) -> str:
    """The camera whose frames an observation key holds (the inverse of image_key)."""
    return key[: -len(IMAGE_SUFFIX)]


@dataclass(frozen=True)
class ObsKey:
    """One observation key: per-frame shape, dtype and kind (RGB or LOW_DIM)."""

    shape: tuple[int, ...]
    dtype: str
    kind: str


@dataclass(frozen=True)
class ObsSchema:
    """The observation keys of a task (name -> ObsKey, cameras first) and the action's width."""

    obs: Mapping[str, ObsKey]
    action_dim: int

    def __contains__(self, key: str) -> bool:
        return key in self.obs

    def __getitem__(self, key: str) -> ObsKey:
        if key not in self.obs:
            raise KeyError(f"the observation schema has no key {key!r} (it has {', '.join(self.obs)})")
        return self.obs[key]

    def is_rgb(self, key: str) -> bool:
        return self[key].kind == RGB

    def dim(self, key: str) -> int:
        """The width of a low-dim key."""
        return int(self[key].shape[0])

    @property
    def rgb_keys(self) -> list[str]:
        return [k for k, v in self.obs.items() if v.kind == RGB]

    @property
    def cameras(self) -> list[str]:
        return [camera_of(k) for k in self.rgb_keys]

    @property
    def image_shape(self) -> tuple[int, ...] | None:
        """The frames' H x W x 3 (every camera's is the same), None without cameras."""
        return self.obs[self.rgb_keys[0]].shape if self.rgb_keys else None

    def shape_of(self, key: str) -> tuple[int, ...]:
        """Per-frame shape of an observation key or of `action`."""
        return (self.action_dim,) if key == "action" else self[key].shape

    def with_cameras(self, cameras) -> "ObsSchema":
        """This schema with the frames of `cameras` only (a dataset holding some of the task's cameras)."""
        keep = {image_key(c) for c in cameras}
        return ObsSchema({k: v for k, v in self.obs.items() if v.kind != RGB or k in keep}, self.action_dim)

    def differences(self, other: "ObsSchema") -> list[str]:
        """How `other` differs from this schema, one phrase per key ([] when equal)."""
        out = [f"{k} {self.describe(k)} vs {other.describe(k)}" for k in dict.fromkeys([*self.obs, *other.obs])
               if self.obs.get(k) != other.obs.get(k)]
        if self.action_dim != other.action_dim:
            out.append(f"action ({self.action_dim},) vs ({other.action_dim},)")
        return out

    def describe(self, key: str) -> str:
        v = self.obs.get(key)
        return "absent" if v is None else f"{v.kind} {tuple(v.shape)} {v.dtype}"

    def to_dict(self) -> dict:
        return {"obs": {k: {"shape": list(v.shape), "dtype": v.dtype, "kind": v.kind} for k, v in self.obs.items()},
                "action": {"shape": [int(self.action_dim)]}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ObsSchema":
        try:
            obs = {str(k): ObsKey(tuple(int(n) for n in v["shape"]), str(v["dtype"]), str(v["kind"]))
                   for k, v in dict(d["obs"]).items()}
            (action,) = d["action"]["shape"]
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"not an observation schema ({type(err).__name__}: {err}): {dict(d)!r}") from None
        bad = [k for k, v in obs.items() if v.kind not in (RGB, LOW_DIM)]
        if bad:
            raise ValueError(f"observation schema: key {bad[0]!r} has kind {obs[bad[0]].kind!r}, not {RGB!r} or "
                             f"{LOW_DIM!r}")
        return cls(obs, int(action))

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> "ObsSchema":
        """The schema a dataset's attributes or a checkpoint's task metadata hold; for data written before
        the schema was stored, the one its dims, cameras and image shape give."""
        if meta.get("schema") is not None:
            return cls.from_dict(meta["schema"])
        dims = dict(meta.get("dims") or {})
        if not dims.get("proprio") or not dims.get("action"):
            raise ValueError(f"the task metadata has neither a schema nor dims with proprio and action: {dims}")
        return TaskSpec(str(meta.get("task", "")), (), 0.0, 0.0, dims=dims,
                        cameras=tuple(meta.get("cameras", CAMERAS)),
                        image_shape=tuple(meta.get("image_shape", IMAGE_SHAPE))).schema()


@dataclass(frozen=True)
class TaskSpec:
    name: str
    modes: tuple[str, ...]
    fps: float
    time_limit: float
    dims: dict = field(default_factory=dict)  # {"proprio": P, "action": A, "state": S}
    cameras: tuple[str, ...] = CAMERAS
    image_shape: tuple[int, int, int] = IMAGE_SHAPE
    scene_version: str = "1"
    # Human-readable meaning of each entry of the low-dimensional vectors.
    layout: dict = field(default_factory=dict)

    def schema(self) -> ObsSchema:
        """The observation keys (cameras, then state when the task has one, then proprio) and the action."""
        obs = {image_key(c): ObsKey(tuple(int(n) for n in self.image_shape), "uint8", RGB) for c in self.cameras}
        for key in ("state", "proprio"):
            if self.dims.get(key):
                obs[key] = ObsKey((int(self.dims[key]),), "float32", LOW_DIM)
        return ObsSchema(obs, int(self.dims["action"]))

    def to_meta(self) -> dict:
        """The task metadata written into a dataset's attributes (and, by training, a checkpoint)."""
        meta = asdict(self)
        meta["task"] = meta.pop("name")
        meta["modes"] = list(self.modes)
        meta["cameras"] = list(self.cameras)
        meta["image_shape"] = list(self.image_shape)
        meta["schema"] = self.schema().to_dict()
        return meta
