"""The policy systems a `PolicySpec` names: the task's scripted expert, a diffusion-policy checkpoint, or an
external policy (`py:MODULE:FACTORY`, `remote:HOST:PORT`; see eval/external.py).

`make_policy_factory(spec, task)` returns a function of the scene that builds the policy's LeafSystem
(inputs named like the scene's outputs, an `action` output), which `runner.ClosedLoop` wires in.
"""

from __future__ import annotations

from pathlib import Path

from functools import lru_cache

from lcdp.eval.config import EXTERNAL_KINDS, PolicySpec


def make_policy_factory(spec: PolicySpec, task: str):
    from lcdp.envs.scene import scene_tick_offset

    if spec.kind == "expert":
        from lcdp.envs import get_task
        from lcdp.eval.expert_system import ExpertPolicySystem

        task_def = get_task(task)

        def expert_factory(scene):
            dims = scene.spec.dims
            return ExpertPolicySystem(lambda: task_def.make_expert(scene), state_dim=dims["state"],
                                      proprio_dim=dims["proprio"], action_dim=dims["action"],
                                      period=scene.control_period, tick_offset=scene_tick_offset(scene))

        return expert_factory

    if spec.kind in EXTERNAL_KINDS:
        from lcdp.eval.external import ExternalPolicySystem, make_client

        def external_factory(scene):
            return ExternalPolicySystem(make_client(spec, scene.spec), spec=scene.spec, period=scene.control_period,
                                        tick_offset=scene_tick_offset(scene))

        return external_factory

    from lcdp.policy import load_policy
    from lcdp.policy.system import DiffusionPolicySystem

    policy = load_policy(spec.ckpt, device=spec.device, expect_task=task)

    def checkpoint_factory(scene):
        policy.check_fits(scene.spec.schema(), f"task {task}'s scene")
        return DiffusionPolicySystem(policy, period=scene.control_period, tick_offset=scene_tick_offset(scene),
                                     context=spec.context,
                                     n_action_steps=spec.n_action_steps, verify=spec.verify)

    return checkpoint_factory


def check_policy(spec: PolicySpec, task: str) -> None:
    """Fail early, in the parent, on a policy that does not load or fit the task (clear message)."""
    from lcdp.envs import TASKS, get_task

    task_def = get_task(task)
    if spec.kind == "expert" and not task_def.has_expert:
        with_expert = ", ".join(TASKS.names(where=lambda t: t.has_expert))
        raise ValueError(f"task {task!r} has no scripted expert (tasks with one: {with_expert})")
    if spec.kind == "checkpoint":
        make_policy_factory(spec, task)(task_def.make_scene(cameras=False))
    if spec.kind in EXTERNAL_KINDS:
        external_info(spec, task)


@lru_cache(maxsize=None)
def external_info(spec: PolicySpec, task: str) -> dict:
    """An external policy's name and observation type, asked once in this process (for a remote one, a
    hello to its server)."""
    from lcdp.envs import task_spec
    from lcdp.eval.external import make_client

    client = make_client(spec, task_spec(task))
    info = {"policy_name": client.name, "obs_type": client.obs_type}
    getattr(client, "close", lambda: None)()
    return info


def _checkpoint_config(spec: PolicySpec) -> dict:
    from lcdp.policy.checkpoint import read_checkpoint_config

    return read_checkpoint_config(Path(spec.ckpt))[1]


def policy_needs_cameras(spec: PolicySpec, task: str | None = None) -> bool:
    if spec.kind in EXTERNAL_KINDS:
        from lcdp.envs.benchmark import needs_cameras

        return needs_cameras(external_info(spec, task)["obs_type"])
    return spec.kind == "checkpoint" and _checkpoint_config(spec)["policy"]["obs"] == "image"


def policy_info(spec: PolicySpec, task: str | None = None) -> dict:
    """What a report needs to place a result: architecture, observations, context, history method."""
    if spec.kind == "expert":
        return {"kind": "expert"}
    if spec.kind in EXTERNAL_KINDS:
        return {"kind": spec.kind, "target": spec.target, **external_info(spec, task)}
    config = _checkpoint_config(spec)
    policy, train = config["policy"], config.get("train", {})
    return {"kind": "checkpoint", "ckpt": spec.ckpt, "arch": policy["arch"], "obs": policy["obs"],
            "preset": policy.get("preset"), "context": spec.context or policy["context"],
            "trained_context": policy["context"], "min_context": policy.get("min_context"),
            "past": policy.get("past"), "history": train.get("history"), "step": config.get("step"),
            "data": train.get("data"), "frozen_encoder": bool(train.get("freeze_encoder")),
            "verify": spec.verify, "seed": train.get("seed")}
