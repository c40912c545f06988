"""`lcdp quickstart`: the paper's memory result on a CPU laptop, from one command.

Scripted grasp-and-return demos (N = 24), two state-observation UNet + cross-attention policies, one
at a short context (T_o = 4) and one longer than the task's memory gap G, each evaluated on at least
100 trials (half per side); then the table of the three metrics with Wilson intervals and a plot of
success against context length. The long context is chosen from the demos' measured side gap
(the frames from the last observation that shows which mat the brick came from to the first action
that depends on it: about 65 frames). A short-context policy cannot tell the phases of the task
apart nor remember the side; the long one can.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from lcdp.eval.experiments.sweep import (DataGrid, EvalGrid, SweepConfig, TrainGrid, datagen_command,
                                         dataset_path, run_logged, run_sweep)
from lcdp.eval.metrics import format_rate
from lcdp.policy.config import MAX_CONTEXT

TASK = "grasp-return"
SHORT_CONTEXT = 4
DEFAULT_STEPS = 1600
TIME_LIMIT = 25.0
PAST = "short:16"  # past actions predicted by the long-context policy (the short one predicts all 4)


def long_context_for(gap: int) -> int:
    """A multiple of 4 that holds the whole gap and about a second more (a policy may be slower than
    the demos), at most the longest context a policy can have."""
    return min(MAX_CONTEXT, 4 * math.ceil((gap + 12) / 4))


def measured_gap(path: Path) -> int:
    """The longest side gap over the dataset's demos (frames from the last observation that shows the
    side to the first action that depends on it), recomputed from the recorded frames."""
    import lcdp.envs
    from lcdp.datagen.analytics import side_gap
    from lcdp.datagen.dataset import Dataset

    ds = Dataset(path)
    scene = lcdp.envs.make_scene(TASK, cameras=False)
    gaps = [side_gap(scene, ds.episode(i, ("proprio", "state", "action"))) for i in range(ds.n_episodes)]
    gaps = [g for g in gaps if g is not None]
    if not gaps:
        raise ValueError(f"{path} holds no demo with a side gap (did the expert return the brick?)")
    return max(gaps)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/quickstart")
    parser.add_argument("--trials", type=int, default=100, help="trials per policy (half per side); 200: the full protocol")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps per policy")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT,
                        help="seconds per trial (the scripted demos take 13-16 s)")
    parser.add_argument("--workers", type=int, default=2, help="processes per stage (the two policies train side by side)")
    parser.add_argument("--n", type=int, default=24, help="scripted demos")


def quickstart_config(args: argparse.Namespace) -> SweepConfig:
    """The built-in sweep: both cells train at once (one core each), then evaluate with batched trials."""
    return SweepConfig(
        task=TASK,
        out=str(args.out),
        data=DataGrid(n=[args.n], seed=0, images=False, workers=args.workers),
        train=TrainGrid(arch=["unet_xattn"], obs=["state"], context=[SHORT_CONTEXT], history=["fixed"], seeds=[0],
                        policy={"preset": "tiny", "past": PAST, "prediction_type": "sample"},
                        train={"steps": args.steps, "batch_size": args.batch_size, "lr": 1e-3,
                               "warmup_steps": min(100, args.steps // 5), "val_every": max(1, args.steps // 2),
                               "action_val_windows": 8},
                        threads=1),
        eval=EvalGrid(trials=args.trials, workers=args.workers, checkpoints="latest", time_limit=args.time_limit,
                      batch=max(1, math.ceil(args.trials / (2 * args.workers)))),
        jobs=2,
    )


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, got {args.workers}")
    started = time.time()
    out = Path(args.out)
    config = quickstart_config(args)
    print(f"quickstart: {args.n} scripted grasp-and-return demos -> {dataset_path(config, args.n)}", flush=True)
    run_logged(datagen_command(config, args.n), out / "sweep.log")
    gap = measured_gap(dataset_path(config, args.n))
    long_context = long_context_for(gap)
    config.train.context = [SHORT_CONTEXT, long_context]
    print(f"quickstart: side gap G = {gap} frames (last frame that shows the side -> first action that depends on "
          f"it); policies at T_o = {SHORT_CONTEXT} (cannot see the side) and T_o = {long_context} (can); "
          f"about 19 minutes on two cores", flush=True)
    table = run_sweep(config)
    table["seconds"] = round(time.time() - started, 1)
    (out / "results.json").write_text(json.dumps(table, indent=2))

    print("\n" + (out / "results.md").read_text())
    by_context = {c["context"]: c for c in table["cells"]}
    short, long_ = by_context.get(SHORT_CONTEXT), by_context.get(long_context)
    if short and long_:
        for line in explain(short["metrics"], long_["metrics"], long_context, gap):
            print(line)
    print(f"\ntable: {out / 'results.md'}   plot: {out / 'success_vs_context.png'}   "
          f"cells: {out / 'cells'}   ({table['seconds'] / 60:.1f} min)")
    print(json.dumps(table))
    return 0


def reproduced(short: dict, long_: dict) -> tuple[bool, bool]:
    """The two checks of the paper's finding: (short policy's contextual success interval reaches 0.5
    or lies below it, or is undefined; long policy's task success >= 0.8 with its interval above the
    short one's)."""
    ctx = short["contextual_success"]
    memoryless = ctx["n"] == 0 or ctx["ci95"][0] <= 0.5
    lt, st = long_["task_success"], short["task_success"]
    remembers = lt["rate"] >= 0.8 and lt["ci95"][0] > st["ci95"][1]
    return memoryless, remembers


def explain(short: dict, long_: dict, long_context: int, gap: int) -> list[str]:
    memoryless, remembers = reproduced(short, long_)
    lines = ["What the numbers mean:",
             f"  T_o = {SHORT_CONTEXT}: manipulation completion {format_rate(short['manipulation_completion'])}, "
             f"contextual success {format_rate(short['contextual_success'])}.",
             "    Four frames cannot tell the first pick from the second or say whether the brick has been to the",
             "    center yet, so the policy switches between subroutines and rarely completes the manipulation;",
             "    of the trials it does complete, the share returned to the right mat is a coin flip at best.",
             f"  T_o = {long_context}: task success {format_rate(long_['task_success'])}, contextual success "
             f"{format_rate(long_['contextual_success'])}.",
             f"    The context spans the {gap}-frame side gap, so the policy can see which mat the brick came from;",
             "    what it still gets wrong is mostly manipulation (missed first picks), not the side."]
    lines.append(f"  short context memoryless (contextual success interval reaches 0.5 or is undefined): "
                 f"{'yes' if memoryless else 'NO'}")
    lines.append(f"  long context remembers (task success >= 0.8, interval above the short one's): "
                 f"{'yes' if remembers else 'NO'}")
    if not remembers:
        lines.append("    (not at this training length on this budget; see README, 'What you should see')")
    return lines
