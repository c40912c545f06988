"""`lcdp teleop TASK --out PATH`: collect demonstrations by keyboard or gamepad in Meshcat."""

from __future__ import annotations

import argparse
import json
import sys

from lcdp.teleop.bindings import help_text

TASKS = ("push-t", "push-return", "grasp-return")

# Where the Meshcat view looks from, per task (the key directions are screen directions from here).
VIEWS = {
    "push-t": ((0.0, -0.32, 0.62), (0.0, 0.0, 0.0)),
    "push-return": ((0.0, -0.32, 0.62), (0.0, 0.0, 0.0)),
    "grasp-return": ((1.30, 0.0, 0.85), (0.45, 0.0, 0.05)),
}
STATUS_LIGHT = {"push-t": (0.40, 0.28, 0.03), "push-return": (0.40, 0.28, 0.03), "grasp-return": (0.75, 0.38, 0.03)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.description = (
        "Collect demonstrations by keyboard or gamepad in Meshcat. Open the printed `Meshcat: URL` in a "
        "browser, move to start recording, Enter to save. push-return demos are mirrored into the other "
        "mode after each save and the mirror is kept if it succeeds (push-T is not mirror-symmetric)."
    )
    parser.epilog = help_text()
    parser.add_argument("task", choices=TASKS, help="the task to demonstrate")
    parser.add_argument("--out", default=None, help="dataset path (default: data/TASK-teleop.zarr); an existing "
                        "dataset of the same task is appended to")
    parser.add_argument("--mode", default=None, help="spawn mode (push-return, grasp-return: left or right); "
                        "default: drawn from each episode's seed")
    parser.add_argument("--seed", type=int, default=None,
                        help="first episode seed (default: one past the largest seed in the dataset)")
    parser.add_argument("--port", type=int, default=None, help="Meshcat port (default: first free from 7000; 0: any)")
    parser.add_argument("--host", default="localhost",
                        help="interface Meshcat listens on (default: localhost; '*' for all interfaces)")
    parser.add_argument("--no-mirror", action="store_true", help="do not mirror saved push-return demos")


def run(args: argparse.Namespace) -> int:
    import lcdp.envs

    def log(line: str) -> None:
        print(line, flush=True)

    if args.task not in lcdp.envs.TASKS:
        raise ValueError(f"task {args.task!r} is not available in this checkout yet (its scene is not registered; "
                         f"registered tasks: {', '.join(lcdp.envs.TASKS)})")
    spec = lcdp.envs.task_spec(args.task)
    if args.mode is not None and args.mode not in spec.modes:
        raise ValueError(f"--mode {args.mode!r}: {args.task} has modes {', '.join(spec.modes)}")

    from pydrake.geometry import Meshcat, MeshcatParams

    from lcdp.datagen.dataset import DatasetWriter
    from lcdp.teleop.inputs import MeshcatInput
    from lcdp.teleop.mapping import mapping_for
    from lcdp.teleop.mirroring import Mirrorer, mirror_functions, why_not_mirrored
    from lcdp.teleop.session import TeleopSession, next_free_seed
    from lcdp.teleop.status import MeshcatStatus

    out = args.out or f"data/{args.task}-teleop.zarr"
    meta = spec.to_meta()
    meta["images"] = True
    writer = DatasetWriter(out, meta)
    seed = next_free_seed(out, args.seed)

    params = MeshcatParams()
    params.host = args.host
    if args.port is not None:
        params.port = args.port
    try:
        meshcat = Meshcat(params)
    except RuntimeError as err:
        raise ValueError(f"cannot start Meshcat on {args.host}:{args.port}: {err}") from None
    env = lcdp.envs.make(args.task, cameras=True, meshcat=meshcat)
    meshcat.SetCameraPose(*[list(v) for v in VIEWS[args.task]])
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    functions = None if args.no_mirror else mirror_functions(args.task, env.scene)
    mirrorer = Mirrorer(args.task, functions) if functions is not None else None
    reason = "--no-mirror" if args.no_mirror else ("" if functions else why_not_mirrored(args.task))

    source = MeshcatInput(meshcat, args.task)
    status = MeshcatStatus(meshcat, STATUS_LIGHT[args.task])
    log(f"Meshcat: {meshcat.web_url()}")
    log(f"teleop {args.task}: writing to {out} ({writer.n_episodes} episodes there); "
        f"mirroring: {'on' if mirrorer else 'off - ' + reason}")
    log(help_text(args.task))
    session = TeleopSession(args.task, env, writer, source, mapping_for(args.task, env.scene), seed=seed,
                            mode=args.mode, mirrorer=mirrorer, no_mirror_reason=reason, status=status, log=log)
    try:
        session.run()
    finally:
        summary = {"dataset": str(out), "saved_teleop": session.saved_teleop, "saved_mirror": session.saved_mirror,
                   "episodes": session.in_dataset, "step_timing": session.timing.summary()}
        log("summary: " + json.dumps(summary))
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="lcdp teleop")
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
