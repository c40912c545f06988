"""`lcdp quickstart`: the paper's memory result on a CPU laptop, from one command.

Scripted grasp-and-return demos (N = 24), two state-observation UNet + cross-attention policies, one
at a short context (T_o = 4) and one longer than the task's memory gap G, each evaluated on at least
100 trials (half per side); then the table of the three metrics with Wilson intervals and a plot of
success against context length. A short-context policy cannot see which mat the brick came from
once the arm has waited at neutral, so its *contextual success* sits near a coin flip; the long one
can remember.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from lcdp.eval.metrics import format_rate
from lcdp.eval.sweep import DataGrid, EvalGrid, SweepConfig, TrainGrid, dataset_path, run_sweep

SHORT_CONTEXT = 4
DEFAULT_STEPS = 800
TIME_LIMIT = 30.0


def long_context_for(gap: int) -> int:
    """A multiple of 4 that holds the whole gap with a few frames to spare, at most 92."""
    return min(92, 4 * math.ceil((gap + 6) / 4))


def measured_gap(path: Path) -> int:
    from lcdp.datagen.dataset import Dataset

    ds = Dataset(path)
    # grasp-return records the gap up to the first side-dependent action (the carry back to a mat);
    # leaving neutral there is the side-independent grasp at the center.
    infos = [ds.episode_meta(i).info for i in range(ds.n_episodes)]
    gaps = [info.get("memory_gap_side", info.get("memory_gap")) for info in infos]
    gaps = [g for g in gaps if g is not None]
    if not gaps:
        raise ValueError(f"{path} records no memory gap")
    return max(gaps)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/quickstart")
    parser.add_argument("--trials", type=int, default=100, help="trials per policy (half per side); 200: the full protocol")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps per policy")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT,
                        help="seconds per trial (the scripted demos take 13-16 s)")
    parser.add_argument("--workers", type=int, default=2, help="processes per stage (the two policies train side by side)")
    parser.add_argument("--n", type=int, default=24, help="scripted demos")


def quickstart_config(args: argparse.Namespace) -> SweepConfig:
    """The built-in sweep: both cells train at once (one core each), then evaluate with batched trials."""
    return SweepConfig(
        task="grasp-return",
        out=str(args.out),
        data=DataGrid(n=[args.n], seed=0, images=False, workers=args.workers),
        train=TrainGrid(arch=["unet_xattn"], obs="state", preset="tiny", context=[SHORT_CONTEXT], history=["fixed"],
                        seeds=[0], steps=args.steps, batch_size=args.batch_size,
                        extra=["--lr", "1e-3", "--warmup-steps", str(min(100, args.steps // 5)), "--prediction", "sample",
                               "--val-every", str(max(1, args.steps // 2)), "--threads", "1"]),
        eval=EvalGrid(trials=args.trials, workers=args.workers, checkpoints="latest", time_limit=args.time_limit,
                      batch=max(1, math.ceil(args.trials / (2 * args.workers)))),
        jobs=2,
    )


def run(args: argparse.Namespace) -> int:
    started = time.time()
    out = Path(args.out)
    config = quickstart_config(args)
    print(f"quickstart: {args.n} scripted grasp-and-return demos -> {dataset_path(config, args.n)}", flush=True)
    from lcdp.eval.sweep import _run, datagen_command

    _run(datagen_command(config, args.n), out / "sweep.log")
    gap = measured_gap(dataset_path(config, args.n))
    long_context = long_context_for(gap)
    config.train.context = [SHORT_CONTEXT, long_context]
    print(f"quickstart: memory gap G = {gap} frames; policies at T_o = {SHORT_CONTEXT} (cannot see the side) and "
          f"T_o = {long_context} (can)", flush=True)
    table = run_sweep(config)
    table["seconds"] = round(time.time() - started, 1)
    (out / "results.json").write_text(json.dumps(table, indent=2))

    print("\n" + (out / "results.md").read_text())
    by_context = {c["context"]: c for c in table["cells"]}
    short, long_ = by_context.get(SHORT_CONTEXT), by_context.get(long_context)
    if short and long_:
        print("What the numbers mean:")
        print(f"  T_o = {SHORT_CONTEXT}: contextual success {format_rate(short['metrics']['contextual_success'])}"
              " -- of the trials that completed the manipulation, the share returned to the right mat; with no"
              " memory of the side this is a coin flip (0.5).")
        print(f"  T_o = {long_context}: task success {format_rate(long_['metrics']['task_success'])} -- the"
              f" context spans the {gap}-frame gap, so the policy remembers which mat the brick came from.")
    print(f"\ntable: {out / 'results.md'}   plot: {out / 'success_vs_context.png'}   "
          f"cells: {out / 'cells'}   ({table['seconds'] / 60:.1f} min)")
    print(json.dumps(table))
    return 0
