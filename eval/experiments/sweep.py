"""`lcdp sweep CONFIG.yaml`: a grid of (data scale, architecture, observations, context, history, past, seed) cells.

Each cell's training config is a `RunConfig` written to OUT/cells/CELL/train.yaml and trained with
`lcdp train --config` it; its checkpoints are evaluated with `lcdp eval` (once per past-token
verification K), and the best checkpoint's metrics are its result. Datasets are generated once per
data scale with `lcdp datagen`. Finished cells (their eval `summary.json` present) are skipped on a
re-run, so a killed sweep continues where it stopped. A cell that takes its encoder from another
(`encoder_from`, see eval/experiments/grid.py) runs after that one. Results: OUT/results.json,
results.csv, results.md and the plots and tables of `lcdp report`.

`--print-commands` writes the cells' train.yaml files and prints the shell lines instead, in an order
that runs every encoder source before its users (datagen first, then one `lcdp train --config ...;
lcdp eval ...` line per training run; a cell whose encoder is its source's *best* checkpoint, known
only once that one is evaluated, gets `lcdp sweep CONFIG --cell NAME`, which resolves it then) for a
cluster scheduler; `--cell NAME` runs one training run and its evaluations; `--collect` gathers the
outputs into the table; `--ray [ADDRESS]` runs the training runs and evaluations as Ray tasks
(eval/experiments/ray_sweep.py).

Config (YAML; the shipped grids are in eval/experiments/sweeps/):
    task: grasp-return
    out: runs/sweep-grasp
    data: {n: [12, 24, 48], seed: 0, images: false, workers: 2}
    train:
      arch: [unet_xattn]            # the axes: a value or a list each, one cell per combination
      obs: state
      context: [4, 8, 48]
      history: [fixed]
      past: [full, "short:1"]       # optional axis (else policy.past, default full)
      seeds: [0]
      policy: {preset: tiny}        # PolicyConfig fields every cell shares
      train: {steps: 2000, batch_size: 64, lr: 1.0e-3, warmup_steps: 100}   # TrainConfig fields
      threads: 1                    # torch threads of each `lcdp train` (default: torch's choice)
    eval: {trials: 200, workers: 2, checkpoints: all, device: cpu, verify: [0, 8]}   # checkpoints: all | latest
    groups:                         # optional: named groups of cells, each the train grid with changes
      encoder: {context: [2], evaluate: false}
      frozen: {context: [4, 48], encoder_from: encoder, encoder_checkpoint: latest}
    jobs: 1   # training runs at once (each trains, then evaluates, in its own processes)

`past: short:K` gives the cells with T_o <= K full past prediction (they predict all T_o past
actions); `policy.min_context` applies to the variable-history cells only.

`groups:` are described in `lcdp.eval.experiments.grid`; the `data:` and `eval:` keys are the fields of
`DatagenSettings` (datagen/settings.py) and `EvalSettings` (eval/settings.py), whose help `lcdp datagen
--help` and `lcdp eval TASK --help` print, and the cells' datagen and eval lines are built from them.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import yaml

from lcdp import durable
from lcdp.eval.experiments.grid import (Cell, SweepConfig, TrainGrid, cell_folder, cell_run_config, cells,
                                        dataset_path, encoder_source)
from lcdp.eval.experiments.claims import judged
from lcdp.eval.metrics import format_p, format_rate
from lcdp.eval.replicates import format_over_seeds, replicates
from lcdp.eval.selection import BIASED
from lcdp.eval.settings import axes, sweep_flags
from lcdp.settings import command_flags

__all__ = ["Cell", "SweepConfig", "TrainGrid", "cells", "collect", "datagen_command",
           "dataset_path", "print_commands", "run_logged", "run_sweep", "units"]


class NotReady(ValueError):
    """A cell's encoder source has not finished."""


def _lcdp() -> list[str]:
    return [sys.executable, "-m", "lcdp.cli"]


def units(config: SweepConfig) -> dict[str, list[Cell]]:
    """The training runs of the sweep (name -> its evaluation cells), encoder sources first."""
    out: dict[str, list[Cell]] = {}
    for cell in cells(config):
        out.setdefault(cell.name, []).append(cell)
    return out


def datagen_command(config: SweepConfig, n: int) -> list[str]:
    """The `lcdp datagen` line of data scale `n`: the sweep's data settings as options (those marked
    `always`, then those that differ from the defaults: datagen/settings.py)."""
    always, changed = command_flags(config.data, "sweep")
    return ["datagen", config.task, "--n", str(n), "--out", str(dataset_path(config, n)), *always, "--quiet", *changed]


def write_train_config(config: SweepConfig, cell: Cell, encoder: Path | None = None) -> Path:
    """OUT/cells/CELL/train.yaml: the cell's RunConfig, as `lcdp train --config` reads it."""
    path = cell_folder(config, cell) / "train.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cell_run_config(config, cell, encoder).to_dict(), sort_keys=False))
    return path


def train_command(config: SweepConfig, cell: Cell) -> list[str]:
    cmd = ["train", "--config", str(cell_folder(config, cell) / "train.yaml")]
    threads = group_grid(config, cell).threads
    return cmd + (["--threads", str(threads)] if threads else [])


def group_grid(config: SweepConfig, cell: Cell):
    return next(g.grid for g in config.all_groups() if g.name == cell.group)


def eval_command(config: SweepConfig, cell: Cell) -> list[str]:
    """The cell's `lcdp eval` line: its checkpoints, and the sweep's eval settings as options (those marked
    `always`, then those that differ from `lcdp eval`'s defaults: eval/settings.py)."""
    e = config.eval
    folder = cell_folder(config, cell)
    ckpt = folder / "train" / ("checkpoints/latest" if e.checkpoints == "latest" else "")
    always, changed = sweep_flags(e, **{name: getattr(cell, name) for name in axes(type(e))})
    return ["eval", config.task, "--ckpt", str(ckpt).rstrip("/"), *always, "--out", str(folder / cell.eval_name),
            "--quiet", "--resume", *changed]


def _shell(cmd: list[str]) -> str:
    return "lcdp " + " ".join(shlex.quote(c) for c in cmd)


def _resolved_at_run_time(cell: Cell) -> bool:
    return bool(cell.encoder_from) and cell.encoder_checkpoint == "best"


def print_commands(config: SweepConfig, config_path: str | Path | None = None) -> list[str]:
    """The shell lines of the sweep, encoder sources before their users (the cells' train.yaml files
    are written, for the lines to read)."""
    lines = [_shell(datagen_command(config, n)) for n in config.data.n]
    for name, unit in units(config).items():
        first = unit[0]
        if _resolved_at_run_time(first):
            if config_path is None:
                raise ValueError(f"cell {name} takes its source's best checkpoint: its line needs the config path")
            lines.append(_shell(["sweep", str(config_path), "--out", str(config.out), "--cell", name]))
            continue
        write_train_config(config, first)
        lines.append("; ".join([_shell(train_command(config, first))]
                               + [_shell(eval_command(config, c)) for c in unit if c.evaluate]))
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


def trained(config: SweepConfig, cell: Cell) -> bool:
    """Whether the cell's training run has reached its last step."""
    path = cell_folder(config, cell) / "train" / "checkpoints" / "latest" / "config.json"
    if not path.is_file():
        return False
    return json.loads(path.read_text()).get("step", -1) >= cell_run_config(config, cell).train.steps


def unit_done(config: SweepConfig, unit: list[Cell]) -> bool:
    if not unit[0].evaluate:
        return trained(config, unit[0])
    return all(cell_result(config, c) is not None for c in unit)


def train_unit(config: SweepConfig, unit: list[Cell], say=lambda msg: None) -> None:
    """Train one run (resuming a started one); a chained run's encoder is resolved here (its source must
    be done)."""
    from lcdp.policy.resume import run_files

    first = unit[0]
    folder = cell_folder(config, first)
    encoder = None
    if first.encoder_from:
        source = units(config)[first.encoder_from]
        if not unit_done(config, source) and not (first.encoder_checkpoint == "latest" and trained(config, source[0])):
            raise NotReady(f"cell {first.name} takes its encoder from {first.encoder_from}, which has not "
                           f"finished; run that one first (lcdp sweep CONFIG --cell {first.encoder_from})")
        encoder = encoder_source(config, source[0], first.encoder_checkpoint)
        say(f"encoder from {encoder}")
    say("training")
    write_train_config(config, first, encoder)
    train_cmd = train_command(config, first)
    if run_files(folder / "train"):
        train_cmd.append("--resume")
    began = time.time()
    run_logged(train_cmd, folder / "log.txt")
    record_seconds(folder, "train", time.time() - began)


def record_seconds(folder: Path, step: str, seconds: float) -> None:
    """Add `step`'s wall time (train, eval, eval-verifyK) to the cell's seconds.json (a resumed step's
    time is that of its last part)."""
    path = folder / "seconds.json"
    times = json.loads(path.read_text()) if path.is_file() else {}
    times[step] = round(seconds, 1)
    durable.write_json(path, times)  # cell_result reads it; a crash mid-write must not leave it torn


def evaluate_unit(config: SweepConfig, unit: list[Cell], say=lambda msg: None) -> list[dict]:
    """The evaluations of one trained run (one per past-token verification K); their results."""
    results = []
    for cell in (c for c in unit if c.evaluate):
        say("evaluating" + (f" with verify {cell.verify}" if cell.verify else ""))
        began = time.time()
        run_logged(eval_command(config, cell), cell_folder(config, cell) / "log.txt")
        record_seconds(cell_folder(config, cell), cell.eval_name, time.time() - began)
        results.append(cell_result(config, cell))
        say(f"{cell.eval_name}: task success {format_rate(results[-1]['metrics']['task_success'])}")
    return results


_PRINT_LOCK = threading.Lock()


def _say_line(line: str) -> None:
    """One whole line on stdout: cells run on threads, and print() writes the line and its end apart."""
    with _PRINT_LOCK:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def run_unit(config: SweepConfig, unit: list[Cell], tag: str = "", progress: bool = True) -> None:
    """Train one run and run its evaluations."""
    say = (lambda msg: _say_line(f"{tag}: {msg}")) if progress else (lambda msg: None)
    train_unit(config, unit, say)
    evaluate_unit(config, unit, say)


def cell_result(config: SweepConfig, cell: Cell) -> dict | None:
    summary_path = cell_folder(config, cell) / cell.eval_name / "summary.json"
    if not summary_path.exists():
        return None
    summary = json.loads(summary_path.read_text())
    best = summary.get("best", summary.get("policy"))
    chosen = next((s for s in summary.get("checkpoints", []) if s["policy"] == best), summary)
    timing = cell_folder(config, cell) / "seconds.json"
    times = json.loads(timing.read_text()) if timing.is_file() else {}
    return {"task": cell.task, "arch": cell.arch, "obs": cell.obs, "context": cell.context, "data": cell.data,
            "history": cell.history, "seed": cell.seed, "past": cell_run_config(config, cell).policy.past,
            "verify": cell.verify, "group": cell.group, "frozen_encoder": bool(cell.encoder_from),
            "encoder_from": cell.encoder_from, "cell": cell.name, "best_checkpoint": best,
            "metrics": summary["metrics"], "per_mode": summary.get("per_mode"),
            "contact_offset_mm": chosen.get("contact_offset_mm"), "summary": str(summary_path),
            **{key: summary[key] for key in ("coverage", "side_independence", "pass_throughs", "checkpoint_choice")
               if key in summary},
            "seconds": {k: times[k] for k in ("train", cell.eval_name) if k in times}}


def collect(config: SweepConfig, seconds: float | None = None) -> dict:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    evaluated = [c for c in cells(config) if c.evaluate]
    results = [r for r in (cell_result(config, c) for c in evaluated) if r is not None]
    missing = [c.label for c in evaluated if cell_result(config, c) is None]
    table = {"cells": results, "replicates": replicates(results),
             "seconds": round(seconds, 1) if seconds is not None else None}
    if missing:
        table["missing"] = missing
    names = ["task_success", "manipulation_completion", "contextual_success"]
    with open(out / "results.csv", "w") as f:
        f.write("task,group,data,arch,obs,context,history,past,seed,verify,metric,k,n,rate,ci95_low,ci95_high\n")
        for r in results:
            for m in names:
                v = r["metrics"].get(m)
                if v is None:
                    continue
                lo, hi = v["ci95"] or (None, None)
                f.write(f"{r['task']},{r['group'] or ''},{r['data']},{r['arch']},{r['obs']},{r['context']},"
                        f"{r['history']},{r['past']},{r['seed']},{r['verify']},{m},{v['k']},{v['n']},{v['rate']},"
                        f"{lo},{hi}\n")
    present = [m for m in names if any(m in r["metrics"] for r in results)]
    extra = [k for k in ("group", "past", "verify") if len({r[k] for r in results}) > 1]
    covered = any("coverage" in r for r in results)  # push-T: the mean final coverage and the score
    sided = any("side_independence" in r for r in results)  # memory tasks: Fisher p, pass-throughs
    columns = ["data", "arch", "obs", "T_o", "history", *extra, "seed"]
    added = (["mean coverage", "score"] if covered else []) + (["sides Fisher p", "pass-throughs"] if sided else [])
    lines = ["| " + " | ".join(columns + [m.replace("_", " ") for m in present] + added) + " |",
             "|---" * (len(columns) + len(present) + len(added)) + "|"]
    for r in results:
        values = [r["data"], r["arch"], r["obs"], r["context"], r["history"], *(r[k] for k in extra), r["seed"]]
        coverage = r.get("coverage") or {}
        lines.append("| " + " | ".join(str(v) for v in values) + " | "
                     + " | ".join(format_rate(r["metrics"][m]) for m in present)
                     + (f" | {coverage.get('final_mean', '-')} | {coverage.get('score_mean', '-')}" if covered else "")
                     + (f" | {_side_cells(r)}" if sided else "") + " |")
    biased = [r for r in results if (r.get("checkpoint_choice") or {}).get("method") == BIASED]
    if biased:
        lines += ["", f"Best of N on its own trials (biased upward; eval.select_trials: 0): "
                  + ", ".join(f"T_o = {r['context']} seed {r['seed']} ({r['checkpoint_choice']['n']} checkpoints)"
                              for r in biased)]
    selected = [r for r in results if (r.get("checkpoint_choice") or {}).get("method") == "selection_trials"]
    if selected:
        lines += ["", "Checkpoints chosen on selection trials disjoint from the reported ones: "
                  + ", ".join(f"T_o = {r['context']} seed {r['seed']}: {r['best_checkpoint']} of "
                              f"{r['checkpoint_choice']['n']} on {r['checkpoint_choice']['trials']}" for r in selected)]
    if any(len(g["seeds"]) > 1 for g in table["replicates"]):
        lines += ["", replicates_table(table["replicates"], present, extra)]
    if config.claims and results:
        table["claims"] = judged(config.claims, results)
        lines += ["", "Claims:", "", *(claim.line(results) for claim in config.claims)]
    (out / "results.json").write_text(json.dumps(table, indent=2))
    (out / "results.md").write_text("\n".join(lines) + "\n")
    if results:
        from lcdp.eval.experiments.report import report

        report([out / "results.json"], out / "success_vs_context.png")
    return table


def _side_cells(r: dict) -> str:
    sides, passes = r.get("side_independence"), r.get("pass_throughs")
    return (f"{format_p(sides['fisher_p']) if sides else '-'} (n = {sides['n'] if sides else 0}) | "
            + (format_rate(passes) if passes else "-"))


def replicates_table(groups: list[dict], present: list[str], extra: list[str]) -> str:
    """results.md's table over training seeds: per cell and metric the pooled Wilson interval, each seed's
    rate, their spread and the seed-mean t interval; for memory tasks the pooled side table's Fisher p
    and pass-throughs as well."""
    columns = ["data", "arch", "obs", "T_o", "history", *extra, "seeds", "metric", "pooled (Wilson 95%)",
               "per seed; spread; seed mean [t 95%]"]
    lines = ["Over training seeds (pooled: all trials of the cell's seeds; seed mean: a t interval on the seed "
             "rates, README \"Training seeds as replicates\"):", "",
             "| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    for g in groups:
        key = [g["data"], g["arch"], g["obs"], g["context"], g["history"], *(g[k] for k in extra),
               ",".join(map(str, g["seeds"]))]
        rows = [(m.replace("_", " "), format_rate(g["metrics"][m]), g["over_seeds"].get(m)) for m in present
                if m in g["metrics"]]
        if g.get("side_independence"):
            test = "Fisher" if g["side_independence"].get("test", "fisher") == "fisher" else "CMH over seeds"
            rows.append((f"sides {test} p", f"{format_p(g['side_independence']['fisher_p'])} "
                         f"(n = {g['side_independence']['n']})", g["over_seeds"].get("side_fisher_p")))
            rows.append(("pass-throughs", format_rate(g["pass_throughs"]), g["over_seeds"].get("pass_through")))
        for name, pooled_text, entry in rows:
            lines.append("| " + " | ".join(str(v) for v in key) + f" | {name} | {pooled_text} | "
                         + (format_over_seeds(entry) if entry else "-") + " |")
    return "\n".join(lines)


def prepare(config: SweepConfig, progress: bool = True) -> dict[str, list[Cell]]:
    """Write the sweep's config beside its outputs and generate its datasets; the training runs still to
    do (in an order that puts every encoder source before its users)."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_config.yaml").write_text(yaml.safe_dump(asdict(config), sort_keys=False))
    for n in config.data.n:
        run_logged(datagen_command(config, n), out / "sweep.log")
    all_units = units(config)
    todo = {name: unit for name, unit in all_units.items() if not unit_done(config, unit)}
    skipped = len(all_units) - len(todo)
    if progress and skipped:
        print(f"sweep: {skipped} finished cells skipped", flush=True)
    return todo


def run_sweep(config: SweepConfig, progress: bool = True) -> dict:
    started = time.time()
    todo = prepare(config, progress)
    all_units = units(config)
    finished = {name: threading.Event() for name in all_units}
    failed: set[str] = set()
    for name in all_units:
        if name not in todo:
            finished[name].set()

    def run_one(i: int, name: str, unit: list[Cell]) -> None:
        try:
            source = unit[0].encoder_from
            if source:  # submitted after its source (topological order), so this wait cannot starve it
                finished[source].wait()
                if source in failed:
                    raise RuntimeError(f"cell {name} not run: {source}, whose encoder it takes, failed")
            run_unit(config, unit, f"sweep: cell {i + 1}/{len(todo)} {name}", progress)
        except BaseException:
            failed.add(name)
            raise
        finally:
            finished[name].set()

    with ThreadPoolExecutor(config.jobs) as pool:
        futures = [pool.submit(run_one, i, name, unit) for i, (name, unit) in enumerate(todo.items())]
        for future in futures:
            future.result()
    return collect(config, time.time() - started)
