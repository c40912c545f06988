"""`lcdp eval merge OUT SHARD...`: the trial records of shards (or of several runs) as one evaluation.

Each input is an evaluation folder (all its trials*.jsonl) or one trials file; the task is read from
the eval_config.json beside each file, and all inputs must share it. A trial recorded twice keeps the
later input's record; a torn last line of a trials file is left out (and reported). OUT gets one
trials.jsonl in trial order and the summary of all of it.
"""

from __future__ import annotations

import json
from pathlib import Path

from lcdp.eval.records import read_records, records_path, trial_files, write_records, write_summary


def merge(out: str | Path, inputs: list[str | Path]) -> dict:
    records: dict[int, dict] = {}
    task = None
    for item in map(Path, inputs):
        files = trial_files(item) if item.is_dir() else [item]
        if not files:
            raise FileNotFoundError(f"no trials*.jsonl in {item}")
        for file in files:
            config = file.parent / "eval_config.json"
            if config.exists():
                try:
                    file_task = json.loads(config.read_text())["task"]
                except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as err:
                    raise ValueError(f"{config} is corrupt ({err}); it should name the task of {file}") from None
                if task not in (None, file_task):
                    raise ValueError(f"{file} holds {file_task!r} trials, others {task!r}")
                task = file_task
            records.update((r["trial"], r) for r in read_records(file))
    if task is None:
        raise ValueError("could not tell the task of the shards (no eval_config.json beside them)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_records(records_path(out), list(records.values()))
    return write_summary(out, task, list(records.values()), merged_from=[str(p) for p in inputs])
