"""`lcdp sweep CONFIG.yaml`: a grid of (data scale, architecture, context, history, seed) cells.

Each cell is trained with `lcdp train`, its checkpoints are evaluated with `lcdp eval`, and the
best checkpoint's metrics are its result. Datasets are generated once per data scale with
`lcdp datagen`. Finished cells (an eval `summary.json` present) are skipped on a re-run, so a
killed sweep continues where it stopped. Results: OUT/results.json (SPEC §9), results.csv,
results.md and the plots of `lcdp report`.

`--print-commands` prints the shell lines instead (datagen first, then one `lcdp train ...; lcdp
eval ...` line per cell) for a cluster scheduler; `--collect` gathers their outputs into the table.

Config (YAML):
    task: grasp-return
    out: runs/sweep-grasp
    data: {n: [12, 24, 48], seed: 0, images: false, workers: 2}
    train: {arch: [unet_xattn], obs: state, preset: tiny, context: [4, 8, 48], history: [fixed],
            seeds: [0], steps: 2000, batch_size: 64, extra: ["--warmup-steps", "100"]}
    eval: {trials: 200, workers: 2, checkpoints: all}   # or latest
    jobs: 1   # cells run at once (each trains, then evaluates, in its own processes)
"""

from __future__ import annotations

import argparse
import itertools
import json
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from lcdp.eval.metrics import format_rate
from lcdp.policy.config import MAX_CONTEXT, parse_past


def _as_list(value) -> list:
    return list(value) if isinstance(value, (list, tuple)) else [value]


@dataclass
class DataGrid:
    n: list[int] = field(default_factory=lambda: [48])
    seed: int = 0
    images: bool = True
    workers: int = 1


@dataclass
class TrainGrid:
    arch: list[str] = field(default_factory=lambda: ["unet_xattn"])
    obs: str = "image"
    preset: str = "tiny"
    context: list[int] = field(default_factory=lambda: [4])
    history: list[str] = field(default_factory=lambda: ["fixed"])
    min_context: int | None = None
    past: str = "full"  # or short:K: past actions predicted, capped at K (cells with T_o <= K predict all T_o)
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int = 2000
    batch_size: int = 64
    extra: list[str] = field(default_factory=list)


@dataclass
class EvalGrid:
    trials: int = 200
    workers: int = 1
    checkpoints: str = "all"  # all | latest
    time_limit: float | None = None
    batch: int = 1  # trials per worker sampled together (lcdp eval --batch)
    extra: list[str] = field(default_factory=list)


@dataclass
class SweepConfig:
    task: str
    out: str
    data: DataGrid = field(default_factory=DataGrid)
    train: TrainGrid = field(default_factory=TrainGrid)
    eval: EvalGrid = field(default_factory=EvalGrid)
    jobs: int = 1

    @classmethod
    def from_dict(cls, d: dict) -> "SweepConfig":
        known = {"task", "out", "data", "train", "eval", "jobs"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown sweep config keys {sorted(unknown)} (known: {sorted(known)})")
        if "task" not in d or "out" not in d:
            raise ValueError("a sweep config needs `task` and `out`")

        def build(klass, values, listed):
            values = dict(values or {})
            names = {f.name for f in klass.__dataclass_fields__.values()}
            bad = set(values) - names
            if bad:
                raise ValueError(f"unknown keys {sorted(bad)} in sweep `{klass.__name__}` (known: {sorted(names)})")
            for key in listed:
                if key in values:
                    values[key] = _as_list(values[key])
            return klass(**values)

        config = cls(task=d["task"], out=str(d["out"]), data=build(DataGrid, d.get("data"), ["n"]),
                     train=build(TrainGrid, d.get("train"), ["arch", "context", "history", "seeds"]),
                     eval=build(EvalGrid, d.get("eval"), []), jobs=int(d.get("jobs", 1)))
        if config.jobs < 1:
            raise ValueError("jobs must be at least 1")
        if config.eval.checkpoints not in ("all", "latest"):
            raise ValueError("eval.checkpoints must be `all` or `latest`")
        return config

    @classmethod
    def load(cls, path: str | Path) -> "SweepConfig":
        return cls.from_dict(yaml.safe_load(Path(path).read_text()))


@dataclass(frozen=True)
class Cell:
    task: str
    data: int
    arch: str
    obs: str
    context: int
    history: str
    seed: int

    @property
    def name(self) -> str:
        return f"n{self.data}-{self.arch}-{self.obs}-T{self.context}-{self.history}-s{self.seed}"


def cells(config: SweepConfig) -> list[Cell]:
    t = config.train
    return [Cell(config.task, n, arch, t.obs, context, history, seed)
            for n, arch, context, history, seed in itertools.product(config.data.n, t.arch, t.context, t.history,
                                                                     t.seeds)]


def _lcdp() -> list[str]:
    return [sys.executable, "-m", "lcdp.cli"]


def dataset_path(config: SweepConfig, n: int) -> Path:
    return Path(config.out) / "data" / f"{config.task}-n{n}.zarr"


def datagen_command(config: SweepConfig, n: int) -> list[str]:
    d = config.data
    cmd = ["datagen", config.task, "--n", str(n), "--out", str(dataset_path(config, n)), "--seed", str(d.seed),
           "--workers", str(d.workers), "--quiet"]
    return cmd + ([] if d.images else ["--no-images"])


def train_command(config: SweepConfig, cell: Cell) -> list[str]:
    t = config.train
    folder = Path(config.out) / "cells" / cell.name
    cmd = ["train", "--data", str(dataset_path(config, cell.data)), "--arch", cell.arch, "--preset", t.preset,
           "--obs", cell.obs, "--context", str(cell.context), "--history", cell.history, "--steps", str(t.steps),
           "--batch-size", str(t.batch_size), "--seed", str(cell.seed), "--out", str(folder / "train")]
    if t.past != "full":
        k = parse_past(t.past, MAX_CONTEXT)
        cmd += ["--past", "full" if cell.context <= k else t.past]
    if cell.history != "fixed" and t.min_context is not None:
        cmd += ["--min-context", str(t.min_context)]
    return cmd + [str(x) for x in t.extra]


def eval_command(config: SweepConfig, cell: Cell) -> list[str]:
    e = config.eval
    folder = Path(config.out) / "cells" / cell.name
    ckpt = folder / "train" / ("checkpoints/latest" if e.checkpoints == "latest" else "")
    cmd = ["eval", config.task, "--ckpt", str(ckpt).rstrip("/"), "--trials", str(e.trials), "--workers",
           str(e.workers), "--out", str(folder / "eval"), "--quiet", "--resume"]
    if e.time_limit:
        cmd += ["--time-limit", str(e.time_limit)]
    if e.batch > 1:
        cmd += ["--batch", str(e.batch)]
    return cmd + [str(x) for x in e.extra]


def _shell(cmd: list[str]) -> str:
    return "lcdp " + " ".join(shlex.quote(c) for c in cmd)


def print_commands(config: SweepConfig) -> list[str]:
    lines = [_shell(datagen_command(config, n)) for n in config.data.n]
    lines += [f"{_shell(train_command(config, c))}; {_shell(eval_command(config, c))}" for c in cells(config)]
    return lines


def _run(cmd: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        f.write(f"\n$ {_shell(cmd)}\n")
        f.flush()
        proc = subprocess.run(_lcdp() + cmd, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"`{_shell(cmd)}` failed (exit {proc.returncode}); see {log}")


def cell_result(config: SweepConfig, cell: Cell) -> dict | None:
    summary_path = Path(config.out) / "cells" / cell.name / "eval" / "summary.json"
    if not summary_path.exists():
        return None
    summary = json.loads(summary_path.read_text())
    best = summary.get("best", summary.get("policy"))
    return {"task": cell.task, "arch": cell.arch, "obs": cell.obs, "context": cell.context, "data": cell.data,
            "history": cell.history, "seed": cell.seed, "best_checkpoint": best, "metrics": summary["metrics"],
            "per_mode": summary.get("per_mode")}


def collect(config: SweepConfig, seconds: float | None = None) -> dict:
    out = Path(config.out)
    results = [r for r in (cell_result(config, c) for c in cells(config)) if r is not None]
    missing = [c.name for c in cells(config) if cell_result(config, c) is None]
    table = {"cells": results, "seconds": round(seconds, 1) if seconds is not None else None}
    if missing:
        table["missing"] = missing
    (out / "results.json").write_text(json.dumps(table, indent=2))
    names = ["task_success", "manipulation_completion", "contextual_success"]
    with open(out / "results.csv", "w") as f:
        f.write("task,data,arch,obs,context,history,seed,metric,k,n,rate,ci95_low,ci95_high\n")
        for r in results:
            for m in names:
                v = r["metrics"].get(m)
                if v is None:
                    continue
                lo, hi = v["ci95"] or (None, None)
                f.write(f"{r['task']},{r['data']},{r['arch']},{r['obs']},{r['context']},{r['history']},{r['seed']},"
                        f"{m},{v['k']},{v['n']},{v['rate']},{lo},{hi}\n")
    present = [m for m in names if any(m in r["metrics"] for r in results)]
    lines = ["| data | arch | obs | T_o | history | seed | " + " | ".join(m.replace("_", " ") for m in present) + " |",
             "|---" * (6 + len(present)) + "|"]
    for r in results:
        lines.append(f"| {r['data']} | {r['arch']} | {r['obs']} | {r['context']} | {r['history']} | {r['seed']} | "
                     + " | ".join(format_rate(r["metrics"][m]) for m in present) + " |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    if results:
        from lcdp.eval.report import report

        report([out / "results.json"], out / "success_vs_context.png")
    return table


def run_sweep(config: SweepConfig, progress: bool = True) -> dict:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_config.yaml").write_text(yaml.safe_dump(asdict(config), sort_keys=False))
    started = time.time()
    log = out / "sweep.log"
    for n in config.data.n:
        _run(datagen_command(config, n), log)
    todo = [c for c in cells(config) if cell_result(config, c) is None]
    skipped = len(cells(config)) - len(todo)
    if progress and skipped:
        print(f"sweep: {skipped} finished cells skipped", flush=True)

    def run_cell(i: int, cell: Cell) -> None:
        tag = f"sweep: cell {i + 1}/{len(todo)} {cell.name}"
        if progress:
            print(f"{tag}: training", flush=True)
        folder = out / "cells" / cell.name
        train_cmd = train_command(config, cell)
        if (folder / "train" / "checkpoints" / "latest" / "train_state.json").exists():
            train_cmd.append("--resume")
        _run(train_cmd, folder / "log.txt")
        if progress:
            print(f"{tag}: evaluating", flush=True)
        _run(eval_command(config, cell), folder / "log.txt")
        if progress:
            r = cell_result(config, cell)
            print(f"{tag}: task success {format_rate(r['metrics']['task_success'])}", flush=True)

    with ThreadPoolExecutor(config.jobs) as pool:
        for future in [pool.submit(run_cell, i, cell) for i, cell in enumerate(todo)]:
            future.result()
    return collect(config, time.time() - started)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("config", help="sweep YAML (see eval/sweeps/ for the paper's grids)")
    parser.add_argument("--out", default=None, help="override the config's output folder")
    parser.add_argument("--print-commands", action="store_true", help="print the shell lines instead of running")
    parser.add_argument("--collect", action="store_true", help="gather finished cells into the table and plots")


def run(args: argparse.Namespace) -> int:
    config = SweepConfig.load(args.config)
    if args.out:
        config.out = args.out
    if args.print_commands:
        print("\n".join(print_commands(config)))
        return 0
    table = collect(config) if args.collect else run_sweep(config)
    print((Path(config.out) / "results.md").read_text())
    print(f"results: {Path(config.out) / 'results.json'}, plot: {Path(config.out) / 'success_vs_context.png'}")
    print(json.dumps(table))
    return 0
