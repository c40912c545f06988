"""Where trials run: a pool of spawned worker processes (or this process), each keeping its closed loops.

Building a closed loop (scene, policy, simulator) costs far more than a trial, so every process caches
its loops per (task, policy, cameras) and reuses them for the trials it is given. `run_trial` runs one
trial (with its video or Meshcat recording when asked); `run_trials_lockstep` runs a batch side by
side on one policy (see `runner.run_lockstep`). Both are module-level functions, so a spawned
process can import and run them.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from lcdp.eval.config import PolicySpec
from lcdp.eval.policy_systems import make_policy_factory
from lcdp.eval.runner import ClosedLoop, Trial, run_lockstep

_loops: dict = {}  # (task, spec, cameras, meshcat) -> ClosedLoop, for trials run one at a time
_lockstep_loops: dict = {}  # (task, spec, cameras) -> (policy factory, [ClosedLoop, ...])


def _loop_for(task: str, spec: PolicySpec, cameras: bool, meshcat: bool = False) -> ClosedLoop:
    key = (task, spec, cameras, meshcat)
    if key not in _loops:
        if len(_loops) > 4:
            _loops.clear()
        viewer = None
        if meshcat:
            from pydrake.geometry import Meshcat, MeshcatParams

            viewer = Meshcat(MeshcatParams(host="localhost"))
        _loops[key] = ClosedLoop(task, make_policy_factory(spec, task), cameras=cameras, meshcat=viewer)
    return _loops[key]


def _record_meshcat(task: str, spec: PolicySpec, trial: Trial, cameras: bool, out: str,
                    time_limit: float | None) -> str:
    """Run the trial again on a loop with a Meshcat viewer and save the recording as static HTML."""
    loop = _loop_for(task, spec, cameras, meshcat=True)
    loop.meshcat.StartRecording(frames_per_second=10.0)
    loop.run(trial, time_limit=time_limit)
    loop.meshcat.StopRecording()
    loop.meshcat.PublishRecording()
    path = Path(out) / "meshcat" / f"trial_{trial.index:04d}.html"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(loop.meshcat.StaticHtml())
    loop.meshcat.DeleteRecording()
    return str(path)


def run_trial(task: str, spec: PolicySpec, trial: Trial, cameras: bool, out: str, video: bool,
              meshcat_html: bool, time_limit: float | None = None, log_steps: bool = False) -> dict:
    """One trial's record; `video` / `meshcat_html` also write its GIF / Meshcat recording under `out`;
    `log_steps`: the record carries its per-step log (`_steps`)."""
    loop = _loop_for(task, spec, cameras or video)
    record = loop.run(trial, record_frames=video, time_limit=time_limit, log_steps=log_steps)
    frames = record.pop("_frames", None)
    if video and frames:
        from lcdp.eval.videos import write_trial_video

        record["video"] = str(write_trial_video(Path(out) / "videos", trial, record, frames))
    if meshcat_html:
        record["meshcat_html"] = _record_meshcat(task, spec, trial, cameras, out, time_limit)
    record["policy"] = spec.name
    return record


def run_trials_lockstep(task: str, spec: PolicySpec, trials: list[Trial], cameras: bool,
                        time_limit: float | None = None, log_steps: bool = False) -> list[dict]:
    """Trials side by side on len(trials) closed loops of one policy; records in trial order."""
    key = (task, spec, cameras)
    if key not in _lockstep_loops:
        _lockstep_loops.clear()
        _lockstep_loops[key] = (make_policy_factory(spec, task), [])
    factory, loops = _lockstep_loops[key]
    while len(loops) < len(trials):
        loops.append(ClosedLoop(task, factory, cameras=cameras))
    records = run_lockstep(loops[: len(trials)], trials, time_limit=time_limit, log_steps=log_steps)
    for record in records:
        record["policy"] = spec.name
    return sorted(records, key=lambda r: r["trial"])


def _worker_init() -> None:
    from lcdp.lifetime import die_with_parent

    die_with_parent()  # a killed `lcdp eval` leaves no worker behind
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


class InlineExecutor:
    """`--workers 1`: trials run in this process, lazily, in order (no process start-up cost)."""

    class _Lazy:
        def __init__(self, fn, args):
            self._fn, self._args = fn, args

        def result(self):
            return self._fn(*self._args)

        def cancel(self):
            return True

    def submit(self, fn, *args):
        return self._Lazy(fn, args)

    def shutdown(self, cancel_futures: bool = False) -> None:
        pass


def make_pool(workers: int):
    """Worker processes are spawned, never forked: a process forked after rendering can hang."""
    if workers <= 1:
        return InlineExecutor()
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
