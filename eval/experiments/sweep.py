"""`lcdp sweep CONFIG.yaml`: a grid of (data scale, architecture, observations, context, history, seed) cells.

Each cell's training config is a `RunConfig` written to OUT/cells/CELL/train.yaml and trained with
`lcdp train --config` it; its checkpoints are evaluated with `lcdp eval`, and the best checkpoint's
metrics are its result. Datasets are generated once per data scale with `lcdp datagen`. Finished
cells (an eval `summary.json` present) are skipped on a re-run, so a killed sweep continues where it
stopped. Results: OUT/results.json (SPEC §9), results.csv, results.md and the plots of `lcdp report`.

`--print-commands` writes the cells' train.yaml files and prints the shell lines instead (datagen
first, then one `lcdp train --config ...; lcdp eval ...` line per cell) for a cluster scheduler;
`--collect` gathers their outputs into the table.

Config (YAML; the shipped grids are in eval/experiments/sweeps/):
    task: grasp-return
    out: runs/sweep-grasp
    data: {n: [12, 24, 48], seed: 0, images: false, workers: 2}
    train:
      arch: [unet_xattn]            # the axes: a value or a list each, one cell per combination
      obs: state
      context: [4, 8, 48]
      history: [fixed]
      seeds: [0]
      policy: {preset: tiny, past: short:16}        # PolicyConfig fields every cell shares
      train: {steps: 2000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100}   # TrainConfig fields
      threads: 1                    # torch threads of each `lcdp train` (default: torch's choice)
    eval: {trials: 200, workers: 2, checkpoints: all, device: cpu}   # checkpoints: all | latest
    jobs: 1   # cells run at once (each trains, then evaluates, in its own processes)

`policy.past: short:K` gives the cells with T_o <= K full past prediction (they predict all T_o past
actions); `policy.min_context` applies to the variable-history cells only.

`groups:` (optional) makes the grid a union of named groups, each the `train:` grid with some of its
keys replaced (its `policy:` and `train:` merged into the shared ones), e.g. the naive cells and one
variable-history cell with short past prediction:
    groups:
      naive: {}
      vht: {context: [20], history: [progressive], policy: {past: "short:2", min_context: 2}}
Every group runs at every data scale; its cells' names start with the group's name.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from lcdp.policy.config import MAX_CONTEXT, PolicyConfig, RunConfig, TrainConfig, parse_past


def _as_list(value) -> list:
    return list(value) if isinstance(value, (list, tuple)) else [value]


@dataclass
class DataGrid:
    n: list[int] = field(default_factory=lambda: [48])
    seed: int = 0
    images: bool = True
    workers: int = 1


# Fields of the training config that the grid itself sets for each cell.
_SET_BY_GRID = {"policy": {"arch", "obs", "context"}, "train": {"task", "data", "out", "history", "seed", "resume"}}


@dataclass
class TrainGrid:
    """The training axes and what every cell shares: `policy` / `train` hold PolicyConfig / TrainConfig
    fields (the dataclass defaults for the rest)."""

    arch: list[str] = field(default_factory=lambda: ["unet_xattn"])
    obs: list[str] = field(default_factory=lambda: ["image"])
    context: list[int] = field(default_factory=lambda: [4])
    history: list[str] = field(default_factory=lambda: ["fixed"])
    seeds: list[int] = field(default_factory=lambda: [0])
    policy: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)
    threads: int | None = None

    def __post_init__(self):
        for section, cls in (("policy", PolicyConfig), ("train", TrainConfig)):
            setattr(self, section, _config_fields(cls, getattr(self, section), section))


def _kind(annotation) -> str:
    """A field's type as its first name: "float" for `float`, "int" for `int | None`, "list[int]"..."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    return text.split(" | ")[0].strip()


_SCALARS = {"int": int, "bool": bool, "str": str}


def _config_fields(cls, values, section: str) -> dict:
    """`values` checked against the fields of `cls`: a known name, not one the grid sets, a value of the
    field's type. A float written like 1e-3 (a string to YAML 1.1) is read as the number."""
    where = f"sweep train.{section}"
    if not isinstance(values, dict):
        raise ValueError(f"{where}: expected a mapping of {cls.__name__} fields, got {type(values).__name__}")
    kinds = {f.name: _kind(f.type) for f in dataclasses.fields(cls)}
    checked = {}
    for name, value in values.items():
        if name not in kinds:
            raise ValueError(f"{where}: {cls.__name__} has no field {name!r}; known: {sorted(kinds)}")
        if name in _SET_BY_GRID[section]:
            raise ValueError(f"{where}.{name} is set by the sweep for each cell (an axis, or the cell's "
                             "data, folder, history or seed)")
        kind, expected = kinds[name], _SCALARS.get(kinds[name])
        if value is not None and kind == "float" and not isinstance(value, bool):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{where}.{name}: expected a number, got {value!r}") from None
        elif value is not None and expected and (not isinstance(value, expected)
                                                 or (expected is int and isinstance(value, bool))):
            raise ValueError(f"{where}.{name}: expected {kind}, got {value!r}")
        checked[name] = value
    return checked


@dataclass
class EvalGrid:
    trials: int = 200
    workers: int = 1
    checkpoints: str = "all"  # all | latest
    time_limit: float | None = None
    batch: int = 1  # trials per worker sampled together (lcdp eval --batch)
    device: str = "cpu"  # torch device of the evaluated policies


# Keys of older sweep files, and where their settings go now.
_MOVED = {
    "train": (("extra", "preset", "steps", "batch_size", "past", "min_context"),
              "training settings are PolicyConfig / TrainConfig fields under train.policy / train.train, "
              "e.g. train: {policy: {preset: tiny}, train: {steps: 2000, lr: 1.0e-3}}"),
    "eval": (("extra",), "the evaluated policies' torch device is eval.device"),
}


@dataclass
class SweepConfig:
    task: str
    out: str
    data: DataGrid = field(default_factory=DataGrid)
    train: TrainGrid = field(default_factory=TrainGrid)
    eval: EvalGrid = field(default_factory=EvalGrid)
    jobs: int = 1
    groups: dict[str, TrainGrid] | None = None  # None: `train` is the one group

    def grid(self, group: str | None) -> TrainGrid:
        return self.train if group is None else self.groups[group]

    @classmethod
    def from_dict(cls, d: dict) -> "SweepConfig":
        known = {"task", "out", "data", "train", "eval", "jobs", "groups"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown sweep config keys {sorted(unknown)} (known: {sorted(known)})")
        if "task" not in d or "out" not in d:
            raise ValueError("a sweep config needs `task` and `out`")

        def build(klass, section, listed, values=None):
            values = dict((d.get(section) if values is None else values) or {})
            names = {f.name for f in dataclasses.fields(klass)}
            bad = set(values) - names
            old_keys, where_now = _MOVED.get(section, ((), ""))
            if bad & set(old_keys):
                raise ValueError(f"sweep {section}: {sorted(bad & set(old_keys))} are no longer sweep keys; "
                                 f"{where_now}")
            if bad:
                raise ValueError(f"unknown keys {sorted(bad)} in sweep `{section}` (known: {sorted(names)})")
            for key in listed:
                if key in values:
                    values[key] = _as_list(values[key])
            return klass(**values)

        from lcdp.envs import get_task

        get_task(d["task"])  # an unknown task fails here, listing the known ones
        axes = ["arch", "obs", "context", "history", "seeds"]
        groups = d.get("groups")
        if groups is not None and (not isinstance(groups, dict) or not groups
                                   or not all(isinstance(g, dict) for g in groups.values())):
            raise ValueError("sweep `groups` must map group names to mappings of `train:` keys")
        base = dict(d.get("train") or {})
        merged = {str(name): {**base, **g, **{k: {**(base.get(k) or {}), **(g.get(k) or {})}
                                              for k in ("policy", "train")}} for name, g in (groups or {}).items()}
        config = cls(task=d["task"], out=str(d["out"]), data=build(DataGrid, "data", ["n"]),
                     train=build(TrainGrid, "train", axes), eval=build(EvalGrid, "eval", []),
                     jobs=int(d.get("jobs", 1)),
                     groups={name: build(TrainGrid, f"groups.{name}", axes, g) for name, g in merged.items()} or None)
        if config.jobs < 1:
            raise ValueError("jobs must be at least 1")
        if config.eval.checkpoints not in ("all", "latest"):
            raise ValueError("eval.checkpoints must be `all` or `latest`")
        for cell in cells(config):  # every cell's training config is valid before anything runs
            run_config = cell_run_config(config, cell)
            run_config.policy.resolved()
            run_config.train.validate()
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
    group: str | None = None

    @property
    def name(self) -> str:
        group = f"{self.group}-" if self.group else ""
        return f"{group}n{self.data}-{self.arch}-{self.obs}-T{self.context}-{self.history}-s{self.seed}"


def cells(config: SweepConfig) -> list[Cell]:
    out = []
    for group in config.groups or [None]:
        t = config.grid(group)
        out += [Cell(config.task, n, arch, obs, context, history, seed, group)
                for n, arch, obs, context, history, seed in itertools.product(config.data.n, t.arch, t.obs,
                                                                              t.context, t.history, t.seeds)]
    return out


def _lcdp() -> list[str]:
    return [sys.executable, "-m", "lcdp.cli"]


def dataset_path(config: SweepConfig, n: int) -> Path:
    return Path(config.out) / "data" / f"{config.task}-n{n}.zarr"


def cell_folder(config: SweepConfig, cell: Cell) -> Path:
    return Path(config.out) / "cells" / cell.name


def datagen_command(config: SweepConfig, n: int) -> list[str]:
    d = config.data
    cmd = ["datagen", config.task, "--n", str(n), "--out", str(dataset_path(config, n)), "--seed", str(d.seed),
           "--workers", str(d.workers), "--quiet"]
    return cmd + ([] if d.images else ["--no-images"])


def cell_run_config(config: SweepConfig, cell: Cell) -> RunConfig:
    """The cell's training config: its group's shared fields, then the cell's axes, data and folder."""
    t = config.grid(cell.group)
    policy = {**t.policy, "arch": cell.arch, "obs": cell.obs, "context": cell.context}
    past = policy.get("past", "full")
    if past != "full" and cell.context <= parse_past(past, MAX_CONTEXT):
        policy["past"] = "full"  # a context within K: predict all of its past actions
    if cell.history == "fixed":
        policy.pop("min_context", None)
    train = {**t.train, "data": str(dataset_path(config, cell.data)), "history": cell.history,
             "seed": cell.seed, "out": str(cell_folder(config, cell) / "train")}
    return RunConfig.from_dict({"policy": policy, "train": train}, f"sweep cell {cell.name}")


def write_train_config(config: SweepConfig, cell: Cell) -> Path:
    """OUT/cells/CELL/train.yaml: the cell's RunConfig, as `lcdp train --config` reads it."""
    path = cell_folder(config, cell) / "train.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cell_run_config(config, cell).to_dict(), sort_keys=False))
    return path


def train_command(config: SweepConfig, cell: Cell) -> list[str]:
    cmd = ["train", "--config", str(cell_folder(config, cell) / "train.yaml")]
    return cmd + (["--threads", str(config.train.threads)] if config.train.threads else [])


def eval_command(config: SweepConfig, cell: Cell) -> list[str]:
    e = config.eval
    folder = cell_folder(config, cell)
    ckpt = folder / "train" / ("checkpoints/latest" if e.checkpoints == "latest" else "")
    cmd = ["eval", config.task, "--ckpt", str(ckpt).rstrip("/"), "--trials", str(e.trials), "--workers",
           str(e.workers), "--out", str(folder / "eval"), "--quiet", "--resume"]
    if e.time_limit:
        cmd += ["--time-limit", str(e.time_limit)]
    if e.batch > 1:
        cmd += ["--batch", str(e.batch)]
    if e.device != "cpu":
        cmd += ["--device", e.device]
    return cmd


def _shell(cmd: list[str]) -> str:
    return "lcdp " + " ".join(shlex.quote(c) for c in cmd)


def print_commands(config: SweepConfig) -> list[str]:
    """The shell lines of the sweep (the cells' train.yaml files are written, for the lines to read)."""
    lines = [_shell(datagen_command(config, n)) for n in config.data.n]
    for cell in cells(config):
        write_train_config(config, cell)
        lines.append(f"{_shell(train_command(config, cell))}; {_shell(eval_command(config, cell))}")
    return lines


def run_logged(cmd: list[str], log: Path) -> None:
    """Run `lcdp CMD...`, its output appended to `log`; a failure raises, naming the log."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        f.write(f"\n$ {_shell(cmd)}\n")
        f.flush()
        proc = subprocess.run(_lcdp() + cmd, stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"`{_shell(cmd)}` failed (exit {proc.returncode}); see {log}")


def cell_result(config: SweepConfig, cell: Cell) -> dict | None:
    summary_path = cell_folder(config, cell) / "eval" / "summary.json"
    if not summary_path.exists():
        return None
    summary = json.loads(summary_path.read_text())
    best = summary.get("best", summary.get("policy"))
    return {"task": cell.task, "arch": cell.arch, "obs": cell.obs, "context": cell.context, "data": cell.data,
            "history": cell.history, "seed": cell.seed, **({"group": cell.group} if cell.group else {}),
            "best_checkpoint": best, "metrics": summary["metrics"], "per_mode": summary.get("per_mode"),
            **({"coverage": summary["coverage"]} if "coverage" in summary else {})}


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
    covered = any("coverage" in r for r in results)  # push-T: the mean final coverage and the score
    lines = ["| data | arch | obs | T_o | history | seed | " + " | ".join(m.replace("_", " ") for m in present)
             + (" | mean coverage | score" if covered else "") + " |",
             "|---" * (6 + len(present) + 2 * covered) + "|"]
    for r in results:
        coverage = r.get("coverage") or {}
        lines.append(f"| {r['data']} | {r['arch']} | {r['obs']} | {r['context']} | {r['history']} | {r['seed']} | "
                     + " | ".join(format_rate(r["metrics"][m]) for m in present)
                     + (f" | {coverage.get('final_mean', '-')} | {coverage.get('score_mean', '-')}" if covered else "")
                     + " |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    if results:
        from lcdp.eval.experiments.report import report

        report([out / "results.json"], out / "success_vs_context.png")
    return table


def run_sweep(config: SweepConfig, progress: bool = True) -> dict:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_config.yaml").write_text(yaml.safe_dump(asdict(config), sort_keys=False))
    started = time.time()
    log = out / "sweep.log"
    for n in config.data.n:
        run_logged(datagen_command(config, n), log)
    todo = [c for c in cells(config) if cell_result(config, c) is None]
    skipped = len(cells(config)) - len(todo)
    if progress and skipped:
        print(f"sweep: {skipped} finished cells skipped", flush=True)

    def run_cell(i: int, cell: Cell) -> None:
        tag = f"sweep: cell {i + 1}/{len(todo)} {cell.name}"
        if progress:
            print(f"{tag}: training", flush=True)
        folder = cell_folder(config, cell)
        write_train_config(config, cell)
        train_cmd = train_command(config, cell)
        if (folder / "train" / "checkpoints" / "latest" / "train_state.json").exists():
            train_cmd.append("--resume")
        run_logged(train_cmd, folder / "log.txt")
        if progress:
            print(f"{tag}: evaluating", flush=True)
        run_logged(eval_command(config, cell), folder / "log.txt")
        if progress:
            r = cell_result(config, cell)
            print(f"{tag}: task success {format_rate(r['metrics']['task_success'])}", flush=True)

    with ThreadPoolExecutor(config.jobs) as pool:
        for future in [pool.submit(run_cell, i, cell) for i, cell in enumerate(todo)]:
            future.result()
    return collect(config, time.time() - started)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("config", help="sweep YAML (see eval/experiments/sweeps/ for the paper's grids)")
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
