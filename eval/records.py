"""An evaluation folder's files: the trial records (JSON lines) and the summary written from them.

    trials.jsonl            one record per finished trial, appended (and synced) as trials finish;
                            a shard i of n writes trials-I-of-N.jsonl
    summary.json / .md      the metrics of the records (SPEC §9), per mode, failure reasons

`evaluate` appends and reads through here, `merge` reads and rewrites; a line cut off by a crash is
skipped when read (its trial runs again on `--resume`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from lcdp.eval.metrics import markdown_table, summarize

TRIALS = "trials.jsonl"


def records_path(out: Path, shard: tuple[int, int] = (0, 1)) -> Path:
    i, n = shard
    return Path(out) / (TRIALS if n == 1 else f"trials-{i}-of-{n}.jsonl")


def trial_files(folder: Path) -> list[Path]:
    """The trials files in an evaluation folder (a whole run's, or its shards')."""
    return sorted(Path(folder).glob("trials*.jsonl"))


def read_records(path: Path) -> list[dict]:
    """The records of a trials file, in file order; none if it does not exist."""
    records = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def append_record(path: Path, record: dict) -> None:
    """Add one record, on disk before this returns (a killed run loses no finished trial)."""
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def write_records(path: Path, records: list[dict]) -> None:
    """Replace a trials file with `records`, in trial order."""
    with open(path, "w") as f:
        for record in sorted(records, key=lambda r: r["trial"]):
            f.write(json.dumps(record) + "\n")


def write_summary(out: Path, task: str, records: list[dict], **extra) -> dict:
    """summary.json and summary.md of `records` (trial order); `extra` keys are added to the summary."""
    from lcdp.envs import get_task

    records = sorted(records, key=lambda r: r["trial"])
    task_def = get_task(task)
    summary = summarize(task, records, task_def.memory, coverage_threshold=task_def.constants.get("success_fraction"),
                        **extra)
    offsets = [r["contact_offset_mm"] for r in records if r.get("contact_offset_mm") is not None]
    if offsets:
        import numpy as np

        summary["contact_offset_mm"] = {"mean": float(np.mean(offsets)), "median": float(np.median(offsets)),
                                        "n": len(offsets)}
    out = Path(out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(markdown_table(summary))
    return summary
