"""`lcdp sim-robot TASK`: the robot side of the hardware interface, simulated, in its own process.

The cell of a deployable task (grasp-and-return) with Drake's IiwaDriver and SchunkWsgDriver in
LCM mode and both cameras publishing `lcmt_image_array` (see `lcdp.eval.hardware.sim_diagram`),
paced to real time, so that `lcdp deploy` on the same LCM URL cannot tell it from the real robot.
The task monitor (the same one eval scores with) watches the brick; the run ends when the task is
over (the brick returned somewhere, or dropped), at `--duration`, or on Ctrl-C / SIGTERM, and
prints the episode outcome (`envs.monitor.episode_outcome`, with `--duration` as the time limit)
as its last line, one JSON object: task_success, manipulation_completion, events,
failure_reason, done, and the figures of the run (real-time factor, command rates).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from lcdp.eval.hardware import channels as ch
from lcdp.eval.hardware.stop import StopRequest
from lcdp.eval.hardware.deployable import add_task_argument, deployable_task


def add_arguments(parser) -> None:
    add_task_argument(parser, "the cell to simulate")
    parser.add_argument("--lcm", default=ch.DEFAULT_LCM_URL, metavar="URL",
                        help=f"LCM URL shared with `lcdp deploy` (default {ch.DEFAULT_LCM_URL}: sends stay on this machine; "
                             "see README, Safety: LCM, for what it receives)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds before giving up (default: the task's time limit)")
    parser.add_argument("--seed", type=int, default=0, help="initial condition seed (brick pose on its mat)")
    parser.add_argument("--mode", default=None, help="the spawn mode, e.g. which mat the brick starts on "
                        "(one of the task's modes; default: its first)")
    parser.add_argument("--no-cameras", action="store_true",
                        help="do not render or publish camera images (expert / state policies only)")
    parser.add_argument("--realtime-rate", type=float, default=1.0,
                        help="target real-time rate (1.0 = wall clock, as hardware)")
    parser.add_argument("--meshcat", action="store_true", help="show the cell in Meshcat (localhost)")


def run(args) -> int:
    task = deployable_task(args.task, "sim-robot")
    _check_arguments(args, task)
    from lcdp.eval.hardware.lcm_url import open_lcm, warn_if_exposed
    from lcdp.eval.hardware.sim_diagram import build_sim_robot
    from lcdp.eval.hardware.watch import LcmWatch

    lcm = open_lcm(args.lcm)
    warn_if_exposed(args.lcm, "lcdp sim-robot")
    robot = build_sim_robot(task, lcm, cameras=not args.no_cameras, meshcat=_meshcat(args))
    duration = float(args.duration if args.duration is not None else robot.scene.spec.time_limit)
    watch = LcmWatch(lcm, [ch.IIWA_COMMAND, ch.WSG_COMMAND])
    simulator, ic = _start(args, robot, lcm)
    stop = StopRequest()
    print(f"lcdp sim-robot: {args.task}, brick on the {args.mode} mat (seed {args.seed}), {duration:.0f} s; "
          f"LCM {args.lcm}: publishing {ch.IIWA_STATUS}, {ch.WSG_STATUS}, "
          + "".join(f"{ch.camera_channel(c)}, " for c in robot.cameras)
          + f"{ch.BRICK_STATE}; listening on {ch.IIWA_COMMAND}, {ch.WSG_COMMAND}", file=sys.stderr, flush=True)
    started = time.monotonic()
    run = _run_until_over(robot, simulator, watch, stop, args.mode, duration)
    wall = time.monotonic() - started
    sim_time = simulator.get_context().get_time()
    record = {
        "task": args.task,
        "mode": args.mode,
        "seed": args.seed,
        **run["outcome"].to_record(),
        "done": run["outcome"].done,
        "ended": run["ended"],
        "sim_time": round(sim_time, 3),
        "wall_time": round(wall, 3),
        "realtime_factor": round(sim_time / wall, 3) if wall > 0 else None,
        "first_command_sim_time": None if run["first_command_t"] is None else round(run["first_command_t"], 3),
        "commands": {c: {"count": s.count, "rate_hz": None if s.rate() is None else round(s.rate(), 1),
                         "max_gap_s": round(s.gaps_max, 4)} for c, s in watch.stats.items()},
        "initial_condition": ic.to_dict(),
        "final_state": [round(float(v), 5) for v in run["obs"]["state"]],
    }
    print(json.dumps(record), flush=True)
    return 0


def _check_arguments(args, task) -> None:
    """Refuse what the cell cannot run (a mode the task lacks, a rate or duration that is not positive);
    `--mode` defaults to the task's first."""
    if args.mode is None:
        args.mode = task.modes[0]
    if args.mode not in task.modes:
        raise ValueError(f"--mode {args.mode!r}: {args.task} has modes {', '.join(task.modes)}")
    if args.realtime_rate <= 0:
        raise ValueError("--realtime-rate must be positive")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0 seconds, got {args.duration}")


def _meshcat(args):
    if not args.meshcat:
        return None
    from pydrake.geometry import Meshcat, MeshcatParams

    meshcat = Meshcat(MeshcatParams(host="localhost"))
    print(f"lcdp sim-robot: Meshcat at {meshcat.web_url()}", file=sys.stderr, flush=True)
    return meshcat


def _start(args, robot, lcm):
    """The cell's simulator at the seed's initial condition, homed and initialized; and that condition."""
    from drake import lcmt_schunk_wsg_command
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(robot.diagram)
    context = simulator.get_mutable_context()
    ic = robot.scene.sample_initial_condition(np.random.default_rng(args.seed), args.mode)
    robot.set_initial_condition(context, ic)
    # Homing: the WSG driver commands a 20 mm opening until it hears a command; a real cell is
    # homed before a run, so the simulated one starts with the gripper held at its home opening.
    home = lcmt_schunk_wsg_command()
    home.utime, home.target_position_mm, home.force = 0, 1000.0 * ic.gripper_width, 40.0
    lcm.Publish(ch.WSG_COMMAND, home.encode())
    simulator.set_target_realtime_rate(args.realtime_rate)
    simulator.Initialize()
    return simulator, ic


def _run_until_over(robot, simulator, watch, stop: StopRequest, mode: str, duration: float) -> dict:
    """Advance one policy period at a time while the monitor watches, until the task is over, a stop
    signal, or the duration; the last outcome and observation, why it ended, and when the first arm
    command was heard (simulated s)."""
    from lcdp.envs.monitor import episode_outcome

    scene, context = robot.scene, simulator.get_mutable_context()
    period = scene.control_period
    monitor = scene.new_monitor(mode)
    ended = "duration"
    steps = 0
    first_command_t = None
    limit = int(round(duration / period))
    time_limit = limit * period  # the run's own limit, on the policy-step grid
    while True:
        obs = robot.observe(context)
        scene.update_monitor(monitor, context.get_time(), obs)
        outcome = episode_outcome(monitor, context.get_time(), time_limit)
        if monitor.done:
            ended = "task_over"
            break
        if stop.signal is not None:
            ended = f"stopped ({stop.signal})"
            break
        if outcome.done:
            break
        steps += 1
        simulator.AdvanceTo(steps * period)
        if first_command_t is None and watch.stats[ch.IIWA_COMMAND].count:
            first_command_t = context.get_time()
    return {"outcome": outcome, "obs": obs, "ended": ended, "first_command_t": first_command_t}
