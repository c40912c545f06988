"""`lcdp deploy TASK --ckpt PATH`: run a policy against Drake's LCM hardware drivers.

The policy system is built by the same factory `lcdp eval` uses (`make_policy_factory`), so a
checkpoint runs here in the very `DiffusionPolicySystem` it was evaluated in; only what sits around
it differs: LCM status receivers and camera decoders instead of the simulated scene, and the
scene's differential IK followed by a safety filter and Drake's command senders instead of the
plant's controllers (diagram: `lcdp.eval.hardware.deploy_diagram`). TASK is a deployable task of
the registry (`TaskDef.deployable`); its scene, built without cameras from the TaskDef's scenario,
gives the controller, the dims and the rate.

Startup waits (`--startup-timeout`) for IIWA_STATUS, SCHUNK_WSG_STATUS and every stream the policy
reads, then starts every command from the measured robot. The run ends at `--duration`, on Ctrl-C
or SIGTERM (the arm keeps its last command), and prints one JSON line with its figures. If a
status stream goes silent for longer than `--status-timeout` (or a command is not finite), the
safety filter latches HOLD: from that update on nothing more is sent (the robot's drivers hold on
their own, and a driver restarted later is never commanded by this run), one line on stderr says
why, and the run ends at once with exit code 3.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from lcdp.eval.hardware import channels as ch
from lcdp.eval.hardware.stop import StopRequest
from lcdp.eval.hardware.deployable import add_task_argument, deployable_task

EXIT_HOLD = 3


def add_arguments(parser) -> None:
    add_task_argument(parser, "the task whose policy drives the cell")
    parser.add_argument("--ckpt", metavar="PATH", help="checkpoint directory (or a run directory: its latest)")
    parser.add_argument("--policy", choices=("checkpoint", "expert"), default=None,
                        help="`expert`: the scripted expert (needs the brick pose on "
                             f"{ch.BRICK_STATE}, which only `lcdp sim-robot` publishes)")
    parser.add_argument("--lcm", default=ch.DEFAULT_LCM_URL, metavar="URL",
                        help=f"LCM URL of the robot's drivers (default {ch.DEFAULT_LCM_URL}: sends stay on this machine; "
                             "see README, Safety: LCM, for what it receives)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds to run (default: the task's time limit)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the policy's sampler")
    parser.add_argument("--context", type=int, default=None, help="context length to run at (default: trained)")
    parser.add_argument("--n-action-steps", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--status-timeout", type=float, default=0.5, metavar="S",
                        help="hold position when IIWA_STATUS or SCHUNK_WSG_STATUS is silent this long")
    parser.add_argument("--camera-timeout", type=float, default=1.0, metavar="S",
                        help="hold position when a camera stream an image policy reads is silent this long")
    parser.add_argument("--startup-timeout", type=float, default=10.0, metavar="S",
                        help="give up when the robot's first status has not arrived after this long")
    parser.add_argument("--command-rate", type=float, default=200.0, metavar="HZ",
                        help="IIWA_COMMAND rate (default 200, the iiwa driver's status rate)")
    parser.add_argument("--realtime-rate", type=float, default=1.0, help=argparse.SUPPRESS)  # (tests only)


def _log(line: str) -> None:
    print(f"lcdp deploy: {line}", file=sys.stderr, flush=True)


def check_checkpoint_for_arm(ckpt: str, spec) -> dict:
    """Refuse, with a clear message, a checkpoint that is not a policy of the task `spec` (a TaskSpec)
    describes, with its action and proprio dims."""
    from lcdp.policy.checkpoint import read_checkpoint_config

    directory, meta = read_checkpoint_config(Path(ckpt))
    ck_task = (meta.get("task") or {}).get("task")
    dims = (meta.get("task") or {}).get("dims") or {}
    if ck_task != spec.name or any(int(dims.get(key, 0) or 0) != spec.dims[key] for key in ("action", "proprio")):
        raise ValueError(
            f"checkpoint {directory} is a {ck_task!r} policy (action dim {dims.get('action')}, proprio dim "
            f"{dims.get('proprio')}); `lcdp deploy {spec.name}` drives an iiwa arm + Schunk WSG with "
            f"{spec.dims['action']}-D end-effector actions and needs a {spec.name} checkpoint. Pushing policies "
            f"have no hardware counterpart here: refused")
    return meta


class CommandLatency:
    """Round trip of IIWA_COMMAND -> robot -> IIWA_STATUS: the time from sending a joint command
    until a status whose `joint_position_commanded` equals it arrives."""

    def __init__(self, lcm, keep: int = 400):
        from drake import lcmt_iiwa_status

        self._decode = lcmt_iiwa_status.decode
        self.sent: OrderedDict = OrderedDict()
        self.keep = keep
        self.samples: list[float] = []
        lcm.Subscribe(ch.IIWA_STATUS, self._on_status)

    @staticmethod
    def key(q) -> bytes:
        return np.round(np.asarray(q, float), 9).tobytes()

    def on_command(self, q, wall: float) -> None:
        k = self.key(q)
        if k not in self.sent:
            self.sent[k] = wall
            while len(self.sent) > self.keep:
                self.sent.popitem(last=False)

    def _on_status(self, data: bytes) -> None:
        k = self.key(self._decode(data).joint_position_commanded)
        t = self.sent.pop(k, None)
        if t is not None:
            self.samples.append(time.monotonic() - t)

    def summary(self) -> dict:
        s = sorted(self.samples)
        if not s:
            return {"n": 0}
        return {"n": len(s), "median_ms": round(1e3 * statistics.median(s), 2),
                "p95_ms": round(1e3 * s[int(0.95 * (len(s) - 1))], 2), "max_ms": round(1e3 * s[-1], 2)}


class Timed:
    """Wraps a policy method to record its wall time per call (diagnostics only); `items(*args)`, when
    given, counts what one call processed (the frames of an `encode_frame` batch)."""

    def __init__(self, fn, items=None):
        self.fn, self.samples, self.items, self.count = fn, [], items, 0

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.samples.append(time.perf_counter() - t)
            self.count += self.items(*args) if self.items else 0

    def summary(self) -> dict:
        s = self.samples
        if not s:
            return {"n": 0}
        out = {"n": len(s), "mean_ms": round(1e3 * sum(s) / len(s), 2), "max_ms": round(1e3 * max(s), 2)}
        return {**out, "frames": self.count} if self.items else out


def _frames_in(obs) -> int:
    """Frames in an `encode_frame` argument (one frame, or a batch with a leading axis)."""
    return int(np.shape(obs["proprio"])[0]) if np.ndim(obs["proprio"]) > 1 else 1


def make_policy_system(args, scene):
    """(policy system, its PolicySpec) from the same factory `lcdp eval` uses."""
    from lcdp.eval.config import PolicySpec
    from lcdp.eval.policy_systems import make_policy_factory

    if args.policy == "expert":
        spec = PolicySpec(kind="expert")
    else:
        spec = PolicySpec(kind="checkpoint", ckpt=args.ckpt, device=args.device, context=args.context,
                          n_action_steps=args.n_action_steps)
    return make_policy_factory(spec, args.task)(scene), spec


def expert_initial_condition(scene, brick: np.ndarray, q0: np.ndarray, width0: float):
    """The expert's episode start, from the first brick pose on LCDP_BRICK_STATE and the measured robot."""
    import shapely

    from lcdp.envs.geometry import brick_pose_from_state
    from lcdp.envs.grasping import GraspInitialCondition

    X = brick_pose_from_state(np.concatenate([brick, q0, [width0]]))
    xy = X.translation()[:2]
    mode = next((m for m, mat in scene.mats.items() if mat.contains(shapely.Point(*xy))), None)
    if mode is None:
        raise ValueError(f"the brick at ({xy[0]:.3f}, {xy[1]:.3f}) is on no mat; the expert starts from a mat")
    R = X.rotation().matrix()
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return GraspInitialCondition(mode, (float(xy[0]), float(xy[1])), yaw, tuple(float(v) for v in q0), float(width0))


def run(args) -> int:
    task = deployable_task(args.task, "deploy")
    _check_arguments(args)
    # The task's scene without cameras: its controller, dims, rate, time limit and expert geometry.
    scene = task.make_scene(cameras=False)
    if args.policy == "checkpoint":
        check_checkpoint_for_arm(args.ckpt, scene.spec)  # before anything slow

    import torch
    from pydrake.systems.analysis import Simulator

    from lcdp.eval.hardware.deploy_diagram import DeployOptions
    from lcdp.eval.hardware.lcm_url import open_lcm, warn_if_exposed

    torch.set_num_threads(max(1, args.threads))
    lcm = open_lcm(args.lcm)
    warn_if_exposed(args.lcm, "lcdp deploy")
    system, spec = make_policy_system(args, scene)
    options = DeployOptions(command_period=1.0 / args.command_rate, status_timeout=args.status_timeout,
                            camera_timeout=args.camera_timeout)
    deploy = _deploy_diagram(system, scene, lcm, options)
    duration = float(args.duration if args.duration is not None else scene.spec.time_limit)
    q0, width0 = _wait_for_robot(args, deploy, spec.name)

    latency = CommandLatency(lcm)
    simulator = Simulator(deploy.diagram)
    contexts = deploy.contexts(simulator.get_mutable_context())
    _reset_policy(args, scene, deploy, contexts, q0, width0)
    timers = _time_policy_compute(deploy.policy)
    stop = StopRequest()
    simulator.set_target_realtime_rate(args.realtime_rate)
    deploy.safety.initialize(contexts["safety"], q0, width0)
    simulator.Initialize()
    deploy.watch.reset_rates()
    _log(f"started from the measured robot (arm q = {np.array2string(q0, precision=3)}, gripper {width0:.3f} m); "
         f"running {duration:g} s, Ctrl-C stops")
    loop = _drive(simulator, deploy, contexts["safety"], latency, stop, args.realtime_rate,
                  period=scene.control_period, steps=int(round(duration / scene.control_period)),
                  sub_steps=max(1, int(round(scene.control_period / options.command_period))))
    holding = deploy.safety.holding(contexts["safety"])
    if not holding:
        _repeat_last_command(lcm, deploy.safety, contexts["safety"], simulator.get_context().get_time())
    if loop["ended"].startswith("stopped"):
        _log(f"{loop['ended']}: the arm holds its last command")
    record = {
        "task": args.task,
        "policy": spec.name,
        "ended": "hold" if holding else loop["ended"],
        "hold": holding,
        "hold_reason": deploy.safety.hold_reason,
        **_run_figures(deploy, contexts, loop, simulator.get_context().get_time()),
        "command_round_trip": latency.summary(),
        "commands_sent": dict(deploy.publisher.sent),
        "policy_compute": {name: t.summary() for name, t in timers.items()},
        "safety": deploy.safety.info(contexts["safety"]),
        "invalid_actions": deploy.policy.invalid_actions(contexts["policy"]),
        "seed": args.seed,
    }
    print(json.dumps(record), flush=True)
    return EXIT_HOLD if holding else 0


def _check_arguments(args) -> None:
    """`--policy` defaults to `checkpoint` with a `--ckpt`; refuse a policy without what it needs, and
    timeouts and rates that are not positive."""
    if args.policy is None:
        args.policy = "checkpoint" if args.ckpt else None
    if args.policy is None:
        raise ValueError(f"give --ckpt PATH (a {args.task} checkpoint) or --policy expert")
    if args.policy == "checkpoint" and not args.ckpt:
        raise ValueError("--policy checkpoint needs --ckpt PATH")
    if args.policy == "expert" and args.ckpt:
        raise ValueError("--policy expert takes no --ckpt")
    for name in ("status_timeout", "camera_timeout", "startup_timeout", "command_rate", "realtime_rate"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive")


def _deploy_diagram(system, scene, lcm, options):
    """The policy system wired to the bus (`build_deploy_diagram`); a state policy is told where its
    state comes from."""
    from lcdp.eval.hardware.deploy_diagram import build_deploy_diagram

    deploy = build_deploy_diagram(system, scene, lcm, options)
    if "state" in deploy.inputs:
        _log(f"this policy reads the privileged state: the brick pose comes from {ch.BRICK_STATE}, "
             f"which only `lcdp sim-robot` publishes (a real cell has no such feed)")
    return deploy


def _wait_for_robot(args, deploy, policy_name: str) -> tuple[np.ndarray, float]:
    """Wait for every stream the run needs; the measured arm joints and gripper opening."""
    from lcdp.eval.hardware.deploy_diagram import decode_initial

    _log(f"{policy_name} on {args.lcm}: waiting up to {args.startup_timeout:g} s for "
         + ", ".join(deploy.required))
    missing = deploy.watch.wait_for(deploy.required, args.startup_timeout)
    if missing:
        raise ValueError(
            f"no message on {', '.join(missing)} within {args.startup_timeout:g} s on LCM URL {args.lcm!r}: is the "
            f"robot's driver (or `lcdp sim-robot {args.task} --lcm {args.lcm}`) running on the same URL? "
            f"Nothing was commanded.")
    return decode_initial(deploy.watch, deploy.n_joints)


def _reset_policy(args, scene, deploy, contexts, q0, width0: float) -> None:
    """The controller and the policy start from the measured robot (the expert also from the brick's
    measured pose)."""
    from lcdp.envs.arm_control import EndEffectorController
    from lcdp.eval.hardware.deploy_diagram import decode_brick

    contexts["controller"].SetDiscreteState(EndEffectorController.initial_state(q0, width0))
    ic = None
    if args.policy == "expert":
        ic = expert_initial_condition(scene, decode_brick(deploy.watch), q0, width0)
        _log(f"expert: brick on the {ic.mode} mat at ({ic.brick_xy[0]:.3f}, {ic.brick_xy[1]:.3f})")
    deploy.policy.reset_trial(contexts["policy"], seed=args.seed, initial_condition=ic,
                              initial_action=deploy.proprio.proprio(q0, width0))


def _time_policy_compute(policy_system) -> dict[str, Timed]:
    """A diffusion policy's frame encoding and denoising, timed in place."""
    timers = {}
    inner = getattr(policy_system, "policy", None)
    if inner is not None and hasattr(inner, "predict_from_embeddings"):
        for name, items in (("encode_frame", _frames_in), ("predict_from_embeddings", None)):
            timers[name] = Timed(getattr(inner, name), items)
            setattr(inner, name, timers[name])
    return timers


def _drive(simulator, deploy, safety_context, latency: CommandLatency, stop: StopRequest, realtime_rate: float,
           *, period: float, steps: int, sub_steps: int) -> dict:
    """Run up to `steps` policy periods, one command period at a time so that every command sent is
    known to the latency probe, until a stop signal or a HOLD; the policy steps run, why it ended,
    the wall time and how far the run fell behind real time at most."""
    safety, root = deploy.safety, simulator.get_context()
    started = time.monotonic()
    behind_max = 0.0
    done = 0
    ended = "duration"
    last_q = None
    while done < steps:
        if stop.signal is not None:
            ended = f"stopped ({stop.signal})"
            break
        done += 1
        for j in range(1, sub_steps + 1):
            simulator.AdvanceTo(((done - 1) + j / sub_steps) * period)
            if safety.holding(safety_context):
                break  # nothing was sent in this update, and nothing will be
            q_cmd = np.asarray(safety.GetOutputPort("iiwa_position_command").Eval(safety_context))
            if last_q is None or np.any(q_cmd != last_q):
                latency.on_command(q_cmd, time.monotonic())
                last_q = q_cmd
        behind_max = max(behind_max, (time.monotonic() - started) - root.get_time() / realtime_rate)
        if safety.holding(safety_context):
            break  # HOLD ends the run: the robot's drivers hold, this process has nothing left to send
    return {"steps": done, "ended": ended, "wall": time.monotonic() - started, "behind_max": behind_max}


def _repeat_last_command(lcm, safety, safety_context, t: float) -> None:
    """Leave the arm and gripper where they were last told to be (one more copy of the last command)."""
    from lcdp.eval.hardware.deploy_diagram import iiwa_command_message, wsg_command_message

    q_last = np.asarray(safety.GetOutputPort("iiwa_position_command").Eval(safety_context))
    w_last = float(safety.GetOutputPort("wsg_position_command").Eval(safety_context)[0])
    utime = int(t * 1e6)
    lcm.Publish(ch.IIWA_COMMAND, iiwa_command_message(q_last, utime))
    lcm.Publish(ch.WSG_COMMAND, wsg_command_message(w_last, utime))


def _run_figures(deploy, contexts, loop: dict, sim_time: float) -> dict:
    """The run's timing and the streams' receive rates."""
    wall, stats = loop["wall"], deploy.watch.stats
    return {
        "sim_time": round(sim_time, 3),
        "wall_time": round(wall, 3),
        "policy_steps": loop["steps"],
        "policy_rate_hz": round(loop["steps"] / wall, 2) if wall > 0 else None,
        "behind_real_time_max_s": round(max(0.0, loop["behind_max"]), 4),
        "receive_rate_hz": {c: None if s.rate() is None else round(s.rate(), 1) for c, s in stats.items()},
        "receive_max_gap_s": {c: round(s.gaps_max, 4) for c, s in stats.items()},
    }
