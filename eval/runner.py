"""Closed-loop trials: a scene's diagram and a policy system wired into one diagram.

    scene.diagram ──proprio/state/images──▶ policy system ──action──▶ scene.diagram

Each trial resets the whole context, places the scene's initial condition, resets the policy, and
advances the simulator one policy period at a time while the task monitor watches. A trial whose
simulation raises is recorded as a failure with the reason `simulator_error`; a policy that emits
a non-finite action ends its trial with `invalid_action`.

`run_lockstep` runs trials on several closed loops at once, advancing them tick by tick together so
that the denoiser samples every loop that replans at a tick in one batch: on a CPU the batch costs
little more than a single sample, so evaluation time is then mostly simulation.
"""

from __future__ import annotations

import time
import traceback
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

import lcdp.envs
from lcdp.envs.monitor import episode_outcome
from lcdp.envs.scene import rgb, scene_tick_offset


class StopEvaluation(RuntimeError):
    """An error that is no trial's fault (e.g. a policy server gone): the evaluation stops, and the trial
    it interrupted gets no record, so `--resume` runs it again."""


@dataclass(frozen=True)
class Trial:
    index: int
    seed: int
    mode: str


def trial_plan(modes: tuple[str, ...], n: int, base_seed: int) -> list[Trial]:
    """Trial i runs in mode i mod |modes| (so n/2 per side for the memory tasks) with seed base + i."""
    return [Trial(i, base_seed + i, modes[i % len(modes)]) for i in range(n)]


class _Trace:
    """What a trial saw at its policy ticks: times, proprio and state, the actions executed, frames."""

    def __init__(self):
        self.times: list[float] = []
        self.lowdim: dict[str, list] = {"proprio": [], "state": [], "action": []}
        self.frames: list[np.ndarray] = []

    def add(self, t: float, obs: dict, names: list[str]) -> None:
        self.times.append(t)
        for name in names:
            self.lowdim[name].append(obs[name])


class ClosedLoop:
    def __init__(self, task: str, make_policy_system, *, cameras: bool, meshcat=None):
        self.task = lcdp.envs.get_task(task)
        self.scene = self.task.make_scene(cameras=cameras, meshcat=meshcat)
        self.meshcat = meshcat
        builder = DiagramBuilder()
        scene = builder.AddNamedSystem("scene", self.scene.diagram)
        self.policy = builder.AddNamedSystem("policy", make_policy_system(self.scene))
        for i in range(self.policy.num_input_ports()):
            port = self.policy.get_input_port(i)
            builder.Connect(scene.GetOutputPort(port.get_name()), port)
        builder.Connect(self.policy.GetOutputPort("action"), scene.GetInputPort("action"))
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        # the policy ticks this long after each multiple of the period (envs.scene.tick_offset)
        self.tick_offset = scene_tick_offset(self.scene)
        self._tick = 0
        self._scene_system = scene
        self._names = ["proprio", "state"]
        self.images = [f"{c}_image" for c in self.scene.spec.cameras] if cameras else []

    def _time(self) -> float:
        """The current tick's time, a whole number of policy periods."""
        return self._tick * self.scene.control_period

    def _scene_output(self, name: str):
        scene_context = self._scene_system.GetMyContextFromRoot(self.context)
        return self._scene_system.GetOutputPort(name).Eval(scene_context)

    def run(self, trial: Trial, *, record_frames: bool = False, time_limit: float | None = None,
            log_steps: bool = False) -> dict:
        episode = self.episode(trial, record_frames=record_frames, time_limit=time_limit, log_steps=log_steps)
        while True:
            try:
                next(episode)
            except StopIteration as finished:
                return finished.value

    def episode(self, trial: Trial, *, record_frames: bool = False, time_limit: float | None = None,
                log_steps: bool = False):
        """The trial as a generator: it pauses before every policy tick (the context then holds what the
        tick will observe) and returns the trial's record. `run` drives it alone; `run_lockstep` drives
        many at once. `log_steps`: the record carries its per-step log under `_steps` (`lcdp.eval.steps`)."""
        started = time.time()
        scene = self.scene
        ic = scene.sample_initial_condition(np.random.default_rng(trial.seed), trial.mode)
        monitor = scene.new_monitor(trial.mode)
        trace = _Trace()
        limit = int(round((time_limit or scene.spec.time_limit) / scene.control_period))
        error = tb = None
        try:
            policy_context = self._start(trial, ic)
            reason = yield from self._ticks(monitor, limit, trace, policy_context, record_frames)
            if reason == "invalid_action":  # an external policy says what was wrong with its chunk
                error = getattr(self.policy, "last_error", None)
        except StopEvaluation:
            raise
        except Exception as err:  # the trial fails, the evaluation goes on
            reason = "simulator_error"
            error = f"{type(err).__name__}: {err}"
            tb = traceback.format_exc(limit=3)
        # invalid_action or simulator_error abort the trial (a failure); the loop's own limit is a
        # whole number of policy periods
        outcome = episode_outcome(monitor, self._time(), limit * scene.control_period, aborted=reason)
        record = self._record(trial, ic, outcome, started)
        if error:
            record["error"] = error
        if tb:
            record["traceback"] = tb
        self._add_contact_offset(record, trace.lowdim)
        if record_frames:
            record["_frames"] = trace.frames
        if log_steps:
            record["_steps"] = self._step_log(trace.times, trace.lowdim)
        return record

    def _start(self, trial: Trial, ic):
        """Reset the whole context to the trial's initial condition and the policy to the trial; the
        policy's context."""
        self.context.SetTime(0.0)
        self._tick = 0
        self.diagram.SetDefaultContext(self.context)
        self.scene.set_initial_condition(self.context, ic)
        policy_context = self.policy.GetMyMutableContextFromRoot(self.context)
        self.policy.reset_trial(policy_context, seed=trial.seed, initial_condition=ic,
                                initial_action=self.scene.initial_action(ic))
        if self.meshcat is not None:
            self.meshcat.Delete("/drake/visualizer")
        self.simulator.Initialize()
        return policy_context

    def _ticks(self, monitor, limit: int, trace: "_Trace", policy_context, record_frames: bool):
        """Observe, pause for the policy's tick, advance one period, up to `limit` periods or the task's
        end; returns `invalid_action` when the policy emitted one (else None)."""
        scene = self.scene
        for steps in range(limit):
            obs = self._observe(monitor)
            trace.add(self._time(), obs, self._names)
            if record_frames:
                trace.frames.append(np.concatenate([rgb(self._scene_output(n)) for n in self.images], axis=1))
            if monitor.done:
                return None
            yield
            self.simulator.AdvanceTo((steps + 1) * scene.control_period + self.tick_offset)
            self._tick = steps + 1
            trace.lowdim["action"].append(np.array(self.policy.GetOutputPort("action").Eval(policy_context)))
            if self.policy.invalid_actions(policy_context):
                return "invalid_action"
        self._observe(monitor)
        return None

    def _observe(self, monitor) -> dict:
        obs = {name: np.asarray(self._scene_output(name)) for name in self._names}
        self.scene.update_monitor(monitor, self._time(), obs)
        return obs

    def _record(self, trial: Trial, ic, outcome, started: float) -> dict:
        try:
            final_state = [round(float(v), 6) for v in self._scene_output("state")]
        except Exception:
            final_state = None
        return {
            "trial": trial.index,
            "seed": trial.seed,
            "mode": trial.mode,
            **outcome.to_record(),
            "sim_time": round(self._time(), 3),
            "wall_time": round(time.time() - started, 3),
            "initial_condition": ic.to_dict(),
            "final_state": final_state,
        }

    def _add_contact_offset(self, record: dict, lowdim: dict[str, list]) -> None:
        """An arm trial that completed the manipulation: where the fingers first touched the brick (mm)."""
        if self.task.robot != lcdp.envs.ARM or not lowdim["action"] or not record["manipulation_completion"]:
            return
        from lcdp.datagen.analytics import first_contact_offset

        n = len(lowdim["action"])
        contact = first_contact_offset(self.scene, {k: np.stack(v[:n]) for k, v in lowdim.items()})
        if contact is not None:
            record["contact_offset_mm"] = round(1000.0 * contact["contact_offset"], 3)

    def _step_log(self, times: list[float], lowdim: dict[str, list]) -> dict:
        """t, state and proprio at every policy tick and at the end (its last state row is the record's
        final state), the action executed from each tick to the next, and the columns' names."""
        t = self._time()
        rows = {name: list(lowdim[name]) for name in self._names}
        if not times or times[-1] != t:
            try:
                for name in self._names:
                    rows[name].append(np.asarray(self._scene_output(name)))
                times = [*times, t]
            except Exception:  # a simulator that raised may not evaluate any more: the ticks it did
                rows = {name: list(lowdim[name]) for name in self._names}
        dims, layout = self.scene.spec.dims, self.scene.spec.layout
        log = {"t": np.asarray(times, dtype=np.float64)}
        for name in (*self._names, "action"):
            values = rows.get(name, lowdim[name])
            log[name] = np.stack(values).astype(np.float64) if values else np.zeros((0, dims[name]))
            if name in layout:
                log[f"{name}_names"] = np.asarray(layout[name], dtype=str)
        return log


def run_lockstep(loops: list[ClosedLoop], trials: list[Trial], *, time_limit: float | None = None,
                 log_steps: bool = False) -> list[dict]:
    """Run `trials` on `loops` (diffusion-policy loops sharing one policy), len(loops) at a time.

    A loop that finishes a trial starts the next waiting one. Records come back in the order the
    trials finish. A trial's wall_time is the time from its
    start to its end, shared with the trials that ran beside it.
    """
    systems = [loop.policy for loop in loops]
    for system in systems:
        if not hasattr(system, "pending_request"):
            raise TypeError(f"{type(system).__name__} cannot be batched; run its trials one at a time")
    policy = systems[0].policy
    if any(system.policy is not policy for system in systems):
        raise ValueError("lockstep loops must share one policy")
    waiting = deque(trials)
    episodes: dict[int, object] = {}
    records: list[dict] = []

    def advance(i: int) -> None:
        """Run loop i up to its next tick, starting waiting trials as its trials finish."""
        while True:
            if i not in episodes:
                if not waiting:
                    return
                episodes[i] = loops[i].episode(waiting.popleft(), time_limit=time_limit, log_steps=log_steps)
            try:
                next(episodes[i])
                return
            except StopIteration as finished:
                del episodes[i]
                records.append(finished.value)

    for i in range(len(loops)):
        advance(i)
    while episodes:
        requests = []
        for i in episodes:
            request = systems[i].pending_request(loops[i].policy.GetMyContextFromRoot(loops[i].context))
            if request is not None:
                requests.append((i, request))
        if requests:
            windows = torch.stack([torch.from_numpy(r["window"]).float() for _, r in requests])
            noise = torch.stack([r["noise"] for _, r in requests])
            chunks = policy.predict_from_embeddings(windows, noise=noise,
                                                    num_inference_steps=systems[0].num_inference_steps)
            for (i, _), chunk in zip(requests, chunks.detach().cpu().numpy()):
                systems[i].supply(chunk)
        for i in list(episodes):
            advance(i)
    return records
