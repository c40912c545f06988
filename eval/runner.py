"""Closed-loop trials: a scene's diagram and a policy system wired into one diagram.

    scene.diagram ──proprio/state/images──▶ policy system ──action──▶ scene.diagram

Each trial resets the whole context, places the scene's initial condition, resets the policy, and
advances the simulator one policy period at a time while the task monitor watches. A trial whose
simulation raises is recorded as a failure with the reason `simulator_error`; a policy that emits
a non-finite action ends its trial with `invalid_action`.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

import lcdp.envs
from lcdp.envs.scene import rgb

# Trial seeds start here by default: datagen's default seeds count up from 0, so the two never meet
# for datasets under a million episodes.
DEFAULT_TRIAL_SEED = 1_000_000


@dataclass(frozen=True)
class Trial:
    index: int
    seed: int
    mode: str


def trial_plan(modes: tuple[str, ...], n: int, base_seed: int) -> list[Trial]:
    """Trial i runs in mode i mod |modes| (so n/2 per side for the memory tasks) with seed base + i."""
    return [Trial(i, base_seed + i, modes[i % len(modes)]) for i in range(n)]


class ClosedLoop:
    def __init__(self, task: str, make_policy_system, *, cameras: bool, meshcat=None):
        self.scene = lcdp.envs.make_scene(task, cameras=cameras, meshcat=meshcat)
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
        self._scene_system = scene
        self._names = ["proprio", "state"]
        self.images = [f"{c}_image" for c in self.scene.spec.cameras] if cameras else []

    def _scene_output(self, name: str):
        scene_context = self._scene_system.GetMyContextFromRoot(self.context)
        return self._scene_system.GetOutputPort(name).Eval(scene_context)

    def run(self, trial: Trial, *, record_frames: bool = False, time_limit: float | None = None) -> dict:
        started = time.time()
        scene, spec = self.scene, self.scene.spec
        ic = scene.sample_initial_condition(np.random.default_rng(trial.seed), trial.mode)
        monitor = scene.new_monitor(trial.mode)
        frames: list[np.ndarray] = []
        lowdim: dict[str, list] = {"proprio": [], "state": [], "action": []}
        reason = None
        steps = 0
        try:
            self.context.SetTime(0.0)
            self.diagram.SetDefaultContext(self.context)
            scene.set_initial_condition(self.context, ic)
            policy_context = self.policy.GetMyMutableContextFromRoot(self.context)
            self.policy.reset_trial(policy_context, seed=trial.seed, initial_condition=ic,
                                    initial_action=scene.initial_action(ic))
            if self.meshcat is not None:
                self.meshcat.Delete("/drake/visualizer")
            self.simulator.Initialize()
            limit = int(round((time_limit or spec.time_limit) / scene.control_period))
            while steps < limit:
                obs = {name: np.asarray(self._scene_output(name)) for name in self._names}
                scene.update_monitor(monitor, self.context.get_time(), obs)
                for name in self._names:
                    lowdim[name].append(obs[name])
                if record_frames:
                    frames.append(np.concatenate([rgb(self._scene_output(n)) for n in self.images], axis=1))
                if monitor.done:
                    break
                steps += 1
                self.simulator.AdvanceTo(steps * scene.control_period)
                lowdim["action"].append(np.array(self.policy.GetOutputPort("action").Eval(policy_context)))
                if self.policy.invalid_actions(policy_context):
                    reason = "invalid_action"
                    break
            else:
                obs = {name: np.asarray(self._scene_output(name)) for name in self._names}
                scene.update_monitor(monitor, self.context.get_time(), obs)
        except Exception as err:  # the trial fails, the evaluation goes on
            reason = "simulator_error"
            error = f"{type(err).__name__}: {err}"
            tb = traceback.format_exc(limit=3)
        else:
            error = tb = None
        try:
            final_state = [round(float(v), 6) for v in self._scene_output("state")]
        except Exception:
            final_state = None
        outcome = monitor.outcome()
        aborted = reason is not None  # invalid_action or simulator_error: the trial counts as failed
        if not aborted:
            reason = monitor.failure_reason or (None if outcome["task_success"] else "timeout")
        success = bool(outcome["task_success"]) and not aborted
        record = {
            "trial": trial.index,
            "seed": trial.seed,
            "mode": trial.mode,
            "task_success": success,
            "manipulation_completion": bool(outcome.get("manipulation_completion", outcome["task_success"]))
            and not aborted,
            "events": outcome["events"],
            "failure_reason": None if success else reason,
            "sim_time": round(self.context.get_time(), 3),
            "wall_time": round(time.time() - started, 3),
            "initial_condition": ic.to_dict(),
            "final_state": final_state,
        }
        if error:
            record["error"] = error
            record["traceback"] = tb
        if hasattr(scene, "episode_info") and lowdim["action"] and record["manipulation_completion"]:
            n = len(lowdim["action"])
            info = scene.episode_info({k: np.stack(v[:n]) for k, v in lowdim.items()})
            if info.get("contact_offset") is not None:  # where the fingers first touched the brick (m)
                record["contact_offset_mm"] = round(1000.0 * info["contact_offset"], 3)
        if record_frames:
            record["_frames"] = frames
        return record
