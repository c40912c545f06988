"""`lcdp bench train`: training throughput, end-to-end image training vs frozen encoder + cached embeddings.

Both measure whole training steps (batch drawn and loaded, forward, backward, AdamW step) on the same
policy and data at the same context length (T_o = 20 by default). The end-to-end path reads and
random-crops T_o images per camera per sample and runs the ResNets; the cached path reads the
precomputed per-frame embeddings and trains only the denoiser. The one-off time to build the cache
is reported separately. Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from lcdp.eval.bench import DEFAULT_TASK


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_steps(policy, src, batch_size, context, steps, warmup, device, random_crop, seed) -> float:
    import torch

    from lcdp.policy.data import STREAM_BATCH, step_rng, to_torch

    params = [p for p in policy.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    g = torch.Generator().manual_seed(seed)
    policy.train()
    start = None
    for i in range(warmup + steps):
        if i == warmup:
            _sync(device)
            start = time.perf_counter()
        spec = src.draw(step_rng(seed, i, STREAM_BATCH), batch_size, context, random_crop)
        batch = to_torch(src.load(spec), device)
        noise = torch.randn(batch["action"].shape, generator=g).to(device)
        t = torch.randint(0, policy.cfg.num_train_timesteps, (batch_size,), generator=g).to(device)
        loss = policy.compute_loss(batch, noise, t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    _sync(device)
    return batch_size * steps / (time.perf_counter() - start)


def bench_train(task: str = DEFAULT_TASK, data: str | Path | None = None, preset: str = "tiny",
                arch: str = "unet_xattn", context: int = 20, batch_size: int = 8, steps: int = 10,
                warmup: int = 2, device: str = "auto", seed: int = 0, n_episodes: int = 4,
                episode_length: int = 60, print_table: bool = True) -> dict:
    """Samples/s of end-to-end image training vs frozen-encoder training from cached embeddings.

    data: an lcdp dataset; None builds a synthetic one (128x128 images, `n_episodes` x
    `episode_length` frames) in a temporary directory. Returns the figures printed as the JSON line.
    """
    import torch

    from lcdp.datagen.dataset import Dataset
    from lcdp.envs import get_task
    from lcdp.policy.config import PolicyConfig
    from lcdp.policy.data import WindowSource, check_dataset, load_or_build_cache, lowdim_stats
    from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
    from lcdp.policy.synthetic import make_dataset

    dev = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else ("cpu" if device == "auto" else device))
    tmp = None
    if data is None:
        tmp = tempfile.TemporaryDirectory(prefix="lcdp-bench-")
        data = make_dataset(Path(tmp.name) / "bench.zarr", n_episodes=n_episodes, length=max(episode_length, context),
                            image_size=128, task=task, proprio_dim=get_task(task).spec.dims["proprio"])
    try:
        ds = Dataset(data)
        torch.manual_seed(seed)
        policy = DiffusionPolicy(PolicyConfig(arch=arch, preset=preset, context=context, obs="image"),
                                 task_spec_from_attrs(ds.attrs))
        check_dataset(ds, policy.obs_keys() + ["action"], context, None)
        eps = list(range(ds.n_episodes))
        policy.normalizer.fit(lowdim_stats(ds, eps, policy.normalizer.keys))
        policy.to(dev)
        live = WindowSource(ds, eps, policy.obs_keys(), policy.cfg.past_horizon, policy.crop)
        e2e = _time_steps(policy, live, batch_size, context, steps, warmup, dev, True, seed)

        policy.freeze_encoder()
        t0 = time.perf_counter()
        emb, path = load_or_build_cache(policy, ds, dev, log=lambda m: None)
        cache_s = time.perf_counter() - t0
        cached_src = WindowSource(ds, eps, policy.obs_keys(), policy.cfg.past_horizon, policy.crop, image_emb=emb)
        cached = _time_steps(policy, cached_src, batch_size, context, steps, warmup, dev, False, seed)
        result = {
            "bench": "train", "task": ds.attrs.get("task"), "arch": arch, "preset": preset, "context": context,
            "batch_size": batch_size, "steps": steps, "device": str(dev),
            "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
            **policy.param_counts(),
            "end_to_end_samples_per_s": round(e2e, 3), "cached_samples_per_s": round(cached, 3),
            "speedup": round(cached / e2e, 2), "cache_build_s": round(cache_s, 3), "cache_frames": int(ds.n_frames),
        }
    finally:
        if tmp is not None:
            tmp.cleanup()
    if print_table:
        print(f"lcdp bench train: {arch} ({preset}), T_o={context}, batch {batch_size}, {steps} timed steps on {result['device_name']}")
        print(f"  {'mode':<38}{'samples/s':>12}")
        print(f"  {'end-to-end (images, ResNet trained)':<38}{e2e:>12.2f}")
        print(f"  {'frozen encoder, cached embeddings':<38}{cached:>12.2f}")
        print(f"  {'speedup (cached / end-to-end)':<38}{cached / e2e:>11.2f}x")
        print(f"  cache: {result['cache_frames']} frames encoded once in {cache_s:.2f} s")
        print(json.dumps(result))
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS
    from lcdp.policy.config import ARCHS, PRESETS

    a = parser.add_argument
    a("--task", default=DEFAULT_TASK, choices=TASKS.names(), help="the synthetic data's task (without --data)")
    a("--data", default=None, help="an lcdp dataset (default: a synthetic one, in a temporary folder)")
    a("--preset", choices=PRESETS, default="tiny")
    a("--arch", choices=ARCHS, default="unet_xattn")
    a("--context", type=int, default=20)
    a("--batch-size", type=int, default=8)
    a("--steps", type=int, default=10)
    a("--warmup", type=int, default=2)
    a("--device", default="auto")
    a("--seed", type=int, default=0)


def run(args) -> int:
    bench_train(task=args.task, data=args.data, preset=args.preset, arch=args.arch, context=args.context,
                batch_size=args.batch_size, steps=args.steps, warmup=args.warmup, device=args.device, seed=args.seed)
    return 0

