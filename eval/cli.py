"""`lcdp eval TASK --ckpt PATH | --policy expert`, and `lcdp eval merge OUT SHARD...`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lcdp.eval.evaluate import EvalConfig, PolicySpec, evaluate, list_checkpoints, make_pool, merge
from lcdp.eval.metrics import markdown_table
from lcdp.eval.runner import DEFAULT_TRIAL_SEED


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Evaluate a checkpoint (or a training run's checkpoints, or the scripted expert) in simulation. "
        "Memory tasks run half the trials per spawn side. `lcdp eval merge OUT SHARD_DIR...` combines shards."
    )
    parser.add_argument("task", help="push-t | push-return | grasp-return, or `merge`")
    parser.add_argument("paths", nargs="*", help="with `merge`: the output folder, then the shard folders")
    parser.add_argument("--ckpt", help="a checkpoint folder, or a run folder: every checkpoint it saved")
    parser.add_argument("--policy", choices=["checkpoint", "expert"], default=None,
                        help="`expert` scores the scripted expert through the same path (default: checkpoint)")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=DEFAULT_TRIAL_SEED,
                        help=f"first trial seed (default {DEFAULT_TRIAL_SEED}, disjoint from datagen's)")
    parser.add_argument("--workers", type=int, default=1, help="simulation processes (spawned)")
    parser.add_argument("--device", default="cpu", help="torch device of the policy")
    parser.add_argument("--context", type=int, default=None, help="context length to run (variable-history checkpoints)")
    parser.add_argument("--n-action-steps", type=int, default=None, help="actions executed per replanning (default: the checkpoint's, 8)")
    parser.add_argument("--verify", type=int, default=0, help="past-token verification: sample K chunks, keep the best match")
    parser.add_argument("--videos", type=int, default=0, help="write videos of the first K trials")
    parser.add_argument("--meshcat-html", type=int, default=0, help="write Meshcat recordings of the first K trials")
    parser.add_argument("--out", default=None, help="output folder (default: runs/eval/TASK-POLICY)")
    parser.add_argument("--resume", action="store_true", help="run only the trials not yet recorded in --out")
    parser.add_argument("--shard", default="0/1", help="run the slice i/n of the trials (by trial index)")
    parser.add_argument("--time-limit", type=float, default=None,
                        help="end trials earlier than the task's limit (quick checks only; recorded in the summary)")
    parser.add_argument("--batch", type=int, default=1,
                        help="checkpoint policies: trials each worker runs side by side, sampled in one denoiser batch")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process (0: torch's default)")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    if args.task == "merge":
        if len(args.paths) < 2:
            raise ValueError("usage: lcdp eval merge OUT SHARD_DIR [SHARD_DIR ...]")
        summary = merge(args.paths[0], args.paths[1:])
        print(markdown_table(summary))
        print(json.dumps(summary))
        return 0
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    kind = args.policy or "checkpoint"
    if kind == "checkpoint" and not args.ckpt:
        raise ValueError("pass --ckpt PATH (a checkpoint or a training run), or --policy expert")
    i, _, n = args.shard.partition("/")
    try:
        shard = (int(i), int(n or 1))
    except ValueError:
        raise ValueError(f"--shard {args.shard!r}: expected i/n, e.g. 0/4") from None
    ckpts = [None] if kind == "expert" else list_checkpoints(args.ckpt)
    default_out = Path("runs/eval") / f"{args.task}-{'expert' if kind == 'expert' else Path(args.ckpt).name}"
    out = Path(args.out) if args.out else default_out
    pool = make_pool(args.workers)
    results = []
    try:
        for ckpt in ckpts:
            spec = PolicySpec(kind, str(ckpt) if ckpt else None, args.device, args.context, args.n_action_steps,
                              args.verify)
            folder = out if len(ckpts) == 1 else out / Path(ckpt).name
            config = EvalConfig(args.task, spec, str(folder), args.trials, args.seed, args.workers, args.videos,
                                args.meshcat_html, args.resume, shard, not args.quiet, args.time_limit, args.batch)
            summary = evaluate(config, pool)
            results.append(summary)
            print(markdown_table(summary))
    finally:
        pool.shutdown(cancel_futures=True)
    if len(results) == 1:
        final = results[0]
        print(f"records: {out / 'trials.jsonl'}   summary: {out / 'summary.json'}")
    else:
        best = max(results, key=lambda s: (s["metrics"]["task_success"]["rate"], s["policy"]))
        final = {"task": args.task, "checkpoints": results, "best": best["policy"], "metrics": best["metrics"],
                 "per_mode": best["per_mode"]}
        (out / "summary.json").write_text(json.dumps(final, indent=2))
        print(f"best checkpoint: {best['policy']} (task success {best['metrics']['task_success']['rate']:.3f}); "
              f"all: {out / 'summary.json'}")
    print(json.dumps(final))
    return 0
