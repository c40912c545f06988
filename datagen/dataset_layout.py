"""The lcdp dataset's layout: its format tag, array names, sources and per-episode metadata, the
errors a dataset that is not one (or is damaged) raises, and opening its zarr group (format 2).
`lcdp.datagen.dataset` describes the layout and reads and writes it; `dataset_integrity` checks it."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import zarr

FORMAT = "lcdp-dataset/1"
IMAGE_KEYS = ("overhead_image", "wrist_image")
LOWDIM_KEYS = ("proprio", "action", "state")
SOURCES = ("scripted", "teleop", "mirror")
APPEND_MARKER = ".lcdp-append.json"
MAX_SEED = 2**62  # episode (and trial) seeds, stored as int64, with room to count up from any accepted one

# Per-episode metadata arrays (beside meta/episode_ends) and their dtypes.
EPISODE_META = {
    "episode_mode": "int8",  # index into attrs["modes"]
    "episode_seed": "int64",
    "episode_source": "int8",  # index into attrs["sources"]
    "episode_task_success": "bool",
    "episode_manipulation_completion": "bool",
    "episode_mirror_of": "int64",  # index of the episode this one mirrors, -1 if none
    "episode_info_ends": "int64",  # cumulative ends into meta/episode_info (UTF-8 JSON bytes)
}


class NotAnLcdpDataset(ValueError):
    """Raised when a path does not hold an lcdp dataset."""


class DamagedDataset(NotAnLcdpDataset):
    """The dataset's arrays do not add up (see `validate`)."""


def read_only(path: Path) -> bool:
    """A folder this process may not write, or whose owner has made it read-only (root included)."""
    return not os.access(path, os.W_OK | os.X_OK) or not os.stat(path).st_mode & stat.S_IWUSR


def open_group(path: Path, mode: str) -> zarr.Group:
    return zarr.open_group(str(path), mode=mode, zarr_format=2)


def open_root(path: Path) -> zarr.Group:
    try:
        root = open_group(path, "r")
    except Exception as err:  # zarr raises several types for "no group here"
        raise NotAnLcdpDataset(f"{path} is not an lcdp dataset (no zarr group: {err})") from None
    if root.attrs.get("format") != FORMAT:
        raise NotAnLcdpDataset(
            f"{path} is not an lcdp dataset (attribute 'format' is {root.attrs.get('format')!r}, expected {FORMAT!r})"
        )
    missing = [k for k in ("data", "meta", *(f"meta/{m}" for m in ("episode_ends", *EPISODE_META, "episode_info")))
               if k not in root]
    if missing:
        raise NotAnLcdpDataset(f"{path} is not an lcdp dataset (missing {', '.join(missing)})")
    return root


