"""`lcdp bench ...`: speed benchmarks. Each prints a table and, last, one JSON line with its figures.

    lcdp bench sim TASK      simulation real-time factor with and without the two cameras
    lcdp bench train ...     training samples/s: end-to-end images vs cached frozen embeddings
    lcdp bench policy ...    policy step time: embedding ring buffer vs re-encoding the window
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", required=True)
    sim = sub.add_parser("sim", help="simulation speed as a real-time factor")
    sim.add_argument("task", choices=["push-t", "push-return", "grasp-return"])
    sim.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    sim.add_argument("--cores", type=int, default=1, help="CPU cores to pin the process to (0: no pinning)")
    for name, module in (("train", "lcdp.policy.bench"), ("policy", "lcdp.eval.bench_policy")):
        try:
            mod = __import__(module, fromlist=["add_arguments"])
        except ImportError:
            continue
        mod.add_arguments(sub.add_parser(name, help=mod.__doc__.strip().splitlines()[0]))


def run(args: argparse.Namespace) -> int:
    if args.bench == "sim":
        return bench_sim(args.task, seconds=args.seconds, cores=args.cores)
    module = {"train": "lcdp.policy.bench", "policy": "lcdp.eval.bench_policy"}[args.bench]
    return __import__(module, fromlist=["run"]).run(args)


def pin_to_cores(cores: int) -> list[int]:
    """Restrict this process (and the renderer's threads, started later) to `cores` CPUs."""
    if cores <= 0:
        return sorted(os.sched_getaffinity(0))
    chosen = sorted(os.sched_getaffinity(0))[:cores]
    os.sched_setaffinity(0, chosen)
    os.environ["LP_NUM_THREADS"] = str(cores)  # llvmpipe (EGL on the CPU) threads
    os.environ["OMP_NUM_THREADS"] = str(cores)
    return chosen


class _Sweep:
    """A controller for tasks without an expert: sweeps the pusher along a slow ellipse."""

    def reset(self, ic, rng):
        self.t = 0

    def act(self, obs):
        self.t += 1
        phase = 0.02 * self.t
        return np.array([0.2 * np.cos(phase), 0.12 * np.sin(phase) - 0.05])


def _controller(task: str, scene):
    if task == "push-t":
        return _Sweep()
    from lcdp.datagen.generate import make_expert

    return make_expert(task, scene)


def _measure(task: str, cameras: bool, seconds: float) -> dict:
    import lcdp.envs

    env = lcdp.envs.make(task, cameras=cameras)
    controller = _controller(task, env.scene)
    sim_time = wall = 0.0
    seed = 0
    renders = 0
    while sim_time < seconds:
        obs, info = env.reset(seed=seed, mode=env.spec.modes[seed % len(env.spec.modes)])
        controller.reset(env.initial_condition, np.random.default_rng([seed, 1]))
        start = time.perf_counter()
        t0 = env.time
        while not info["done"] and sim_time + (env.time - t0) < seconds:
            obs, info = env.step(controller.act(obs))
            renders += 2 if cameras else 0
        wall += time.perf_counter() - start
        sim_time += env.time - t0
        seed += 1
    return {"cameras": cameras, "sim_seconds": round(sim_time, 2), "wall_seconds": round(wall, 3),
            "real_time_factor": round(sim_time / wall, 2), "images_rendered": renders}


def bench_sim(task: str, *, seconds: float = 10.0, cores: int = 1) -> int:
    used = pin_to_cores(cores)
    rows = [_measure(task, cameras, seconds) for cameras in (False, True)]
    print(f"lcdp bench sim {task}: {seconds:g} s simulated, pinned to cores {used}")
    print(f"{'cameras':<10}{'sim s':>8}{'wall s':>9}{'real-time factor':>19}")
    for r in rows:
        label = "2 x 128px" if r["cameras"] else "off"
        print(f"{label:<10}{r['sim_seconds']:>8.1f}{r['wall_seconds']:>9.2f}{r['real_time_factor']:>18.1f}x")
    print(json.dumps({"bench": "sim", "task": task, "cores": len(used),
                      "real_time_factor": {"no_cameras": rows[0]["real_time_factor"],
                                           "cameras": rows[1]["real_time_factor"]},
                      "runs": rows}))
    return 0
