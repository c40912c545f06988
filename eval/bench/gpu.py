"""`lcdp bench gpu`: the paper-preset checks for a CUDA machine: image training throughput and replan latency.

1. Training throughput (samples/s) of the paper-preset UNet + cross-attention image policy, end to end
   (images loaded, random crops, both ResNet-18s trained) and with the frozen encoder's cached
   embeddings, at each `--train-contexts` T_o (batch 64 by default; a context whose batch does not
   fit in GPU memory is reported as `oom`), on synthetic 128x128 data (`lcdp bench train`'s).
2. Replan latency at T_o = 92 with DDIM 10 steps: what `DiffusionPolicySystem` spends per replanning
   (encode the window's 8 new frames in one batch, denoise the 92 embeddings) and, beside it,
   re-encoding the whole window (`lcdp bench policy`'s measurement on CUDA). The goal: < 100 ms.

Prints the table and, last, one JSON line. Without CUDA it exits 2 and says so.
"""

from __future__ import annotations

import argparse
import json
import sys

from lcdp.eval.bench import DEFAULT_TASK

GOAL_MS = 100.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS

    a = parser.add_argument
    a("--task", default=DEFAULT_TASK, choices=TASKS.names(), help="whose dims and cameras")
    a("--train-contexts", default="2,16", help="comma-separated T_o values for the training throughput")
    a("--batch-size", type=int, default=64)
    a("--steps", type=int, default=10, help="timed training steps (after --warmup)")
    a("--warmup", type=int, default=3)
    a("--replan-context", type=int, default=92)
    a("--repeats", type=int, default=10, help="timed replannings (the best counts, after one warm-up)")
    a("--device", default="cuda")


def _train_row(args, context: int) -> dict:
    import torch

    from lcdp.eval.bench.train import bench_train

    try:
        r = bench_train(task=args.task, preset="paper", arch="unet_xattn", context=context, batch_size=args.batch_size,
                        steps=args.steps, warmup=args.warmup, device=args.device, episode_length=max(60, context + 8),
                        print_table=False)
    except torch.cuda.OutOfMemoryError:
        torch.cuda.empty_cache()
        return {"context": context, "batch_size": args.batch_size, "oom": True}
    return {"context": context, "batch_size": args.batch_size, "end_to_end_samples_per_s": r["end_to_end_samples_per_s"],
            "cached_samples_per_s": r["cached_samples_per_s"], "total_params": r["total_params"]}


def run(args: argparse.Namespace) -> int:
    import torch

    if not torch.cuda.is_available():
        print("lcdp bench gpu: error: no CUDA device here (torch.cuda.is_available() is False, torch "
              f"{torch.__version__}); run it on a machine with an NVIDIA GPU and a CUDA build of torch",
              file=sys.stderr)
        return 2
    from lcdp.eval.bench.policy import measure

    name = torch.cuda.get_device_name(torch.device(args.device))
    torch.backends.cudnn.benchmark = True
    train = []
    for context in (int(c) for c in args.train_contexts.split(",")):
        train.append(_train_row(args, context))
        print(f"training T_o={context}: {train[-1]}", flush=True)
    replan = measure("paper", "unet_xattn", args.task, args.replan_context, 8, args.repeats, args.device)
    ring_ms = 1e3 * replan["ring"]["per_replan_s"]
    print(f"\nlcdp bench gpu: paper preset, unet_xattn, on {name}")
    print(f"  {'training T_o':>12} {'batch':>6} {'end-to-end samples/s':>21} {'cached samples/s':>17}")
    for r in train:
        if r.get("oom"):
            print(f"  {r['context']:>12} {r['batch_size']:>6} {'out of memory':>21} {'':>17}")
        else:
            print(f"  {r['context']:>12} {r['batch_size']:>6} {r['end_to_end_samples_per_s']:>21.1f} "
                  f"{r['cached_samples_per_s']:>17.1f}")
    print(f"  replan at T_o={args.replan_context}, DDIM 10 steps: ring {ring_ms:.1f} ms "
          f"(encode {replan['ring']['frames_encoded']} frames {1e3 * replan['ring']['encoder_s_per_replan']:.1f} ms, "
          f"denoise {1e3 * replan['denoise_s']:.1f} ms); re-encoding the window "
          f"{1e3 * replan['reencode']['per_replan_s']:.1f} ms; goal < {GOAL_MS:.0f} ms: "
          f"{'met' if ring_ms < GOAL_MS else 'MISSED'}")
    print(json.dumps({"bench": "gpu", "device_name": name, "torch": torch.__version__, "train": train,
                      "replan": {"context": args.replan_context, "ring_ms": round(ring_ms, 2),
                                 "reencode_ms": round(1e3 * replan["reencode"]["per_replan_s"], 2),
                                 "denoise_ms": round(1e3 * replan["denoise_s"], 2),
                                 "goal_ms": GOAL_MS, "goal_met": ring_ms < GOAL_MS}}))
    return 0
