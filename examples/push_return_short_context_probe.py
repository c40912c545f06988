"""Why a short-context push-and-return policy fails: phase confusion or closed-loop imprecision?

Written for push-and-return scene version 1 (the markers on one line, every push along x), whose
numbers README keeps; it refuses demos of another scene version, where its +x test means nothing.

The README's push-and-return quickstart section cites both numbers this script prints, for the
quickstart run on noise-free demos (`lcdp quickstart --task push-return --execution-noise 0 --out
runs/qs-pr-clean`):

    python3 examples/push_return_short_context_probe.py \
        runs/qs-pr-clean/data/push-return-n48.zarr \
        runs/qs-pr-clean/cells/n48-unet_xattn-state-T4-fixed-s0/train/checkpoints/latest \
        [--trace-seed 1000000 --trace-mode left]

1. Phase probe: for every demo, the policy's window at the last frame in which the block still moves
   on its way to the center (left demos: push in, the expert stops next) and at the third moving frame
   of the push back out (right demos: the expert carries on). Prints the fraction of sampled chunks
   whose executed part moves the pusher more than 1 cm further toward +x. A policy that confused the
   two phases would score alike on both.
2. Trace (optional): one closed-loop episode, the block's pose (x, y, yaw) and the pusher every 0.5 s.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import lcdp.envs
from lcdp.datagen.dataset import Dataset
from lcdp.policy.checkpoint import load_policy

SAMPLES = 32


def phase_probe(policy, dataset: Dataset) -> dict[str, list[float]]:
    context = policy.cfg.context
    out: dict[str, list[float]] = {"push-in end (left demos)": [], "push-out start (right demos)": []}
    for i, mode in enumerate(dataset.modes()):
        ep = dataset.episode(i, ("state", "proprio"))
        block_x = ep["state"][:, 0]
        moving = np.flatnonzero(np.diff(block_x, prepend=block_x[0]) > 1e-4)
        half = len(block_x) // 2
        if mode == "left":
            key, k = "push-in end (left demos)", moving[moving < half][-1]
        else:
            key, k = "push-out start (right demos)", moving[moving > half][0] + 2
        if k + 1 < context:
            continue
        window = {name: np.repeat(ep[name][k + 1 - context:k + 1][None], SAMPLES, 0) for name in ("state", "proprio")}
        chunk = policy.predict_action(window, generator=torch.Generator().manual_seed(i))
        executed = policy.executable(chunk).numpy()
        out[key].append(float(np.mean(executed[:, -1, 0] - ep["state"][k, 3] > 0.01)))
    return out


def trace(policy, seed: int, mode: str) -> None:
    context = policy.cfg.context
    env = lcdp.envs.make("push-return", cameras=False)
    obs, info = env.reset(seed=seed, mode=mode)
    frames, chunk = [obs] * context, []
    generator = torch.Generator().manual_seed(seed)
    print("t [s]  block x, y, yaw  pusher x, y  events")
    while not info["done"]:
        if not chunk:
            window = {k: np.stack([f[k] for f in frames[-context:]]) for k in ("state", "proprio")}
            chunk = list(policy.executable(policy.predict_action(window, generator=generator)[None]).numpy()[0])
        obs, info = env.step(chunk.pop(0))
        frames.append(obs)
        if round(info["t"] * 10) % 5 == 0:
            print(f"{info['t']:5.1f}  {np.round(obs['state'], 3)}  {[e['event'] for e in info['events']]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="the quickstart's push-return dataset (zarr)")
    parser.add_argument("ckpt", help="a state-observation push-return checkpoint")
    parser.add_argument("--trace-seed", type=int, help="also trace one closed-loop trial from this seed")
    parser.add_argument("--trace-mode", default="left", choices=("left", "right"))
    args = parser.parse_args()
    policy = load_policy(args.ckpt, expect_task="push-return", expect_obs="state")
    dataset = Dataset(args.data)
    if str(dataset.attrs.get("scene_version", "1")) != "1":
        raise SystemExit(f"{args.data}: demos of push-and-return scene version {dataset.attrs['scene_version']}; "
                         "this probe is for version 1 (the markers on one line)")
    for key, fractions in phase_probe(policy, dataset).items():
        print(f"{key}: {len(fractions)} windows, fraction of chunks that push on: {np.mean(fractions):.3f}")
    if args.trace_seed is not None:
        trace(policy, args.trace_seed, args.trace_mode)


if __name__ == "__main__":
    main()
