"""Scripted demonstrations into a dataset: balanced modes, success-checked, resumable, parallel.

Seed k (counting from the start seed) is always tried in mode `modes[k % len(modes)]`, and results
are taken in seed order, so the dataset does not depend on the number of workers. A demo that the
task monitor does not score as a task success is dropped and counted; the next seed of that mode
takes its place. Appending to an existing dataset continues after its largest seed.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections import Counter
from dataclasses import asdict
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lcdp.datagen.dataset import MAX_SEED, Dataset, DatasetWriter, read_only
from lcdp.datagen.analytics import episode_analytics, summarize
from lcdp.datagen.rollout import Episode, ExecutionNoise, dataset_keys, run_episode

_worker_state: dict = {}


def make_expert(task: str, scene):
    """The task's scripted expert for `scene` (the registry names it)."""
    import lcdp.envs

    return lcdp.envs.get_task(task).make_expert(scene)


def _init_worker(task_def, images: bool, noise: ExecutionNoise | None = None) -> None:
    """Build this process's env and expert. The worker gets the TaskDef itself, not its name: a task
    registered at run time in the parent (`TASKS.register`) is not in a fresh process's registry."""
    from lcdp.lifetime import die_with_parent

    die_with_parent()  # a killed `lcdp datagen` leaves no worker behind
    env = task_def.make_env(cameras=images)
    _worker_state.update(task=task_def, env=env, expert=task_def.make_expert(env.scene), noise=noise)


def run_expert_episode(seed: int, mode: str) -> Episode:
    """One expert demo in this process's env (see `_init_worker`)."""
    env, expert = _worker_state["env"], _worker_state["expert"]
    noise = _worker_state.get("noise")
    episode = run_episode(env, expert, seed=seed, mode=mode, controller_rng=np.random.default_rng([seed, 1]),
                          noise=noise)
    if noise is not None:
        episode.info["execution_noise"] = asdict(noise)
    if episode.task_success:
        episode.info.update(episode_analytics(_worker_state["task"], env.scene, episode.frames))
    return episode


def check_out(out: str | Path, images: bool) -> None:
    """Refuse an `--out` that cannot take this run's episodes, before anything is simulated or created:
    a file, a folder that is not writable, or a dataset with (or without) images when this run has none
    (or has them)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; a dataset is a folder: choose another --out")
    if out.is_dir() and (out / ".zgroup").exists():
        ds = Dataset(out)
        has_images = ds.attrs.get("images", "overhead_image" in ds.keys if ds.n_episodes else images)
        if bool(has_images) != images:
            raise ValueError(f"--out {out} holds a dataset {'with' if has_images else 'without'} camera images; "
                             + ("drop --no-images to append to it" if has_images else "pass --no-images to append "
                                "to it (it was made with --no-images)") + ", or choose another --out")
    folder = out if out.exists() else next(p for p in out.absolute().parents if p.exists())
    if read_only(folder) or any(read_only(d) for d in (out / "data", out / "meta") if d.is_dir()):
        where = "" if folder == out else f" (its folder {folder} is read-only)"
        raise ValueError(f"--out {out} is not writable{where}: choose a writable --out")


def check_noise(out: str | Path, noise: ExecutionNoise | None) -> None:
    """Refuse to append demos to a scripted dataset recorded with another execution noise."""
    out = Path(out)
    if not (out / ".zgroup").exists():
        return
    existing = Dataset(out)
    if not existing.n_episodes or existing.episode_meta(0).source != "scripted":
        return
    stored = existing.episode_meta(0).info.get("execution_noise")
    asked = None if noise is None else asdict(noise)
    if stored != asked:
        def say(e):
            return "no execution noise" if e is None else f"execution noise std {e['std']} m, tau {e['tau']} s"
        raise ValueError(f"--out {out} holds demos recorded with {say(stored)}; this run asks for {say(asked)}: "
                         "choose another --out (one dataset, one noise)")


def generate(task, n: int, out: str | Path, *, seed: int = 0, workers: int = 1, images: bool = True,
             progress: bool = True, execution_noise: float = 0.0, noise_tau: float = 0.5) -> dict:
    """Fill the dataset at `out` up to `n` successful demos (n / modes per mode); returns a summary.

    `task` is a registered task's name (or a `TaskDef`); it needs a scripted expert. With
    `execution_noise` > 0 (m), the expert's commanded position is executed perturbed (`ExecutionNoise`)
    and recorded unperturbed."""
    import lcdp.envs

    for flag, value, least in (("--n", n, 1), ("--seed", seed, 0), ("--workers", workers, 1)):
        if not isinstance(value, int) or value < least:
            raise ValueError(f"{flag} must be an integer >= {least}, got {value!r}")
    if seed > MAX_SEED:
        raise ValueError(f"--seed must be at most {MAX_SEED} (seeds are stored as 64-bit integers), got {seed}")
    task_def = task if isinstance(task, lcdp.envs.TaskDef) else lcdp.envs.get_task(task)
    if not task_def.has_expert:
        raise ValueError(f"task {task_def.name!r} has no scripted expert (tasks with one: "
                         f"{', '.join(lcdp.envs.TASKS.names(lambda t: t.has_expert))})")
    noise = (ExecutionNoise(float(execution_noise), lcdp.envs.POSITION_DIMS[task_def.robot], float(noise_tau))
             if execution_noise else None)
    check_out(out, images)
    check_noise(out, noise)
    spec = task_def.spec
    modes = list(spec.modes)
    meta = spec.to_meta()
    meta["images"] = images
    with DatasetWriter(out, meta) as writer:
        return _fill(task_def, writer, out, n, modes, seed, workers, images, noise, progress)


def _fill(task_def, writer: DatasetWriter, out, n: int, modes: list[str], seed: int, workers: int, images: bool,
          noise: ExecutionNoise | None, progress: bool) -> dict:
    """`generate`'s work once the dataset's lock is held."""
    existing = Dataset(out)
    have = Counter(existing.modes())
    wanted = {m: n // len(modes) + (1 if i < n % len(modes) else 0) for i, m in enumerate(modes)}
    need = {m: max(0, wanted[m] - have[m]) for m in modes}
    first_seed = max(seed, int(existing.seeds().max()) + 1 if existing.n_episodes else seed)
    started = time.time()
    tally = _Tally()
    bar = tqdm(total=sum(need.values()), desc=f"datagen {task_def.name}", unit="demo", disable=not progress)
    ctx = mp.get_context("spawn")  # a worker forked after rendering can hang
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(task_def, images, noise)) as pool:
        schedule = _SeedSchedule(pool, modes, need, seed, first_seed, 2 * workers)
        try:
            _keep_successes(schedule, writer, out, need, tally, bar)
        except BaseException:
            schedule.cancel()
            raise
        finally:
            bar.close()
    return _summary(task_def.name, out, modes, tally, noise, started)


class _SeedSchedule:
    """Seeds handed to the pool in order, seed k in mode `modes[k % len(modes)]` (k from the start seed),
    no more in flight per mode than that mode still needs (`need`, which the caller lowers as it keeps
    demos); `finished()` yields the episodes in seed order."""

    def __init__(self, pool, modes: list[str], need: dict[str, int], seed: int, first_seed: int, depth: int):
        self.pool, self.modes, self.need, self.seed, self.depth = pool, modes, need, seed, depth
        self.next_seed = first_seed
        self.in_flight: dict[int, object] = {}
        self.planned = Counter()  # successes still possible from seeds in flight, per mode

    def _submit_more(self) -> None:
        need, planned = self.need, self.planned
        while len(self.in_flight) < self.depth and any(need[m] - planned[m] > 0 for m in self.modes):
            mode = self.modes[(self.next_seed - self.seed) % len(self.modes)]
            if need[mode] - planned[mode] > 0:
                self.in_flight[self.next_seed] = self.pool.submit(run_expert_episode, self.next_seed, mode)
                planned[mode] += 1
            self.next_seed += 1

    def finished(self):
        self._submit_more()
        while self.in_flight:
            episode: Episode = self.in_flight.pop(min(self.in_flight)).result()
            self.planned[episode.mode] -= 1
            yield episode
            self._submit_more()

    def cancel(self) -> None:
        for future in self.in_flight.values():
            future.cancel()


class _Tally:
    """What the expert's episodes came to: attempts and kept demos per mode, failures, and the kept
    demos' figures (memory gaps, contact offsets, clipped actions)."""

    def __init__(self):
        self.attempts: Counter = Counter()
        self.successes: Counter = Counter()
        self.failures: list[dict] = []
        self.gaps: list[int] = []
        self.side_gaps: list[int] = []
        self.contact_offsets: list[float] = []
        self.clipped: list[int] = []  # per kept demo: actions clipped, projected or clamped by diff IK (Env info)

    def kept(self, episode: Episode) -> None:
        self.successes[episode.mode] += 1
        if "memory_gap" in episode.info:
            self.gaps.append(episode.info["memory_gap"])
        if "memory_gap_side" in episode.info:
            self.side_gaps.append(episode.info["memory_gap_side"])
        self.clipped.append(int(episode.outcome.get("clipped_actions", 0)))
        if "contact_offset" in episode.info:
            self.contact_offsets.append(1000.0 * episode.info["contact_offset"])  # m -> mm

    def failed(self, episode: Episode) -> None:
        self.failures.append({"seed": episode.seed, "mode": episode.mode, "reason": episode.outcome["failure_reason"]})


def _keep_successes(schedule: _SeedSchedule, writer: DatasetWriter, out, need: dict[str, int], tally: _Tally,
                    bar) -> None:
    """Write each task success a mode still needs; count the rest."""
    try:
        for episode in schedule.finished():
            mode = episode.mode
            tally.attempts[mode] += 1
            if episode.task_success and need[mode] > 0:
                need[mode] -= 1
                tally.kept(episode)
                writer.add_episode(
                    dataset_keys(episode), mode=mode, seed=episode.seed, source="scripted",
                    task_success=True, manipulation_completion=episode.outcome["manipulation_completion"],
                    info={"initial_condition": episode.initial_condition, **episode.outcome, **episode.info},
                )
                bar.update(1)
            elif not episode.task_success:
                tally.failed(episode)
                bar.set_postfix(failed=len(tally.failures))
    except BrokenProcessPool:
        raise ValueError(f"a datagen worker process died (killed, or out of memory); the "
                         f"{writer.n_episodes} demos in {out} are kept: rerun the same command to "
                         "continue") from None


def _summary(task: str, out, modes: list[str], tally: _Tally, noise: ExecutionNoise | None, started: float) -> dict:
    ds = Dataset(out)
    successes, attempts, offsets, clipped = tally.successes, tally.attempts, tally.contact_offsets, tally.clipped
    tried = sum(attempts.values())
    return {
        "task": task,
        "out": str(out),
        "episodes": ds.n_episodes,
        "episodes_per_mode": dict(Counter(ds.modes())),
        "written_now": sum(successes.values()),
        "expert_success": {m: {"k": successes[m], "n": attempts[m]} for m in modes},
        "expert_success_rate": (sum(successes.values()) / tried) if tried else None,
        "failures": tally.failures,
        "frames": ds.n_frames,
        "bytes_on_disk": ds.nbytes_on_disk(),
        "memory_gap": summarize(tally.gaps) if tally.gaps else None,
        "memory_gap_side": summarize(tally.side_gaps) if tally.side_gaps else None,
        "contact_offset_mm": ({"mean": float(np.mean(offsets)), "median": float(np.median(offsets)),
                               "n": len(offsets)} if offsets else None),
        "clipped_actions": ({"mean": float(np.mean(clipped)), "max": int(np.max(clipped)), "n": len(clipped)}
                            if clipped else None),
        "execution_noise": None if noise is None else asdict(noise),
        "seconds": round(time.time() - started, 1),
    }


def print_summary(summary: dict) -> None:
    print(f"\n{summary['task']}: {summary['episodes']} episodes in {summary['out']} "
          f"({summary['written_now']} written now, {summary['seconds']} s)")
    for mode, count in summary["episodes_per_mode"].items():
        s = summary["expert_success"].get(mode, {"k": 0, "n": 0})
        rate = f"{s['k'] / s['n']:.1%}" if s["n"] else "n/a"
        print(f"  mode {mode:<8} {count:>5} episodes   expert success this run {s['k']}/{s['n']} ({rate})")
    for failure in summary["failures"][:10]:
        print(f"  failed: seed {failure['seed']} ({failure['mode']}): {failure['reason']}")
    if summary.get("execution_noise"):
        e = summary["execution_noise"]
        print(f"  execution noise (DART): std {1000 * e['std']:.1f} mm, correlation time {e['tau']} s on the "
              f"commanded position; actions recorded unperturbed")
    print(f"  frames {summary['frames']}, on disk {summary['bytes_on_disk'] / 1e6:.1f} MB")
    if summary["memory_gap"]:
        g = summary["memory_gap"]
        print(f"  memory gap G (frames): min {g['min']}, mean {g['mean']:.1f}, max {g['max']} over {g['n']} demos")
    if summary.get("memory_gap_side"):
        g = summary["memory_gap_side"]
        print(f"  side gap (last frame showing the side -> first action that depends on it): min {g['min']}, "
              f"mean {g['mean']:.1f}, max {g['max']} frames")
    if summary.get("contact_offset_mm"):
        c = summary["contact_offset_mm"]
        print(f"  finger contact offset from the brick center: mean {c['mean']:.2f} mm, median {c['median']:.2f} mm")
    if summary.get("clipped_actions"):
        c = summary["clipped_actions"]
        print(f"  clipped actions (workspace, rotation projection, diff IK clamps): mean {c['mean']:.2f} per demo, "
              f"max {c['max']}")
    print(json.dumps(summary))
