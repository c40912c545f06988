"""`lcdp bench sim TASK`: simulation speed as a real-time factor, with and without the two cameras.

The task's scripted expert drives the scene (a slow sweep of the pusher for a planar task without
one), episode after episode, for `--seconds` simulated seconds per measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _benchable(task) -> bool:
    from lcdp.envs import PUSHER

    return task.has_expert or task.robot == PUSHER


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS

    parser.add_argument("task", choices=TASKS.names(where=_benchable))
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    parser.add_argument("--cores", type=int, default=1, help="CPU cores to pin the process to (0: no pinning)")


def run(args: argparse.Namespace) -> int:
    return bench_sim(args.task, seconds=args.seconds, cores=args.cores)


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
    """A controller for planar tasks without an expert: sweeps the pusher along a slow ellipse."""

    def reset(self, ic, rng):
        self.t = 0

    def act(self, obs):
        self.t += 1
        phase = 0.02 * self.t
        return np.array([0.2 * np.cos(phase), 0.12 * np.sin(phase) - 0.05])


def _measure(task: str, cameras: bool, seconds: float) -> dict:
    from lcdp.envs import get_task

    task_def = get_task(task)
    env = task_def.make_env(cameras=cameras)
    controller = task_def.make_expert(env.scene) if task_def.has_expert else _Sweep()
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
