"""LeRobot v3.0 datasets to lcdp datasets (`lcdp dataset import-lerobot SRC DST`).

Reads what `export_lerobot` writes (and, with `--task`, a LeRobot dataset from elsewhere whose features
match a registered task's: observation.state = proprio, observation.environment_state = state, action,
observation.images.<camera>), episode by episode through meta/episodes/, into a new lcdp dataset written
by `DatasetWriter`. PNG frames come back bit for bit; video frames are decoded (H.264 is lossy).

lcdp's episode metadata comes from the `lcdp/` episode fields. A dataset from elsewhere has none: its
episodes are imported as `teleop` demonstrations (a LeRobot dataset holds recorded demonstrations) with
both success flags set, seed = the LeRobot episode index, and mode `--mode` (required for a task with
several modes); their info records where they came from.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from lcdp.datagen.formats.lerobot import LCDP_META, LOWDIM, VIDEO_PATH, camera_key, import_pyarrow
from lcdp.envs.spec import ObsSchema


def _read_json(path: Path) -> dict:
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: not a LeRobot v3.0 dataset folder")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a JSON {type(data).__name__}, not an object: not a LeRobot v3.0 dataset")
    return data


def _inside(src: Path, relative: str, field: str) -> Path:
    """`src / relative`, refused unless it resolves inside `src` (an absolute path or `..` would not)."""
    root = src.resolve()
    path = (root / relative).resolve()
    if not path.is_relative_to(root):
        raise ValueError(f"{src}/meta/info.json: {field} {relative!r} leads outside the dataset folder; refusing "
                         "to read it")
    return path


def _task_meta(src: Path, info: dict, task: str | None) -> dict:
    """The lcdp dataset attributes: those the export kept, or the registry's for `task`."""
    if (src / LCDP_META).exists() and not task:
        attrs = _read_json(src / LCDP_META)["attrs"]
        return {k: v for k, v in attrs.items() if k not in ("format", "sources")}
    if not task:
        raise ValueError(f"{src} was not exported by lcdp (no {LCDP_META}); pass --task NAME, the lcdp task "
                         "its features belong to")
    from lcdp.envs import get_task

    meta = get_task(task).spec.to_meta()
    if float(meta["fps"]) != float(info["fps"]):
        raise ValueError(f"{src} runs at {info['fps']} fps, task {task} at {meta['fps']}")
    meta["images"] = any(camera_key(c) in info["features"] for c in meta["cameras"])
    return meta


def _check_features(src: Path, feats: dict, meta: dict, warn) -> list[str]:
    """The cameras to import; raises if a low-dimensional feature is missing or has the wrong size, and
    warns by name about cameras the task has no place for."""
    for key, name in LOWDIM.items():
        want = [int(meta["dims"][key])]
        if name not in feats or list(feats[name]["shape"]) != want:
            got = feats.get(name, {}).get("shape")
            raise ValueError(f"{src}: feature {name} (lcdp {key}) must have shape {want}, found {got}")
    cameras = [c for c in meta.get("cameras", []) if camera_key(c) in feats]
    unmapped = sorted(k for k in feats if k.startswith(camera_key("")) and k not in map(camera_key, cameras))
    if unmapped:
        warn(f"{src}: not importing {', '.join(unmapped)}: task {meta['task']} has cameras "
             f"{', '.join(meta.get('cameras', [])) or 'none'}")
    return cameras


def _episodes(pq, src: Path) -> list[dict]:
    files = sorted((src / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{src}/meta/episodes holds no parquet file")
    rows = [row for f in files for row in pq.read_table(f).to_pylist()]
    return sorted(rows, key=lambda r: r["episode_index"])


def _vectors(column, n: int) -> np.ndarray:
    return np.asarray(column.combine_chunks().flatten().to_numpy(zero_copy_only=False), dtype=np.float32).reshape(n, -1)


def _png_frames(column) -> np.ndarray:
    from PIL import Image

    images = column.combine_chunks().field("bytes").to_pylist()
    if any(b is None for b in images):
        raise ValueError("image frames stored by path, not embedded in the parquet file, cannot be imported")
    return np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in images])


def _episode_meta(row: dict, modes: list[str], mode: str | None, src: Path) -> dict:
    if "lcdp/mode" in row:
        return {"mode": row["lcdp/mode"], "seed": row["lcdp/seed"], "source": row["lcdp/source"],
                "task_success": row["lcdp/task_success"], "manipulation_completion": row["lcdp/manipulation_completion"],
                "mirror_of": row["lcdp/mirror_of"], "info": json.loads(row["lcdp/info"] or "{}")}
    if mode is None and len(modes) > 1:
        raise ValueError(f"{src} does not say each episode's mode; pass --mode (one of {', '.join(modes)})")
    return {"mode": mode or modes[0], "seed": int(row["episode_index"]), "source": "teleop", "task_success": True,
            "manipulation_completion": True, "mirror_of": -1,
            "info": {"imported_from": str(src), "lerobot_episode_index": int(row["episode_index"]),
                     "lerobot_tasks": list(row.get("tasks") or [])}}


def _check_counts(src: Path, info: dict, rows: list[dict]) -> None:
    """The totals info.json claims against the episodes meta/episodes/ lists."""
    claimed, frames = info.get("total_episodes"), info.get("total_frames")
    if claimed is not None and int(claimed) != len(rows):
        raise ValueError(f"{src}/meta/info.json says {claimed} episodes, meta/episodes/ lists {len(rows)}: the "
                         "dataset is incomplete or its info.json is wrong")
    listed = sum(int(r.get("length", 0)) for r in rows)
    if frames is not None and int(frames) != listed:
        raise ValueError(f"{src}/meta/info.json says {frames} frames, its episodes' lengths add up to {listed}")


def import_lerobot(src: str | Path, dst: str | Path, *, task: str | None = None, mode: str | None = None,
                   progress: bool = True, warn=None) -> dict:
    """Write every episode of the LeRobot v3.0 dataset at `src` into a new lcdp dataset at `dst`. It is
    built beside `dst` and renamed into place at the end (removed on error), so `dst` never holds part
    of an import."""
    import pyarrow.parquet as pq

    from lcdp import durable

    import_pyarrow()
    src, dst = Path(src), Path(dst)
    info = _read_json(src / "meta" / "info.json")
    if not str(info.get("codebase_version", "")).startswith("v3."):
        raise ValueError(f"{src} is LeRobot format {info.get('codebase_version')!r}; import reads v3.x")
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise ValueError(f"{dst} exists and is not empty; choose a new DST folder")
    meta = _task_meta(src, info, task)
    if not isinstance(info.get("features"), dict) or "fps" not in info or "data_path" not in info:
        raise ValueError(f"{src}/meta/info.json lacks features, fps or data_path: not a LeRobot v3.0 dataset")
    cameras = _check_features(src, info["features"], meta, warn or (lambda line: None))
    if cameras:
        meta["cameras"] = cameras  # what the dataset holds, not every camera the task could have
        meta["schema"] = ObsSchema.from_meta(meta).with_cameras(cameras).to_dict()
    if mode is not None and mode not in meta["modes"]:
        raise ValueError(f"--mode {mode!r} is not one of the task's modes {meta['modes']}")
    rows = _episodes(pq, src)
    _check_counts(src, info, rows)
    with durable.building_dir(dst, "importing") as staging:
        frames_total = _import_into(staging, src, info, meta, cameras, rows, mode, progress)
    feats = info["features"]
    return {"src": str(src), "dst": str(dst), "task": meta["task"], "episodes": len(rows), "frames": frames_total,
            "cameras": cameras, "images": {camera_key(c): feats[camera_key(c)]["dtype"] for c in cameras}}


def _import_into(staging: Path, src: Path, info: dict, meta: dict, cameras: list[str], rows: list[dict],
                 mode: str | None, progress: bool) -> int:
    """Write the episodes `rows` into a new lcdp dataset at `staging`; returns the number of frames."""
    from tqdm import tqdm

    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from lcdp.datagen.dataset import DatasetWriter
    from lcdp.datagen.formats.video import read_frames

    feats, fps = info["features"], int(info["fps"])
    tables, frames_total = {}, 0
    with DatasetWriter(staging, meta) as writer:
        for row in tqdm(rows, desc=f"import {src.name}", unit="episode", disable=not progress):
            where = {"chunk_index": row["data/chunk_index"], "file_index": row["data/file_index"]}
            path = _inside(src, info["data_path"].format(**where), "data_path")
            if path not in tables:
                tables = {path: pq.read_table(path)}  # one data file in memory at a time
            table = tables[path]
            ep = table.filter(pc.equal(table["episode_index"], row["episode_index"]))
            ep = ep.take(pc.sort_indices(ep["frame_index"]))
            n = ep.num_rows
            if "length" in row and int(row["length"]) != n:
                raise ValueError(f"{src}: episode {row['episode_index']} has {n} frames in {path.name}, meta/episodes/ "
                                 f"says {row['length']}")
            frames = {key: _vectors(ep[name], n) for key, name in LOWDIM.items()}
            for cam in cameras:
                key = camera_key(cam)
                if feats[key]["dtype"] == "video":
                    video = _inside(src, (info.get("video_path") or VIDEO_PATH).format(
                        video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                        file_index=row[f"videos/{key}/file_index"]), "video_path")
                    frames[f"{cam}_image"] = read_frames(video, row[f"videos/{key}/from_timestamp"],
                                                         row[f"videos/{key}/to_timestamp"], fps)
                else:
                    frames[f"{cam}_image"] = _png_frames(ep[key])
            writer.add_episode(frames, **_episode_meta(row, list(meta["modes"]), mode, src))
            frames_total += n
    return frames_total
