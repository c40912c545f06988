"""`lcdp report RESULTS... --out FIG.png`: the paper's plots and tables from evaluations.

RESULTS are evaluation folders or `summary.json` files (a sweep's `results.json` works too; the
scripted expert's evaluation, `lcdp eval grasp-return --policy expert`, adds the expert's row to the
contact-offset table). One series per architecture, observations, history method, frozen encoder,
verification, data scale and `--label`. Written beside FIG.png (stem FIG):

    FIG.png, FIG.csv                   success against context length with 95% Wilson error bars
    FIG_contact_offset.md / .csv       grasp tasks: mean and median |finger contact offset| from the
                                       object's center per series and T_o, the expert first (trials
                                       that completed the manipulation; `contact_offset_mm` of eval)
    FIG_loss_vs_success.md / .csv      one row per evaluated checkpoint: its step, validation loss and
    FIG_loss_vs_success.png            action-matching error (the run's metrics.csv at that step) and
                                       its task success; the scatter plots success against both
    FIG_sides.md / .csv                memory tasks: per result the origin x returned table of the
                                       completed manipulations, Fisher's exact p, and the pass-throughs
    FIG_failures.md / .csv             per result, its failed trials by the phase they stopped in (the
                                       last task event reached, or how they ended), and from the step
                                       logs (`lcdp eval --log-steps`) how long before the end the state
                                       last moved
    FIG_center_pose.md / .csv          memory tasks with step logs: the object's position (and yaw) when
                                       it reached the center, mean and sd per origin side
    FIG_seeds.md / .csv                results of one series and T_o trained with different seeds, as
                                       replicates: pooled Wilson interval, each seed's rate, spread, and
                                       a t interval on the seed means (lcdp.eval.replicates); the plot
                                       then shows the pooled rate with its bar and each seed as a point

`--label L`, given once per RESULT (in order) or once for all, is added to the name of that result's
series in the plot and the tables, e.g. `--label N/2 --label N` for two data scales.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

from lcdp.eval.experiments.report_tables import (
    center_pose_table, contact_offset_table, failures_table, loss_vs_success, replicate_groups, save_figure,
    seeds_table, series_label, sides_table, write_csv)
from lcdp.eval.selection import choice_note

METRICS = ("task_success", "manipulation_completion", "contextual_success")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", help="eval folders, summary.json files, or a sweep's results.json")
    parser.add_argument("--out", required=True, help="figure path (.png); the CSV and the tables go beside it")
    parser.add_argument("--metrics", default="all", help="comma-separated metrics to plot (default: all present)")
    parser.add_argument("--label", action="append", default=None,
                        help="series name added to the results' series (once per RESULT in order, or once for all)")
    parser.add_argument("--title", default=None)


def _summary_file(path: Path) -> Path:
    file = path / "summary.json" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"no summary.json at {path}")
    return file


def _checkpoint_rows(data: dict) -> list[dict]:
    """Per evaluated checkpoint: its name, checkpoint path, step and metrics (one, for a single eval; the
    selection trials' figures, for a run whose checkpoint was chosen on them)."""
    summaries = data.get("selection") or (data["checkpoints"] if "checkpoints" in data else [data])
    return [{"checkpoint": s["policy"], "ckpt": s.get("policy_info", {}).get("ckpt"),
             "step": s.get("policy_info", {}).get("step"), "metrics": s["metrics"]} for s in summaries]


def _from_summary(file: Path, data: dict, extra: dict | None = None) -> dict:
    """One result (the run's best checkpoint, for an eval of a whole run) from an eval summary."""
    chosen = next((s for s in data["checkpoints"] if s["policy"] == data["best"]), None) if "checkpoints" in data else data
    info = chosen.get("policy_info", {})
    if info.get("kind") == "expert":
        return {"task": data["task"], "expert": True, "contact_offset_mm": chosen.get("contact_offset_mm"),
                "metrics": chosen["metrics"], "source": str(file),
                **{key: chosen[key] for key in ("side_independence", "pass_throughs") if key in chosen}}
    if info.get("kind") != "checkpoint":
        raise ValueError(f"{file} is not the evaluation of a checkpoint or the expert (no context length to plot)")
    cell = {"task": data["task"], "arch": info["arch"], "obs": info["obs"], "context": info["context"],
            "history": info.get("history") or "fixed", "frozen_encoder": info.get("frozen_encoder", False),
            "verify": info.get("verify") or 0, "data": None, "seed": info.get("seed"), "metrics": chosen["metrics"],
            **{key: chosen[key] for key in ("side_independence", "pass_throughs") if key in chosen},
            "contact_offset_mm": chosen.get("contact_offset_mm"), "checkpoints": _checkpoint_rows(data),
            "checkpoint_choice": data.get("checkpoint_choice"), "source": str(file)}
    return {**cell, **(extra or {})}


def _load(path: Path) -> list[dict]:
    file = _summary_file(path)
    data = json.loads(file.read_text())
    if "cells" not in data:
        return [_from_summary(file, data)]
    out = []  # a sweep's results: each cell's own eval summary when it is still there
    for cell in data["cells"]:
        summary = Path(cell.get("summary") or "")
        if summary.is_file():
            out.append(_from_summary(summary, json.loads(summary.read_text()),
                                     {"data": cell["data"], "group": cell.get("group"), "seed": cell.get("seed")}))
        else:
            out.append(dict(cell, source=str(file)))
    return out



def load_results(results: list[str | Path], labels: list[str] | None = None) -> list[dict]:
    """Every result of RESULTS, each with its `--label` (one per RESULT, or one for all)."""
    if labels and len(labels) not in (1, len(results)):
        raise ValueError(f"--label given {len(labels)} times for {len(results)} results: give it once per "
                         "result (in order) or once for all")
    cells = []
    for i, r in enumerate(results):
        label = (labels[i] if len(labels) > 1 else labels[0]) if labels else None
        cells += [dict(c, label=label) if label else c for c in _load(Path(r))]
    return cells



def report(results: list[str | Path], out: str | Path, metrics: list[str] | None = None, title: str | None = None,
           labels: list[str] | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")  # before any table's plot
    loaded = load_results(results, labels)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.with_suffix("")
    # A table this report no longer has must not survive from an earlier one; it is removed at the end
    # (each file is replaced by a rename, a new inode), so a kill part-way leaves every file old or new.
    earlier = {path: path.stat().st_ino for kind in ("contact_offset", "loss_vs_success", "sides", "seeds",
                                                     "failures", "center_pose")
               for path in stem.parent.glob(f"{stem.name}_{kind}.*")}
    contact_offset_table(loaded, stem.with_name(stem.name + "_contact_offset"))
    loss_vs_success(loaded, stem.with_name(stem.name + "_loss_vs_success"))
    sides_table(loaded, stem.with_name(stem.name + "_sides"))
    failures_table(loaded, stem.with_name(stem.name + "_failures"))
    center_pose_table(loaded, stem.with_name(stem.name + "_center_pose"))
    cells = [c for c in loaded if not c.get("expert")]
    replicated = replicate_groups(cells)
    seeds_table(replicated, stem.with_name(stem.name + "_seeds"))
    present = [m for m in METRICS if any(m in c["metrics"] for c in cells)]
    metrics = [m for m in (metrics or present) if m in present]
    write_csv(out.with_suffix(".csv"), ["task", "series", "context", "metric", "k", "n", "rate", "ci95_low",
                                        "ci95_high", "source", "checkpoint_choice"], _success_rows(cells, metrics))
    _plot_success(cells, replicated, metrics, title, out)
    for path, inode in earlier.items():
        if path.exists() and path.stat().st_ino == inode:
            path.unlink()
    return out


def _success_rows(cells: list[dict], metrics: list[str]) -> list[list]:
    """FIG.csv: each result's rate and Wilson interval per metric."""
    rows = []
    for c in sorted(cells, key=lambda c: (c["task"], series_label(c), c["context"])):
        for m in metrics:
            v = c["metrics"].get(m)
            if v is None:
                continue
            lo, hi = v["ci95"] if v["ci95"] else (None, None)
            rows.append([c["task"], series_label(c), c["context"], m, v["k"], v["n"], v["rate"], lo, hi, c["source"],
                         choice_note(c.get("checkpoint_choice"))])
    return rows


def _plot_success(cells: list[dict], replicated: dict[tuple, list[dict]], metrics: list[str], title: str | None,
                  out: Path) -> None:
    """FIG.png: one panel per task and metric, success against context length, one line per series."""
    import matplotlib.pyplot as plt

    tasks = sorted({c["task"] for c in cells})
    fig, axes = plt.subplots(max(1, len(tasks)), max(1, len(metrics)),
                             figsize=(4.2 * max(1, len(metrics)), 3.4 * max(1, len(tasks))), squeeze=False)
    for row, task in enumerate(tasks):
        groups = defaultdict(list)
        for c in cells:
            if c["task"] == task:
                groups[series_label(c)].append(c)
        for col, m in enumerate(metrics):
            ax = axes[row][col]
            for label, group in sorted(groups.items()):
                _plot_series(ax, label, _plotted(group, replicated, m))
            ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel("context length $T_o$")
            ax.set_ylabel(m.replace("_", " "))
            ax.set_title(f"{task}: {m.replace('_', ' ')}", fontsize=10)
            ax.grid(alpha=0.3)
            if m == "contextual_success":
                ax.axhline(0.5, color="gray", lw=0.8, ls="--")
            if row == 0 and col == 0 and ax.lines:
                ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)


def _plot_series(ax, label: str, points: list[tuple]) -> None:
    """A series' rates with their 95% bars, and each seed's rate as a cross beside its pooled bar."""
    if not points:
        return
    x = [context for context, _, _ in points]
    y = [v["rate"] for _, v, _ in points]
    err = [[yi - v["ci95"][0] for yi, (_, v, _) in zip(y, points)],
           [v["ci95"][1] - yi for yi, (_, v, _) in zip(y, points)]]
    line = ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
    seeds = [(context, rate) for context, _, per_seed in points for rate in per_seed]
    if seeds:
        ax.scatter([c * 1.04 for c, _ in seeds], [r for _, r in seeds], s=10, marker="x",
                   color=line[0].get_color(), alpha=0.8)


def _plotted(series: list[dict], replicated: dict[tuple, list[dict]], metric: str) -> list[tuple]:
    """(T_o, the rate to plot, its seeds' rates) for a series' results: a replicate group's pooled rate
    and its seeds' rates, any other result's own rate."""
    from lcdp.eval.replicates import pooled

    points, seen = [], set()
    for c in sorted(series, key=lambda c: c["context"]):
        key = (c["task"], series_label(c), c["context"])
        if key in seen:
            continue
        group = replicated.get(key)
        if group is not None:
            seen.add(key)
            value = pooled(group)["metrics"].get(metric)
            per_seed = [g["metrics"][metric]["rate"] for g in group
                        if g["metrics"].get(metric) and g["metrics"][metric]["rate"] is not None]
        else:
            value, per_seed = c["metrics"].get(metric), []
        if value and value["rate"] is not None:
            points.append((c["context"], value, per_seed))
    return points


def run(args: argparse.Namespace) -> int:
    metrics = None if args.metrics == "all" else [m.strip() for m in args.metrics.split(",")]
    try:
        path = report(args.results, args.out, metrics, args.title, args.label)
    except (FileNotFoundError, ValueError) as err:
        print(f"lcdp report: error: {err}", file=sys.stderr)
        return 2
    stem = path.with_suffix("")
    print(f"figure: {path}\nnumbers: {path.with_suffix('.csv')}")
    for suffix in ("_contact_offset.md", "_loss_vs_success.md", "_loss_vs_success.png", "_sides.md", "_seeds.md",
                   "_failures.md", "_center_pose.md"):
        table = stem.with_name(stem.name + suffix)
        if table.exists():
            print(f"table: {table}")
    return 0
