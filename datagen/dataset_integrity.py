"""Checking a dataset against its layout (`validate`: every open runs it), cutting a torn tail past
the last complete episode (`cut_tail`, `truncate`) and what `lcdp dataset check` reports
(`check_summary`). The rules are in `lcdp.datagen.dataset`'s docstring."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import zarr

from lcdp import durable
from lcdp.datagen.dataset_layout import (APPEND_MARKER, EPISODE_META, IMAGE_KEYS, LOWDIM_KEYS, DamagedDataset,
                                         open_group, open_root)


def _valid_tail(ends: np.ndarray, previous: int, n_frames: int) -> int:
    """Leading entries of an interrupted append's `episode_ends` that describe complete episodes.

    A writer killed between growing `episode_ends` and filling the new entry leaves a fill value
    (0) at the end; such entries are not strictly increasing and are dropped here.
    """
    count = 0
    for end in ends:
        if end <= previous or end > n_frames:
            break
        previous = int(end)
        count += 1
    return count


def append_in_progress(path: Path) -> dict | None:
    """What the marker of an unfinished append says (episodes committed when it began), or None."""
    try:
        marker = json.loads((Path(path) / APPEND_MARKER).read_text())
        return {"episodes": int(marker["episodes"]), "pid": marker.get("pid")}
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError, OSError) as err:
        raise DamagedDataset(f"{path}: {APPEND_MARKER} is unreadable ({err})") from None


def _layout_problems(meta, lengths: dict[str, int], marker: dict | None) -> tuple[int, list[str], list[str]]:
    """The number of complete episodes, what does not add up in the arrays' lengths and ends, and
    (without a marker) the arrays that run past the last complete episode: an unrecorded torn tail."""
    ends = np.asarray(meta["episode_ends"][:], dtype=np.int64)
    meta_lengths = {k: meta[k].shape[0] for k in EPISODE_META}
    problems: list[str] = []
    committed = len(ends)
    if marker is not None:
        committed = marker["episodes"]
        if committed > len(ends):
            problems.append(f"{APPEND_MARKER} says {committed} episodes were committed, meta/episode_ends holds "
                            f"{len(ends)}")
            committed = len(ends)
    previous = 0
    for i, end in enumerate(ends[:committed]):
        if end <= previous:
            problems.append(f"meta/episode_ends is not strictly increasing: entry {i} is {end} after {previous}")
            break
        previous = int(end)
    n = committed
    if marker is not None:
        n += _valid_tail(ends[committed:], previous, min(lengths.values(), default=0))
        n = max(committed, min(n, *meta_lengths.values()))
    frames = int(ends[n - 1]) if n else 0
    tail = []
    for key, length in {**{f"data/{k}": v for k, v in lengths.items()},
                        **{f"meta/{k}": v for k, v in meta_lengths.items()}}.items():
        want = n if key.startswith("meta/") else frames
        unit = "entries" if key.startswith("meta/") else "frames"
        if length < want:
            problems.append(f"{key} has {length} {unit}, meta/episode_ends says {want}")
        elif marker is None and length > want:
            tail.append(f"{key} {length - want} {unit}")
    return n, problems, tail


def _value_problems(root, attrs: dict, n: int, frames: int) -> list[str]:
    """Modes, sources, mirror links, info ends, widths and finiteness of the first `n` episodes."""
    data, meta = root["data"], root["meta"]
    problems = []
    for key, names in (("episode_mode", attrs.get("modes") or []), ("episode_source", attrs.get("sources") or [])):
        codes = np.asarray(meta[key][:n])
        if n and (codes.min() < 0 or codes.max() >= len(names)):
            bad = int(np.flatnonzero((codes < 0) | (codes >= len(names)))[0])
            problems.append(f"meta/{key} of episode {bad} is {codes[bad]}, outside 0..{len(names) - 1} ({names})")
    mirror = np.asarray(meta["episode_mirror_of"][:n])
    if n and (mirror.min() < -1 or mirror.max() >= n):
        problems.append(f"meta/episode_mirror_of names an episode outside -1..{n - 1}")
    info_ends = np.asarray(meta["episode_info_ends"][:n], dtype=np.int64)
    if n and (np.any(np.diff(np.concatenate([[0], info_ends])) < 0) or info_ends[-1] > meta["episode_info"].shape[0]):
        problems.append("meta/episode_info_ends go backwards or past meta/episode_info")
    dims = attrs.get("dims") or {}
    for key in data.array_keys():
        arr = data[key]
        if key in LOWDIM_KEYS:
            if arr.ndim != 2 or (key in dims and arr.shape[1] != int(dims[key])):
                problems.append(f"data/{key} is {arr.shape[1:]} per frame, the dataset's dims say {key} = {dims.get(key)}")
            values = np.asarray(arr[:frames])
            if not np.all(np.isfinite(values)):
                frame = int(np.flatnonzero(~np.all(np.isfinite(values.reshape(len(values), -1)), axis=1))[0])
                problems.append(f"data/{key} holds a non-finite value (NaN or Inf) at frame {frame}")
        elif key in IMAGE_KEYS and attrs.get("image_shape") and list(arr.shape[1:]) != list(attrs["image_shape"]):
            problems.append(f"data/{key} frames are {list(arr.shape[1:])}, the dataset's image_shape is "
                            f"{list(attrs['image_shape'])}")
    return problems


def validate(path: str | Path) -> tuple[int, list[str], list[str]]:
    """Open the dataset at `path` read-only and check it (the rules: `lcdp.datagen.dataset`'s docstring): the number of
    complete episodes, every problem found and an unrecorded torn tail (`_layout_problems`). Raises
    NotAnLcdpDataset when it is not one at all."""
    path = Path(path)
    for attempt in range(3):  # a writer beginning or ending an append between the reads: read again
        if attempt:
            time.sleep(0.05)
        marker = append_in_progress(path)
        root = open_root(path)
        data, meta = root["data"], root["meta"]
        lengths = {k: data[k].shape[0] for k in data.array_keys()}
        n, problems, tail = _layout_problems(meta, lengths, marker)
        if not problems:
            problems = _value_problems(root, dict(root.attrs), n, int(meta["episode_ends"][n - 1]) if n else 0)
        if not problems:
            break
    return n, problems, tail


def tail_message(path: Path, tail: list[str]) -> str:
    return (f"{path} has a torn tail past its last complete episode ({', '.join(tail)}), left by an append "
            f"killed before lcdp recorded appends; `lcdp dataset check {path} --cut-tail` removes it")


def cut_tail(path: str | Path) -> list[str]:
    """Cut what lies past the last complete episode of the dataset at `path` (an unrecorded torn tail,
    or that of an append whose writer died), holding its lock; refuses a damaged dataset. Returns what
    was cut."""
    path = Path(path)
    with durable.lock_folder(path, "dataset"):
        n, problems, tail = validate(path)
        if problems:
            raise DamagedDataset(f"{path} is damaged: {problems[0]}; --cut-tail cuts only a tail past the last "
                                 "complete episode, so it is left as it is")
        root = open_group(path, "r+")
        truncate(root, n, int(root["meta"]["episode_ends"][n - 1]) if n else 0)
        (path / APPEND_MARKER).unlink(missing_ok=True)
        durable.fsync_dir(path)
    return tail


def truncate(root: zarr.Group, n: int, n_frames: int) -> None:
    """Cut every array to the first `n` episodes (`n_frames` frames)."""
    data, meta = root["data"], root["meta"]
    for key in data.array_keys():
        if data[key].shape[0] != n_frames:
            data[key].resize((n_frames, *data[key].shape[1:]))
    for key in ("episode_ends", *EPISODE_META):
        if meta[key].shape[0] != n:
            meta[key].resize((n,))
    info_end = int(meta["episode_info_ends"][n - 1]) if n else 0
    if meta["episode_info"].shape[0] != info_end:
        meta["episode_info"].resize((info_end,))


def check_summary(path: str | Path) -> dict:
    """What `lcdp dataset check` reports: the problems `validate` finds and what the dataset holds."""
    n, problems, tail = validate(path)
    marker = append_in_progress(Path(path))
    root = open_root(Path(path))
    attrs, meta = dict(root.attrs), root["meta"]
    modes, sources = attrs.get("modes") or [], attrs.get("sources") or []

    def counts(key: str, names: list) -> dict:
        codes, got = np.asarray(meta[key][:n]), {}
        for c in codes:
            name = names[c] if 0 <= c < len(names) else f"#{c}"
            got[name] = got.get(name, 0) + 1
        return got

    return {"path": str(path), "task": attrs.get("task"), "episodes": n,
            "frames": int(meta["episode_ends"][n - 1]) if n else 0,
            "modes": counts("episode_mode", modes), "sources": counts("episode_source", sources),
            "arrays": {k: list(root["data"][k].shape) for k in root["data"].array_keys()},
            "append_in_progress": marker["pid"] if marker else None, "problems": problems,
            "unrecorded_tail": tail}

