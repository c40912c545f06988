"""What `lcdp train` does with an existing run folder: refuse it, or resume it as it was trained.

A folder holds a run once training has started there (OUT/config.yaml, config.json, metrics.csv or
checkpoints/). Without `--resume` such a folder is refused: a rerun never starts at step 0 over
an earlier run. With `--resume` training continues from the checkpoint standing after any kill
(`durable.committed`: `latest`, or the one a killed save was replacing), or from step 0 when the run
was stopped before its first save; the configuration asked for must be the one the run was trained
with (a changed flag, an edited OUT/config.json or a dataset of another task is refused, naming it),
and the metrics rows and checkpoint-index entries past the resumed step are dropped (they are made
again).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

from .. import durable
from ..envs.spec import ObsSchema
from .checkpoint import CONFIG, CheckpointError, task_metadata
from .config import ConfigError, PolicyConfig, RunConfig, policy_config_from_dict

RUN_FILES = ("config.yaml", "config.json", "metrics.csv", "checkpoints")
TASK_KEYS = ("task", "dims", "cameras", "image_shape")


def tidy(out: Path) -> None:
    """Put back the checkpoint a killed save was replacing, and drop what killed saves and deletes left
    (rank 0, before anyone reads the run)."""
    durable.recover_all(Path(out) / "checkpoints")


def run_files(out: Path) -> list[str]:
    """What of a run `out` holds: empty when no training has started there (what decides --resume)."""
    return [name for name in RUN_FILES if (Path(out) / name).exists()]


def run_state(out: Path, resume: bool, say) -> Path | None:
    """The checkpoint directory to resume from (None: start at step 0); refuses an existing run
    without --resume and --resume without a run."""
    out = Path(out)
    latest = durable.committed(out / "checkpoints" / "latest")
    started = run_files(out)
    if not resume and started:
        raise ConfigError(f"--out {out} already holds a run (its {', '.join(started)}); pass --resume to continue "
                          "it or choose another --out")
    if resume and not started:
        raise ConfigError(f"--resume: --out {out} holds no run to resume (no {', '.join(RUN_FILES)})")
    if resume and latest is None:
        say(f"--resume: {out} was stopped before its first checkpoint; training starts at step 0")
    return latest


def _flag(name: str) -> str:
    from .flags import flag_name

    field = {f.name: f for f in dataclasses.fields(PolicyConfig)}.get(name)
    return flag_name(field) if field is not None and field.metadata.get("flag") else f"policy.{name} (--config)"


def _jsonable(value):
    return json.loads(json.dumps(value))


def check_resume(state_dir: Path, cfg: RunConfig, task: dict, out: Path) -> None:
    """Refuse to resume the checkpoint in `state_dir` with another policy configuration or task than
    it was trained with, naming what differs and where the new value came from."""
    try:
        meta = json.loads((Path(state_dir) / CONFIG).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"--resume: {Path(state_dir) / CONFIG} is unreadable ({err}); the run cannot be "
                              "resumed") from None
    stored_task = meta.get("task") or {}
    for key in TASK_KEYS:
        if _jsonable(task.get(key)) != stored_task.get(key):
            raise ConfigError(
                f"--resume: dataset {cfg.train.data} holds {key} {task.get(key)!r}, but the run in {out} was trained "
                f"on {key} {stored_task.get(key)!r} (dataset {meta.get('train', {}).get('data')}); resume with that "
                "--data, or train into another --out")
    differences = ObsSchema.from_meta(task_metadata(meta)).differences(ObsSchema.from_meta(task))
    if differences:
        raise ConfigError(f"--resume: dataset {cfg.train.data} has another observation schema than the run in {out} "
                          f"was trained on ({'; '.join(f'trained {d}' for d in differences)}); resume with that "
                          "--data, or train into another --out")
    stored = meta.get("policy") or {}
    asked = _jsonable(dataclasses.asdict(cfg.policy))
    run_json = out / "config.json"
    try:
        written = json.loads(run_json.read_text()).get("policy", {}) if run_json.is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError):
        written = {}
    try:  # a field newer than the run compares as what the run had: the value its checkpoint loads with
        stored = _jsonable(dataclasses.asdict(policy_config_from_dict(stored, str(state_dir))))
    except (ConfigError, TypeError):
        pass  # a field this lcdp does not know is compared as stored, and named below
    changed = []
    for key in sorted(stored):
        if asked.get(key) != stored.get(key):
            source = f"{run_json} has {key}: {written[key]!r}" if key in written and written[key] != stored.get(key) \
                else f"{_flag(key)} {asked.get(key)!r}"
            changed.append(f"{source} (trained with {stored.get(key)!r})")
    frozen = bool(meta.get("train", {}).get("freeze_encoder"))
    if bool(cfg.train.freeze_encoder) != frozen:
        changed.append(f"--freeze-encoder {'off' if frozen else 'on'} (trained with it {'on' if frozen else 'off'})")
    if changed:
        raise ConfigError(f"--resume: the run in {out} was trained otherwise: {'; '.join(changed)}. Resume without "
                          "changing them (and with the run's own config.json), or train into another --out")


def trim_metrics(path: Path, step: int, fields: list[str] | None = None) -> None:
    """Drop the rows of metrics.csv after `step` (a resumed run writes them again), and a row a kill
    cut off. `fields`: the columns the resumed run writes; a file written with other columns (by an
    older lcdp) is rewritten with these, each kept value under its own name."""
    path = Path(path)
    if not path.is_file():
        return
    text = path.read_text()
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:  # empty: the resumed run's rows get their header
        if fields is not None:
            durable.write_text(path, ",".join(fields) + "\r\n")
        return
    if not text.endswith("\n"):
        rows.pop()  # a row cut off by a kill
    kept = rows[:1] + [r for r in rows[1:] if len(r) == len(rows[0]) and _step_of(r) is not None
                       and _step_of(r) <= step]
    if fields is not None and kept and kept[0] != list(fields):
        header = kept[0]
        kept = [list(fields)] + [[dict(zip(header, r)).get(f, "") for f in fields] for r in kept[1:]]
        rows = []  # rewrite
    if not kept:  # only a header, cut off by a kill
        kept = [list(fields)] if fields is not None else []
    if len(kept) != len(rows) or not text.endswith("\n"):
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\r\n").writerows(kept)
        durable.write_text(path, buf.getvalue())


def _step_of(row: list[str]) -> int | None:
    try:
        return int(row[0])
    except (ValueError, IndexError):
        return None
