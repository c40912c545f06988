"""`lcdp datagen TASK --n N --out PATH`: scripted expert demonstrations."""

from __future__ import annotations

import argparse

from lcdp.datagen.generate import generate, print_summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS

    parser.add_argument("task", choices=TASKS.names(lambda task: task.has_expert),
                        help="a registered task with a scripted expert")
    parser.add_argument("--n", type=int, default=48, help="number of successful demos wanted, split evenly over the modes")
    parser.add_argument("--out", default=None, help="dataset path (default: data/TASK.zarr); an existing one is resumed")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--workers", type=int, default=1, help="simulation processes")
    parser.add_argument("--no-images", action="store_true", help="skip the cameras: state-only dataset, much faster")
    parser.add_argument("--execution-noise", type=float, default=0.0, metavar="STD",
                        help="DART: execute the expert's commanded position with correlated noise of this standard "
                             "deviation (m) and record the unperturbed command, so demos show recoveries (default 0)")
    parser.add_argument("--noise-tau", type=float, default=0.5, metavar="S",
                        help="correlation time of --execution-noise (s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    out = args.out or f"data/{args.task}.zarr"
    summary = generate(args.task, args.n, out, seed=args.seed, workers=args.workers,
                       images=not args.no_images, progress=not args.quiet,
                       execution_noise=args.execution_noise, noise_tau=args.noise_tau)
    print_summary(summary)
    return 0
