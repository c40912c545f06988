"""`lcdp quickstart [--task TASK] [--obs state|image]`: one of the paper's findings on a CPU, from one command.

Each built-in quickstart is a sweep config in eval/experiments/quickstarts/ (`TASK.yaml`, or
`TASK-image.yaml` for image observations) with a `quickstart:` block: the claims the run should show
(one cell's metric against a threshold, or its interval against a value) and the dataset info key of
the task's memory gap. The quickstart generates the demos, checks that the longest context covers the
measured gap, runs the sweep (cells side by side, batched evaluation), and prints the table, the
claims with yes / NO, and the sweep's JSON line.

The default, grasp-and-return, is the paper's memory result: a short-context policy (T_o = 4) cannot
remember which mat the brick came from (nor tell the task's phases apart), a long-context one can.
`--obs image` runs it from the cameras as the paper's frozen-encoder chain (`grasp-return-image.yaml`,
sweep groups): a short-context image policy trained end to end gives its encoder, frozen, to the
short and long denoisers, which train on its cached embeddings; only those two are evaluated.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from lcdp.eval.experiments.grid import TrainGrid, cell_folder
from lcdp.eval.experiments.sweep import SweepConfig, cells, datagen_command, dataset_path, run_logged, run_sweep, units
from lcdp.eval.experiments.claims import Claim, judged
from lcdp.policy.config import TrainConfig
from lcdp.settings import check_keys, read_yaml

DEFAULT_TASK = "grasp-return"
QUICKSTARTS = Path(__file__).with_name("quickstarts")


def quickstart_file(task: str, obs: str) -> Path:
    path = QUICKSTARTS / f"{task}{'-image' if obs == 'image' else ''}.yaml"
    if not path.is_file():
        there = ", ".join(sorted(p.stem for p in QUICKSTARTS.glob("*.yaml")))
        raise ValueError(f"no built-in quickstart for --task {task} --obs {obs} (built in: {there}); "
                         "`lcdp sweep CONFIG` runs any grid")
    return path


@dataclass(frozen=True)
class Quickstart:
    sweep: SweepConfig
    claims: tuple[Claim, ...]
    gap_key: str | None  # the dataset info key holding each demo's memory gap
    expected_minutes: float | None
    batch_given: bool = False  # whether the file sets eval.batch (else: two lockstep chunks per worker)

    @classmethod
    def load(cls, path: Path) -> "Quickstart":
        d = read_yaml(path)
        block = d.pop("quickstart", None) or {}
        check_keys(block, {"claims", "gap", "minutes"}, f"{path}: quickstart")
        claims = tuple(Claim(**c) for c in block.get("claims", []))
        return cls(SweepConfig.from_dict(d, str(path)), claims, block.get("gap"), block.get("minutes"),
                   "batch" in (d.get("eval") or {}))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default=DEFAULT_TASK, help=f"which built-in quickstart (default {DEFAULT_TASK})")
    parser.add_argument("--obs", choices=("state", "image"), default="state", help="the policies' observations")
    parser.add_argument("--out", default=None, help="output folder (default: the quickstart's, runs/quickstart...)")
    parser.add_argument("--trials", type=int, default=None, help="trials per policy (half per side for memory "
                        "tasks; default: the quickstart's, 100); 200: the full protocol")
    parser.add_argument("--steps", type=int, default=None, help="training steps per policy")
    parser.add_argument("--seeds", type=int, default=None, metavar="N",
                        help="train every policy with seeds 0..N-1, as replicates of its cell: results show the "
                        "pooled interval, each seed's rate, their spread and a seed-mean interval (default 1)")
    parser.add_argument("--n", type=int, default=None, help="scripted demos (one data scale instead of the quickstart's)")
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per trial")
    parser.add_argument("--workers", type=int, default=None, help="processes for datagen and each evaluation")
    parser.add_argument("--execution-noise", type=float, default=None, metavar="STD",
                        help="DART noise of the scripted demos in m (`lcdp datagen --execution-noise`); 0 turns it "
                             "off (default: the quickstart's); give a new --out, a dataset keeps its noise")


def _check(args: argparse.Namespace) -> None:
    for flag in ("trials", "steps", "n", "workers", "seeds"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            raise ValueError(f"--{flag.replace('_', '-')} must be at least 1")
    noise = getattr(args, "execution_noise", None)
    if noise is not None and not (noise >= 0 and math.isfinite(noise)):
        raise ValueError(f"--execution-noise must be a finite number >= 0 (m), got {noise}")


def _training_grids(sweep: SweepConfig) -> dict[str, TrainGrid]:
    """Every stage's training grid, by the prefix its keys have in the sweep file."""
    return {("train" if g.name is None else f"groups.{g.name}"): g.grid for g in sweep.all_groups()}


def configure(args: argparse.Namespace) -> Quickstart:
    """The built-in quickstart with the command line's overrides applied, each recorded in
    `sweep.overrides` (sweep-file key -> value; written to OUT/sweep_config.yaml with the run)."""
    _check(args)
    quickstart = Quickstart.load(quickstart_file(args.task, args.obs))
    sweep, changes = quickstart.sweep, {}
    if getattr(args, "execution_noise", None) is not None:
        sweep.data.execution_noise = changes["data.execution_noise"] = args.execution_noise
    if args.out:
        sweep.out = changes["out"] = str(args.out)
    if args.n:
        sweep.data.n = changes["data.n"] = [args.n]
    if args.workers:
        sweep.data.workers = sweep.eval.workers = changes["data.workers"] = changes["eval.workers"] = args.workers
    for prefix, grid in _training_grids(sweep).items():
        if args.steps:
            # the file's warm-up, or TrainConfig's default, at most a fifth of the run
            warmup = min(grid.train.get("warmup_steps", TrainConfig().warmup_steps), args.steps // 5)
            for key, value in (("steps", args.steps), ("warmup_steps", warmup), ("val_every", max(1, args.steps // 2))):
                grid.train[key] = changes[f"{prefix}.train.{key}"] = value
        if getattr(args, "seeds", None):
            grid.seeds = changes[f"{prefix}.seeds"] = list(range(args.seeds))
    if args.trials:
        sweep.eval.trials = changes["eval.trials"] = args.trials
    if args.time_limit:
        sweep.eval.time_limit = changes["eval.time_limit"] = args.time_limit
    if not quickstart.batch_given:
        # Each cell's trials run in lockstep chunks, two per worker: one batched denoiser call per tick.
        sweep.eval.batch = changes["eval.batch"] = max(1, math.ceil(sweep.eval.trials / (2 * sweep.eval.workers)))
    sweep.overrides.update(changes)
    return quickstart


def stages(sweep: SweepConfig) -> str:
    """The quickstart's training runs in words: each group's contexts, whether its encoder is frozen from
    another group's and whether it is evaluated."""
    parts = []
    for group in sweep.all_groups():
        grid = group.grid
        what = [f"{grid.train.get('steps', '?')} steps"]
        if group.encoder_from:
            what.append(f"encoder frozen from {group.encoder_from}, embeddings cached")
        if not group.evaluate:
            what.append("not evaluated")
        name = f"{group.name}: " if group.name else ""
        parts.append(f"{name}T_o = {', '.join(map(str, grid.context))} ({'; '.join(what)})")
    return " -> ".join(parts)


def evaluated_contexts(sweep: SweepConfig) -> list[int]:
    return sorted({c for g in sweep.all_groups() if g.evaluate for c in g.grid.context})


def stage_times(sweep: SweepConfig) -> str:
    """Each training run's wall times (train, evaluations) as the sweep recorded them, in minutes."""
    parts = []
    for name, unit in units(sweep).items():
        path = cell_folder(sweep, unit[0]) / "seconds.json"
        if path.is_file():
            times = json.loads(path.read_text())
            parts.append(f"{name}: " + ", ".join(f"{k} {v / 60:.1f}" for k, v in times.items()))
    return "; ".join(parts)


def measured_gap(path: Path, key: str) -> int | None:
    """The longest memory gap over the dataset's demos, as datagen recorded it in each episode's info."""
    from lcdp.datagen.dataset import Dataset

    ds = Dataset(path)
    gaps = [ds.episode_meta(i).info.get(key) for i in range(ds.n_episodes)]
    gaps = [g for g in gaps if g is not None]
    return max(gaps) if gaps else None


def run(args: argparse.Namespace) -> int:
    started = time.time()
    quickstart = configure(args)
    sweep = quickstart.sweep
    out = Path(sweep.out)
    if sweep.overrides:
        print("quickstart: settings over the file's (recorded in sweep_config.yaml): "
              + ", ".join(f"{key} = {value}" for key, value in sweep.overrides.items()), flush=True)
    for n in sweep.data.n:
        print(f"quickstart: {n} scripted {sweep.task} demos -> {dataset_path(sweep, n)}", flush=True)
        run_logged(datagen_command(sweep, n), out / "sweep.log")
    contexts = evaluated_contexts(sweep)
    longest = max(contexts)
    if quickstart.gap_key:
        gap = max(filter(None, (measured_gap(dataset_path(sweep, n), quickstart.gap_key) for n in sweep.data.n)),
                  default=None)
        if gap is None:
            raise ValueError(f"the demos record no {quickstart.gap_key!r}: did the expert finish its task?")
        print(f"quickstart: memory gap G = {gap} frames (the last frame that shows the side -> the first action "
              f"that depends on it); the longest context, T_o = {longest}, "
              f"{'covers it' if longest > gap else 'does NOT cover it'}", flush=True)
    seeds = max(len(group.grid.seeds) for group in sweep.all_groups())  # the estimate is for one seed
    minutes = (f"; about {quickstart.expected_minutes * seeds:g} minutes on two cores" if quickstart.expected_minutes
               else "")
    evaluated = [c for c in cells(sweep) if c.evaluate]
    print(f"quickstart: {len(evaluated)} policies evaluated (T_o = {', '.join(map(str, contexts))}), trained as "
          f"{stages(sweep)}{minutes}", flush=True)
    table = run_sweep(sweep)
    table["seconds"] = round(time.time() - started, 1)
    table["claims"] = judged(quickstart.claims, table["cells"])
    (out / "results.json").write_text(json.dumps(table, indent=2))
    print("\n" + (out / "results.md").read_text())
    times = stage_times(sweep)
    if times:
        print(f"wall minutes per training run: {times}\n")
    if quickstart.claims:
        print("What it should show (the paper's finding):")
        for claim in quickstart.claims:
            print(claim.line(table["cells"]))
    print(f"\ntable: {out / 'results.md'}   plot: {out / 'success_vs_context.png'}   "
          f"cells: {out / 'cells'}   ({table['seconds'] / 60:.1f} min)")
    print(json.dumps(table))
    return 0
