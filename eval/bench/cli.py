"""`lcdp bench {sim,train,policy,gpu,push-t}`: one subcommand per benchmark (see lcdp.eval.bench)."""

from __future__ import annotations

import argparse

from lcdp.eval.bench import gpu, policy, push_t, sim, train

KINDS = {"sim": sim, "train": train, "policy": policy, "gpu": gpu, "push-t": push_t}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Benchmarks: simulation, training and policy speed; the paper-preset checks for a CUDA machine; "
                          "whether push-T policies still learn.")
    sub = parser.add_subparsers(dest="bench", required=True)
    for name, module in KINDS.items():
        summary = module.__doc__.strip().splitlines()[0].split("`: ", 1)[-1]  # past "`lcdp bench KIND`: "
        module.add_arguments(sub.add_parser(name, help=summary, description=summary))


def run(args: argparse.Namespace) -> int:
    return KINDS[args.bench].run(args)
