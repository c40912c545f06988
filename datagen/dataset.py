"""The lcdp dataset: one zarr group in zarr format 2, laid out as diffusion_policy's replay buffer.

    data/overhead_image   uint8   T x H x W x 3   (all episodes concatenated along time)
    data/wrist_image      uint8   T x H x W x 3
    data/proprio          float32 T x P
    data/action           float32 T x A
    data/state            float32 T x S
    meta/episode_ends     int64   E   cumulative exclusive ends
    meta/episode_*        one entry per episode (mode, seed, source, outcome, mirror link, JSON info)

Crash safety comes from the write order. An episode's frames are written first, then its
metadata, and `meta/episode_ends` is extended last. Each zarr file write is atomic (write to a
temporary file and rename), so a killed writer leaves at most a tail of frames and metadata past
the last complete episode.

One writer at a time: a `DatasetWriter` holds the folder's lock (`lcdp.durable.lock_folder`) and,
while it is open, the file `.lcdp-append.json` records that an append is in progress and how many
episodes were committed when it began. Only then may a tail of frames and metadata lie past the last
complete episode: readers ignore it and the next writer (the one before it was killed: it held the
lock) cuts it off. A dataset whose append was killed before lcdp recorded appends has such a tail
and no marker: readers open its committed episodes with a warning, writers refuse it until
`lcdp dataset check PATH --cut-tail` has cut the tail. Anything else that does not add up is damage, and every open refuses it with one
line (`validate`; `lcdp dataset check` prints them all): episode ends that are not strictly
increasing or do not match an array's length, arrays of different lengths, non-finite numbers,
modes or sources out of range, widths that disagree with the stored dims. Nothing is ever repaired.

The layout's names and errors are `dataset_layout`'s; the checks and the tail cut are
`dataset_integrity`'s; all are importable from here.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import zarr
from numcodecs import Blosc

from lcdp import durable
from lcdp.datagen.dataset_integrity import (append_in_progress, check_summary, cut_tail, tail_message, truncate,
                                            validate)
from lcdp.datagen.dataset_layout import (APPEND_MARKER, EPISODE_META, FORMAT, IMAGE_KEYS, LOWDIM_KEYS, MAX_SEED,
                                         SOURCES, DamagedDataset, NotAnLcdpDataset, open_group, open_root, read_only)

__all__ = ["APPEND_MARKER", "FORMAT", "IMAGE_KEYS", "LOWDIM_KEYS", "MAX_SEED", "SOURCES", "DamagedDataset",
           "Dataset", "DatasetWriter", "EpisodeMeta", "NotAnLcdpDataset", "append_in_progress", "check_summary",
           "cut_tail", "read_only", "tail_message", "validate"]

_IMAGE_CHUNK_FRAMES = 32
_LOWDIM_CHUNK_FRAMES = 4096
_META_CHUNK = 4096
_IMAGE_CODEC = Blosc(cname="zstd", clevel=3, shuffle=Blosc.BITSHUFFLE)
_LOWDIM_CODEC = Blosc(cname="lz4", clevel=5, shuffle=Blosc.SHUFFLE)


@dataclass(frozen=True)
class EpisodeMeta:
    mode: str
    seed: int
    source: str
    task_success: bool
    manipulation_completion: bool
    mirror_of: int
    info: dict


_warned_tails: set[Path] = set()


class Dataset:
    """Read-only view of an lcdp dataset, validated on open (`validate`; a damaged one raises
    DamagedDataset). Arrays are zarr arrays: slicing reads only the chunks hit. An unrecorded torn
    tail is warned about (once per process) and ignored; `self.tail` names it."""

    def __init__(self, path: str | Path, *, warn: bool = True):
        self.path = Path(path)
        n, problems, self.tail = validate(self.path)
        if problems:
            more = f" (and {len(problems) - 1} more: see `lcdp dataset check {self.path}`)" if len(problems) > 1 else ""
            raise DamagedDataset(f"{self.path} is damaged: {problems[0]}{more}; it is left as it is")
        if warn and self.tail and self.path.absolute() not in _warned_tails:
            _warned_tails.add(self.path.absolute())
            print(f"lcdp: warning: {tail_message(self.path, self.tail)}; reading its {n} complete episodes",
                  file=sys.stderr)
        root = open_root(self.path)
        self._data = root["data"]
        self._meta = root["meta"]
        self.attrs: dict = dict(root.attrs)
        self.keys: tuple[str, ...] = tuple(k for k in (*IMAGE_KEYS, *LOWDIM_KEYS) if k in self._data)
        self.episode_ends = np.asarray(self._meta["episode_ends"][:n], dtype=np.int64)
        self._episode_meta = {k: np.asarray(self._meta[k][:n]) for k in EPISODE_META}

    @property
    def task(self) -> str:
        return self.attrs["task"]

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.n_episodes else 0

    def episode_range(self, i: int) -> tuple[int, int]:
        if not 0 <= i < self.n_episodes:
            raise IndexError(f"episode {i} out of range (dataset has {self.n_episodes})")
        start = int(self.episode_ends[i - 1]) if i > 0 else 0
        return start, int(self.episode_ends[i])

    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends]))

    def array(self, key: str) -> zarr.Array:
        if key not in self.keys:
            raise KeyError(f"dataset {self.path} has no data/{key} (it has: {', '.join(self.keys)})")
        return self._data[key]

    def episode(self, i: int, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        start, end = self.episode_range(i)
        return {k: np.asarray(self.array(k)[start:end]) for k in (keys or self.keys)}

    def episode_meta(self, i: int) -> EpisodeMeta:
        self.episode_range(i)
        m = self._episode_meta
        info_start = int(m["episode_info_ends"][i - 1]) if i > 0 else 0
        info_bytes = bytes(self._meta["episode_info"][info_start : int(m["episode_info_ends"][i])])
        return EpisodeMeta(
            mode=self.attrs["modes"][int(m["episode_mode"][i])],
            seed=int(m["episode_seed"][i]),
            source=self.attrs["sources"][int(m["episode_source"][i])],
            task_success=bool(m["episode_task_success"][i]),
            manipulation_completion=bool(m["episode_manipulation_completion"][i]),
            mirror_of=int(m["episode_mirror_of"][i]),
            info=json.loads(info_bytes.decode()) if info_bytes else {},
        )

    def modes(self) -> list[str]:
        return [self.attrs["modes"][int(c)] for c in self._episode_meta["episode_mode"]]

    def seeds(self) -> np.ndarray:
        return self._episode_meta["episode_seed"].copy()

    def sources(self) -> list[str]:
        return [self.attrs["sources"][int(c)] for c in self._episode_meta["episode_source"]]

    def nbytes_on_disk(self) -> int:
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())


class DatasetWriter:
    """Appends whole episodes to a dataset, creating it when absent. Holds the folder's lock from
    construction to `close()` (or the end of the process); a second writer is refused (FolderBusy).

    `task_meta` is the task registry's description of the task (name, dims, cameras, rate, modes,
    scene version); it is stored in the group's attributes and must match on append.
    """

    def __init__(self, path: str | Path, task_meta: Mapping[str, Any]):
        self.path = Path(path)
        self.task_meta = dict(task_meta)
        self._check_target()
        try:
            self._lock = durable.lock_folder(self.path, "dataset")
        except PermissionError as err:
            raise PermissionError(f"cannot create the dataset {self.path}: {err.strerror or err} "
                                  f"(its folder {self.path.absolute().parent} must be writable)") from None
        try:
            if (self.path / ".zgroup").exists():
                self._open_existing()
            else:
                self._check_target()  # someone may have filled the folder before the lock was ours
                self._create()
            durable.write_json(self.path / APPEND_MARKER, {"pid": os.getpid(), "episodes": self.n_episodes})
        except BaseException:
            self._lock.release()
            raise
        self._closed = False

    def _check_target(self) -> None:
        """Refuse a path that cannot take episodes, before anything is created or locked."""
        if self.path.exists() and not self.path.is_dir():
            raise NotAnLcdpDataset(f"{self.path} is a file, not a dataset folder")
        if (self.path / ".zgroup").exists():
            # raises NotAnLcdpDataset for foreign groups, DamagedDataset for damaged ones
            tail = Dataset(self.path, warn=False).tail
            if tail:
                raise DamagedDataset(f"refusing to append: {tail_message(self.path, tail)} first")
            if any(read_only(d) for d in (self.path, self.path / "data", self.path / "meta") if d.is_dir()):
                raise PermissionError(f"{self.path} is read-only; cannot append episodes to it")
        elif self.path.exists():
            if any(p.name not in (durable.LOCK_FILE, *self._interrupted_create()) for p in self.path.iterdir()):
                raise NotAnLcdpDataset(f"{self.path} exists, is not empty and is not an lcdp dataset")
            if read_only(self.path):
                raise PermissionError(f"{self.path} is read-only; refusing to create a dataset in it")

    def _interrupted_create(self) -> list[str]:
        """The entries a `_create` killed between its renames left: an lcdp `.zattrs` and what came
        with it, but no `.zgroup` (so no reader ever saw a dataset here)."""
        try:
            ours = json.loads((self.path / ".zattrs").read_text()).get("format") == FORMAT
        except (OSError, ValueError, AttributeError):
            return []
        names = [n for n in (".zattrs", "data", "meta") if (self.path / n).exists()]
        return names if ours and not (self.path / ".zgroup").exists() else []

    def _open_existing(self) -> None:
        """Open for appending (the lock is ours): cut the torn tail of an append that was killed, and
        only when the dataset records one in progress; anything else is as `Dataset` validated it."""
        marker = append_in_progress(self.path)
        ds = Dataset(self.path)
        self._root = open_group(self.path, "r+")
        stored = self._root.attrs.get("task")
        if stored != self.task_meta["task"]:
            raise ValueError(
                f"{self.path} holds a {stored!r} dataset; refusing to append {self.task_meta['task']!r} episodes"
            )
        stored_version = str(self._root.attrs.get("scene_version", "1"))
        if stored_version != str(self.task_meta.get("scene_version", "1")):
            raise ValueError(f"{self.path} holds {stored!r} demos of scene version {stored_version}; refusing to "
                             f"append demos of scene version {self.task_meta.get('scene_version')}")
        if marker is not None:
            self._truncate_partial_tail(ds)

    def _create(self) -> None:
        """Build the empty group beside the target and move it in, its `.zgroup` last, so a reader
        never sees a half-created dataset."""
        staging = self.path.with_name(f".{self.path.name}.creating-{os.getpid()}")
        shutil.rmtree(staging, ignore_errors=True)
        root = open_group(staging, "w")
        root.attrs.update({"format": FORMAT, "sources": list(SOURCES), **self.task_meta})
        root.create_group("data")
        meta = root.create_group("meta")
        meta.create_array("episode_ends", shape=(0,), chunks=(_META_CHUNK,), dtype="int64", fill_value=0)
        for key, dtype in EPISODE_META.items():
            meta.create_array(key, shape=(0,), chunks=(_META_CHUNK,), dtype=dtype, fill_value=0)
        meta.create_array("episode_info", shape=(0,), chunks=(1 << 16,), dtype="uint8", fill_value=0)
        for name in self._interrupted_create():  # what a create killed between its renames moved in
            if (self.path / name).is_dir():
                shutil.rmtree(self.path / name)
            else:
                (self.path / name).unlink()
        for name in (".zattrs", "data", "meta", ".zgroup"):  # .zattrs (the format) first, .zgroup last
            os.replace(staging / name, self.path / name)
        staging.rmdir()
        durable.fsync_dir(self.path)
        self._root = open_group(self.path, "r+")

    def _truncate_partial_tail(self, ds: Dataset) -> None:
        truncate(self._root, ds.n_episodes, ds.n_frames)

    def close(self) -> None:
        """End the append (every episode `add_episode` returned is committed) and release the lock."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._lock.holders == 1:  # the last writer of this process on the folder
                self._truncate_partial_tail(Dataset(self.path))  # what a failed add_episode began
                (self.path / APPEND_MARKER).unlink(missing_ok=True)
                durable.fsync_dir(self.path)
        finally:  # the marker stays when the cut failed, so the next writer cuts the tail
            self._lock.release()

    @property
    def n_episodes(self) -> int:
        return self._root["meta"]["episode_ends"].shape[0]

    def _data_array(self, key: str, frames: np.ndarray) -> zarr.Array:
        data = self._root["data"]
        if key in data:
            arr = data[key]
            if arr.shape[1:] != frames.shape[1:] or arr.dtype != frames.dtype:
                raise ValueError(
                    f"data/{key}: episode frames are {frames.dtype}{frames.shape[1:]}, "
                    f"dataset holds {arr.dtype}{arr.shape[1:]}"
                )
            return arr
        is_image = key in IMAGE_KEYS
        chunk_t = _IMAGE_CHUNK_FRAMES if is_image else _LOWDIM_CHUNK_FRAMES
        return data.create_array(
            key,
            shape=(0, *frames.shape[1:]),
            chunks=(chunk_t, *frames.shape[1:]),
            dtype=frames.dtype,
            compressors=_IMAGE_CODEC if is_image else _LOWDIM_CODEC,
            fill_value=0,
        )

    @staticmethod
    def _append(arr: zarr.Array, values: np.ndarray) -> None:
        start = arr.shape[0]
        arr.resize((start + len(values), *arr.shape[1:]))
        arr[start:] = values

    def add_episode(
        self,
        frames: Mapping[str, np.ndarray],
        *,
        mode: str,
        seed: int,
        source: str,
        task_success: bool,
        manipulation_completion: bool,
        mirror_of: int = -1,
        info: Mapping[str, Any] | None = None,
    ) -> int:
        """Write one complete episode; returns its index. Nothing of it is visible until it returns."""
        durable.step(f"append episode {self.n_episodes} to {self.path.name}")
        modes = self._root.attrs["modes"]
        if mode not in modes:
            raise ValueError(f"mode {mode!r} is not one of this task's modes {modes}")
        if source not in SOURCES:
            raise ValueError(f"source {source!r} is not one of {SOURCES}")
        arrays = {k: np.asarray(v) for k, v in frames.items()}
        unknown = set(arrays) - set(IMAGE_KEYS) - set(LOWDIM_KEYS)
        if unknown:
            raise ValueError(f"unknown data keys {sorted(unknown)}")
        lengths = {k: len(v) for k, v in arrays.items()}
        if len(set(lengths.values())) != 1 or 0 in lengths.values():
            raise ValueError(f"an episode needs the same non-zero number of frames for every key, got {lengths}")
        existing = set(self._root["data"].array_keys())
        if existing and existing != set(arrays):
            raise ValueError(f"episode has keys {sorted(arrays)}, dataset has {sorted(existing)}")
        dims, image_shape = self._root.attrs.get("dims") or {}, self._root.attrs.get("image_shape")
        for key, values in arrays.items():
            want = [int(dims[key])] if key in dims else list(image_shape or []) if key in IMAGE_KEYS else None
            if want and list(values.shape[1:]) != want:
                raise ValueError(f"data/{key}: episode frames are {list(values.shape[1:])}, the dataset's "
                                 f"{'dims' if key in dims else 'image_shape'} say {want}")
            if key in LOWDIM_KEYS:
                arrays[key] = values = values.astype(np.float32, copy=False)
                if not np.all(np.isfinite(values)):
                    raise ValueError(f"data/{key} holds non-finite values; refusing to write the episode")
            elif values.dtype != np.uint8:
                raise ValueError(f"data/{key} must be uint8 images, got {values.dtype}")
        for key, values in arrays.items():
            self._append(self._data_array(key, values), values)

        meta = self._root["meta"]
        info_bytes = np.frombuffer(json.dumps(dict(info or {})).encode(), dtype=np.uint8)
        self._append(meta["episode_info"], info_bytes)
        n_frames = next(iter(lengths.values()))
        end = (int(meta["episode_ends"][-1]) if meta["episode_ends"].shape[0] else 0) + n_frames
        row = {
            "episode_mode": modes.index(mode),
            "episode_seed": seed,
            "episode_source": SOURCES.index(source),
            "episode_task_success": task_success,
            "episode_manipulation_completion": manipulation_completion,
            "episode_mirror_of": mirror_of,
            "episode_info_ends": meta["episode_info"].shape[0],
        }
        for key, value in row.items():
            self._append(meta[key], np.asarray([value], dtype=EPISODE_META[key]))
        self._append(meta["episode_ends"], np.asarray([end], dtype=np.int64))  # the commit point
        return meta["episode_ends"].shape[0] - 1

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *_) -> None:
        self.close()
