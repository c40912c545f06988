"""The tables `lcdp report` writes beside its figure (contact offsets, sides, failures, center poses,
seeds, loss against success), each as STEM.md and STEM.csv, and the series name they and the plot
share. `lcdp.eval.experiments.report` describes every table."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

from lcdp import durable


def series_label(cell: dict) -> str:
    if cell.get("expert"):
        return "expert" + (f" {cell['label']}" if cell.get("label") else "")
    parts = [cell["arch"], cell["obs"]]
    if cell.get("group"):
        parts.insert(0, cell["group"])
    if cell.get("history") not in (None, "fixed"):
        parts.append(cell["history"])
    if cell.get("frozen_encoder"):
        parts.append("frozen")
    if cell.get("verify"):
        parts.append(f"verify {cell['verify']}")
    if cell.get("data") is not None:
        parts.append(f"data {cell['data']}")
    if cell.get("label"):
        parts.append(cell["label"])
    return " ".join(str(p) for p in parts)


def write_table(stem: Path, header: list[str], rows: list[list]) -> Path:
    """STEM.csv and STEM.md with the same rows."""
    write_csv(stem.with_suffix(".csv"), header, rows)
    shown = [["–" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)) for v in row] for row in rows]
    md = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"] + ["| " + " | ".join(r) + " |" for r in shown]
    durable.write_text(stem.with_suffix(".md"), "\n".join(md) + "\n")
    return stem.with_suffix(".md")


def write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    """A CSV file written whole (lcdp.durable: a kill leaves the old file or this one)."""
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows(rows)

    durable.write_file(path, write)


def save_figure(fig, path: Path) -> None:
    durable.write_file(path, lambda tmp: fig.savefig(tmp, dpi=120, format=Path(path).suffix.lstrip(".") or "png"))


def contact_offset_table(cells: list[dict], stem: Path) -> Path | None:
    """Mean and median |contact offset| (mm) per series and T_o, the expert first; None without any."""
    if not any(c.get("contact_offset_mm") for c in cells):
        return None
    rows = []
    for c in sorted(cells, key=lambda c: (not c.get("expert"), c["task"], series_label(c), c.get("context") or 0)):
        offset = c.get("contact_offset_mm") or {}
        trials = c["metrics"]["task_success"]["n"]
        rows.append([c["task"], series_label(c), "" if c.get("expert") else c["context"], trials, offset.get("n", 0),
                     offset.get("mean"), offset.get("median")])
    return write_table(stem, ["task", "series", "T_o", "trials", "contacts", "mean |offset| mm",
                               "median |offset| mm"], rows)


def sides_table(cells: list[dict], stem: Path) -> Path | None:
    """Per result of a memory task: its origin x returned table, Fisher's p and pass-throughs."""
    rows = []
    for c in sorted(cells, key=lambda c: (c["task"], series_label(c), c.get("context") or 0, c.get("seed") or 0)):
        sides, passes = c.get("side_independence"), c.get("pass_throughs") or {}
        if not sides or len(sides["sides"]) != 2:
            continue
        a, b = sides["sides"]
        (aa, ab), (ba, bb) = sides["table"]
        rows.append([c["task"], series_label(c), "" if c.get("expert") else c["context"], c.get("seed"), sides["n"],
                     aa, ab, ba, bb, sides["fisher_p"], passes.get("k"), passes.get("n"), passes.get("rate")])
    if not rows:
        return None
    return write_table(stem, ["task", "series", "T_o", "seed", "completed", f"{a}->{a}", f"{a}->{b}", f"{b}->{a}",
                               f"{b}->{b}", "Fisher p", "pass-throughs", "trials", "pass-through rate"], rows)


PHASES = {  # what a failed memory-task trial reached last, in task order
    "no_center": "never reached the center",
    "center": "reached the center, then neither neutral nor a return",
    "neutral": "visited neutral, never returned",
    "wrong_side": "returned to the wrong side",
    "skipped_neutral": "returned without visiting neutral",
}


def failure_phase(record: dict) -> str:
    """Where a failed trial stopped: how it ended when that says it (dropped, a wrong or early return,
    an aborted trial), else the last task event it reached."""
    reason = record.get("failure_reason")
    if reason and reason not in ("timeout", None):
        return reason
    reached = {e["event"] for e in record.get("events") or []}
    return "neutral" if "neutral" in reached else "center" if "center" in reached else "no_center"


def _trials_of(cell: dict) -> tuple[Path, list[dict]] | None:
    """The evaluation folder and trial records behind a result, None when they are not there."""
    from lcdp.eval.compare import evaluation_folder
    from lcdp.eval.records import read_records, trial_files

    try:
        folder = evaluation_folder(Path(cell["source"]).parent)
    except (FileNotFoundError, KeyError):
        return None
    records = {}
    for file in trial_files(folder):
        records.update((r["trial"], r) for r in read_records(file, report=False))
    return folder, [records[i] for i in sorted(records)]


def _step_log(folder: Path, record: dict) -> dict | None:
    from lcdp.eval.steps import load

    if not record.get("steps_log"):
        return None
    try:
        return load(folder, record["trial"])
    except (FileNotFoundError, OSError, ValueError):
        return None


def failures_table(cells: list[dict], stem: Path) -> Path | None:
    """Per result and failure phase: the trials, the median time of the last event reached, and from the
    step logs the median time the state last moved and how long before the end that was."""
    import statistics

    from lcdp.eval.steps import last_motion

    rows = []
    for c in sorted(cells, key=lambda c: (c["task"], series_label(c), c.get("context") or 0, c.get("seed") or 0)):
        found = _trials_of(c)
        if found is None:
            continue
        folder, records = found
        by_phase = defaultdict(list)
        for r in records:
            if not r["task_success"]:
                by_phase[failure_phase(r)].append(r)
        for phase, failed in sorted(by_phase.items(), key=lambda kv: (list(PHASES).index(kv[0])
                                                                      if kv[0] in PHASES else len(PHASES), kv[0])):
            last_event = [max((e["t"] for e in r.get("events") or []), default=None) for r in failed]
            last_event = [t for t in last_event if t is not None]
            moved, stalled = [], []
            for r in failed:
                log = _step_log(folder, r)
                if log is not None and (t := last_motion(log)) is not None:
                    moved.append(t)
                    stalled.append(float(log["t"][-1]) - t)
            def median(values: list[float]) -> float | None:
                return round(statistics.median(values), 2) if values else None

            rows.append([c["task"], series_label(c), "" if c.get("expert") else c["context"], c.get("seed"), phase,
                         PHASES.get(phase, phase.replace("_", " ")), len(failed), median(last_event), len(moved),
                         median(moved), median(stalled)])
    if not rows:
        return None
    return write_table(stem, ["task", "series", "T_o", "seed", "phase", "what", "trials", "median last event s",
                               "with step logs", "median last motion s", "median still before the end s"], rows)


def center_pose_table(cells: list[dict], stem: Path) -> Path | None:
    """Memory tasks: the object's position (and yaw) at its center event, per origin side, from the step
    logs: mean and sd over the trials that reached the center."""
    import numpy as np

    from lcdp.eval.steps import object_columns, state_at

    rows, header = [], None
    for c in sorted(cells, key=lambda c: (c["task"], series_label(c), c.get("context") or 0, c.get("seed") or 0)):
        found = _trials_of(c)
        if found is None or not c.get("side_independence"):
            continue
        folder, records = found
        by_side, names = defaultdict(list), None
        for r in records:
            center = next((e["t"] for e in r.get("events") or [] if e["event"] == "center"), None)
            log = _step_log(folder, r) if center is not None else None
            if log is None:
                continue
            columns = object_columns(log["state_names"])
            names = [str(log["state_names"][i]) for i in columns]
            by_side[r["mode"]].append(state_at(log, center)[columns])
        for side, poses in sorted(by_side.items()):
            poses = np.stack(poses)
            header = header or names
            rows.append([c["task"], series_label(c), "" if c.get("expert") else c["context"], c.get("seed"), side,
                         len(poses), *[round(float(v), 4) for v in poses.mean(axis=0)],
                         *[round(float(v), 4) for v in poses.std(axis=0)]])
    if not rows:
        return None
    return write_table(stem, ["task", "series", "T_o", "seed", "origin side", "trials", *[f"mean {n}" for n in header],
                               *[f"sd {n}" for n in header]], rows)


def replicate_groups(cells: list[dict]) -> dict[tuple, list[dict]]:
    """(task, series, T_o) -> its results, where they are two or more trained with distinct seeds."""
    groups = defaultdict(list)
    for c in cells:
        if not c.get("expert"):
            groups[(c["task"], series_label(c), c["context"])].append(c)
    return {key: group for key, group in groups.items() if len(group) > 1
            and None not in (seeds := [c.get("seed") for c in group]) and len(set(seeds)) == len(seeds)}


def seeds_table(groups: dict[tuple, list[dict]], stem: Path) -> Path | None:
    """Per replicate group and metric: pooled, per seed, spread and the seed-mean t interval."""
    from lcdp.eval.replicates import claim_metrics, replicate_summary

    rows = []
    for (task, series, context), group in sorted(groups.items()):
        summary = replicate_summary(group)
        together = claim_metrics(summary)
        for name, entry in summary["over_seeds"].items():
            whole = together.get(name, {})
            rows.append([task, series, context, ",".join(map(str, summary["seeds"])), name, whole.get("k"),
                         whole.get("n"), whole.get("rate"), *(whole.get("ci95") or (None, None)),
                         " ".join("–" if s["rate"] is None else f"{s['rate']:.3f}" for s in entry["per_seed"]),
                         entry.get("min"), entry.get("max"), entry.get("sd"), entry.get("mean"),
                         *(entry.get("ci95") or (None, None))])
    if not rows:
        return None
    return write_table(stem, ["task", "series", "T_o", "seeds", "metric", "pooled k", "pooled n", "pooled rate",
                               "pooled ci95 low", "pooled ci95 high", "per seed", "min", "max", "sd", "seed mean",
                               "seed-mean t95 low", "seed-mean t95 high"], rows)


def _validation_rows(run: Path) -> dict[int, dict]:
    """step -> {val_loss, action_mse} from a run's metrics.csv (validation rows)."""
    path = run / "metrics.csv"
    out = {}
    if path.is_file():
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                if row.get("val_loss"):
                    out[int(row["step"])] = {k: float(row[k]) if row.get(k) else None for k in ("val_loss", "action_mse")}
    return out


def loss_vs_success(cells: list[dict], stem: Path) -> Path | None:
    """The per-checkpoint table (validation loss and action-matching error at the checkpoint's step, task
    success) and its scatter plot; None when no result holds checkpoints."""
    rows, runs = [], {}
    for c in cells:
        for ck in c.get("checkpoints") or []:
            run = Path(ck["ckpt"]).parent.parent if ck.get("ckpt") else None
            if run is not None and run not in runs:
                runs[run] = _validation_rows(run)
            val = runs.get(run, {}).get(ck["step"], {}) if run is not None else {}
            ts = ck["metrics"]["task_success"]
            rows.append([c["task"], series_label(c), c["context"], ck["checkpoint"], ck["step"], val.get("val_loss"),
                         val.get("action_mse"), ts["k"], ts["n"], ts["rate"]])
    if not rows:
        return None
    table = write_table(stem, ["task", "series", "T_o", "checkpoint", "step", "val_loss", "action_mse",
                                "successes", "trials", "task_success"], rows)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.4), squeeze=False)
    for ax, column, name in ((axes[0][0], 5, "validation loss"), (axes[0][1], 6, "action-matching error")):
        by_series = defaultdict(list)
        for r in rows:
            if r[column] is not None and r[9] is not None:
                by_series[(r[1], r[2])].append((r[column], r[9]))
        for (series, context), points in sorted(by_series.items()):
            ax.scatter(*zip(*points), label=f"{series} T_o={context}", s=18)
        ax.set_xlabel(name)
        ax.set_ylabel("task success")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    if any(ax.collections for ax in axes[0]):
        axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, stem.with_suffix(".png"))
    plt.close(fig)
    return table

