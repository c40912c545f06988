"""`lcdp report RESULTS... --out FIG.png`: success against context length with 95% Wilson error bars.

RESULTS are evaluation folders or `summary.json` files (a sweep's table works too). One line per
series: architecture, observations, history method, frozen encoder and, when given, a data label
(`--label` per result, or a sweep's `data` field). Writes the PNG and the numbers as CSV beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import defaultdict
from pathlib import Path

METRICS = ("task_success", "manipulation_completion", "contextual_success")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", help="eval folders, summary.json files, or a sweep's results.json")
    parser.add_argument("--out", required=True, help="figure path (.png); the CSV goes beside it")
    parser.add_argument("--metrics", default="all", help="comma-separated metrics to plot (default: all present)")
    parser.add_argument("--title", default=None)


def _load(path: Path) -> list[dict]:
    file = path / "summary.json" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"no summary.json at {path}")
    data = json.loads(file.read_text())
    if "cells" in data:  # a sweep's results
        return [dict(cell, source=str(file)) for cell in data["cells"]]
    if "checkpoints" in data:  # an eval of a whole run: report its best checkpoint
        best = next(s for s in data["checkpoints"] if s["policy"] == data["best"])
        data = best
    info = data.get("policy_info", {})
    if info.get("kind") != "checkpoint":
        raise ValueError(f"{file} is not the evaluation of a checkpoint (no context length to plot)")
    return [{"task": data["task"], "arch": info["arch"], "obs": info["obs"], "context": info["context"],
             "history": info.get("history") or "fixed", "frozen_encoder": info.get("frozen_encoder", False),
             "data": info.get("data_label"), "metrics": data["metrics"], "source": str(file)}]


def series_label(cell: dict) -> str:
    parts = [cell["arch"], cell["obs"]]
    if cell.get("history") not in (None, "fixed"):
        parts.append(cell["history"])
    if cell.get("frozen_encoder"):
        parts.append("frozen")
    if cell.get("data") is not None:
        parts.append(f"data {cell['data']}")
    return " ".join(str(p) for p in parts)


def report(results: list[str | Path], out: str | Path, metrics: list[str] | None = None, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [c for r in results for c in _load(Path(r))]
    tasks = sorted({c["task"] for c in cells})
    present = [m for m in METRICS if any(m in c["metrics"] for c in cells)]
    metrics = [m for m in (metrics or present) if m in present]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "series", "context", "metric", "k", "n", "rate", "ci95_low", "ci95_high", "source"])
        for c in sorted(cells, key=lambda c: (c["task"], series_label(c), c["context"])):
            for m in metrics:
                v = c["metrics"].get(m)
                if v is None:
                    continue
                lo, hi = v["ci95"] if v["ci95"] else (None, None)
                writer.writerow([c["task"], series_label(c), c["context"], m, v["k"], v["n"], v["rate"], lo, hi,
                                 c["source"]])

    fig, axes = plt.subplots(len(tasks), len(metrics), figsize=(4.2 * len(metrics), 3.4 * len(tasks)),
                             squeeze=False)
    for row, task in enumerate(tasks):
        groups = defaultdict(list)
        for c in cells:
            if c["task"] == task:
                groups[series_label(c)].append(c)
        for col, m in enumerate(metrics):
            ax = axes[row][col]
            for label, group in sorted(groups.items()):
                group = sorted((c for c in group if c["metrics"].get(m) and c["metrics"][m]["rate"] is not None),
                               key=lambda c: c["context"])
                if not group:
                    continue
                x = [c["context"] for c in group]
                y = [c["metrics"][m]["rate"] for c in group]
                err = [[yi - c["metrics"][m]["ci95"][0] for yi, c in zip(y, group)],
                       [c["metrics"][m]["ci95"][1] - yi for yi, c in zip(y, group)]]
                ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=label)
            ax.set_ylim(-0.03, 1.03)
            ax.set_xlabel("context length $T_o$")
            ax.set_ylabel(m.replace("_", " "))
            ax.set_title(f"{task}: {m.replace('_', ' ')}", fontsize=10)
            ax.grid(alpha=0.3)
            if m == "contextual_success":
                ax.axhline(0.5, color="gray", lw=0.8, ls="--")
            if row == 0 and col == 0:
                ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def run(args: argparse.Namespace) -> int:
    metrics = None if args.metrics == "all" else [m.strip() for m in args.metrics.split(",")]
    path = report(args.results, args.out, metrics, args.title)
    print(f"figure: {path}\nnumbers: {path.with_suffix('.csv')}")
    return 0
