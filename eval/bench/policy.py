"""`lcdp bench policy`: policy step time, embedding ring buffer vs re-encoding the window.

Time per control step and per replanning, for each context length T_o, both strategies measured on
the same policy object, side by side:

ring        what DiffusionPolicySystem does: at each replanning (every n steps) it encodes the frames
            of the window that are not yet in its ring, min(T_o, n) once an episode is under way, in
            one batched call, then denoises the ring's last T_o embeddings;
re-encode   what diffusion_policy and LeRobot do: encode all T_o frames of the window in one batch at
            every replanning, then the same denoising.

Where min(T_o, n) = T_o the two encode the same frames in the same call, so that call is timed once
and counts for both.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from lcdp.eval.bench import DEFAULT_TASK


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS
    from lcdp.policy.config import ARCHS, PRESETS

    parser.add_argument("--preset", choices=PRESETS, default="paper")
    parser.add_argument("--arch", choices=ARCHS, default="unet_xattn")
    parser.add_argument("--task", default=DEFAULT_TASK, choices=TASKS.names(), help="whose dims and cameras")
    parser.add_argument("--contexts", default="2,16,48,92", help="comma-separated T_o values")
    parser.add_argument("--n-action-steps", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2, help="timed repetitions (after one warm-up)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (0: torch's default; on a shared 2-core machine more than 1 can be far slower)")


def _timed(fn, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def measure(preset: str, arch: str, task: str, context: int, n_action_steps: int, repeats: int, device: str) -> dict:
    import torch

    from lcdp.envs import get_task
    from lcdp.policy.config import PolicyConfig
    from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
    from lcdp.policy.system import frames_per_replan

    task_meta = task_spec_from_attrs(get_task(task).spec.to_meta())  # what a dataset of the task would give
    config = PolicyConfig(arch=arch, preset=preset, context=context, n_action_steps=n_action_steps)
    policy = DiffusionPolicy(config, task_meta).to(device).eval()
    rng = np.random.default_rng(0)
    frames = {k: rng.integers(0, 256, (context, *policy.schema[k].shape), dtype=np.uint8) for k in policy.schema.rgb_keys}
    frames["proprio"] = rng.normal(size=(context, policy.proprio_dim)).astype(np.float32)
    new = frames_per_replan(context, n_action_steps)
    newest = {k: v[-new:] for k, v in frames.items()}
    generator = torch.Generator().manual_seed(0)
    sync = torch.cuda.synchronize if str(device).startswith("cuda") else (lambda: None)

    def encode_new():
        policy.encode_frame(newest)
        sync()

    def encode_window():
        policy.encode_frame(frames)
        sync()

    embeddings = policy.encode_frame(frames)

    def denoise():
        policy.predict_from_embeddings(embeddings, generator=generator)
        sync()

    t_window = _timed(encode_window, repeats)
    t_new = t_window if new == context else _timed(encode_new, repeats)
    t_denoise = _timed(denoise, repeats)
    n = n_action_steps
    ring_replan, reencode_replan = t_new + t_denoise, t_window + t_denoise
    return {
        "context": context, "params": policy.param_counts()["total_params"], "denoise_s": t_denoise,
        "ring": {"frames_encoded": new, "encoder_s_per_replan": t_new, "per_replan_s": ring_replan,
                 "per_step_s": ring_replan / n},
        "reencode": {"frames_encoded": context, "encoder_s_per_replan": t_window, "per_replan_s": reencode_replan,
                     "per_step_s": reencode_replan / n},
        "encoder_time_ratio": t_window / t_new, "encoder_work_ratio": context / new,
        "wall_time_ratio": reencode_replan / ring_replan,
    }


def run(args: argparse.Namespace) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    contexts = [int(c) for c in args.contexts.split(",")]
    rows = []
    for context in contexts:
        rows.append(measure(args.preset, args.arch, args.task, context, args.n_action_steps, args.repeats, args.device))
        r = rows[-1]
        print(f"T_o={context}: encode {r['ring']['frames_encoded']} new frames {r['ring']['encoder_s_per_replan']:.3f} s, "
              f"the window {r['reencode']['encoder_s_per_replan']:.3f} s, denoise {r['denoise_s']:.3f} s", flush=True)
    print(f"\nlcdp bench policy: {args.preset} {args.arch} on {args.device}, {args.n_action_steps} actions per replanning")
    print(f"{'T_o':>4} {'ring: frames':>13} {'enc s':>7} {'replan s':>9} {'step ms':>8} | {'re-encode: enc s':>17} "
          f"{'replan s':>9} {'step ms':>8} | {'encoder x':>9} {'wall x':>7}")
    for r in rows:
        ring, re = r["ring"], r["reencode"]
        print(f"{r['context']:>4} {ring['frames_encoded']:>13} {ring['encoder_s_per_replan']:>7.3f} "
              f"{ring['per_replan_s']:>9.3f} {ring['per_step_s'] * 1e3:>8.1f} | {re['encoder_s_per_replan']:>17.3f} "
              f"{re['per_replan_s']:>9.3f} {re['per_step_s'] * 1e3:>8.1f} | {r['encoder_time_ratio']:>9.2f} "
              f"{r['wall_time_ratio']:>7.2f}")
    first, last = rows[0], rows[-1]
    print(f"ring-buffer step time grows {last['ring']['per_step_s'] / first['ring']['per_step_s']:.2f}x from "
          f"T_o={first['context']} to T_o={last['context']}")
    never_slower = all(r["ring"]["encoder_s_per_replan"] <= r["reencode"]["encoder_s_per_replan"] for r in rows)
    print(f"ring encoder time <= re-encoding's at every T_o: {'yes' if never_slower else 'NO'}; at T_o={last['context']} "
          f"re-encoding spends {last['encoder_time_ratio']:.1f}x the ring's encoder time")
    print(json.dumps({"bench": "policy", "preset": args.preset, "arch": args.arch, "device": args.device,
                      "n_action_steps": args.n_action_steps, "ring_never_slower": never_slower, "rows": rows}))
    return 0
