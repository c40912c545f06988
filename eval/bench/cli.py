"""`lcdp bench {sim,train,policy,gpu}`: one subcommand per benchmark (see lcdp.eval.bench)."""

from __future__ import annotations

import argparse

from lcdp.eval.bench import gpu, policy, sim, train

KINDS = {"sim": sim, "train": train, "policy": policy, "gpu": gpu}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Speed benchmarks: simulation, training and policy speed; the paper-preset checks for a CUDA machine."
    sub = parser.add_subparsers(dest="bench", required=True)
    for name, module in KINDS.items():
        summary = module.__doc__.strip().splitlines()[0].split("`: ", 1)[-1]  # past "`lcdp bench KIND`: "
        module.add_arguments(sub.add_parser(name, help=summary, description=summary))


def run(args: argparse.Namespace) -> int:
    return KINDS[args.bench].run(args)
