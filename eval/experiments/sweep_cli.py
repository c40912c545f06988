"""`lcdp sweep CONFIG.yaml`: the command line of a sweep (eval/experiments/sweep.py says what a sweep
is and how its config reads). Apart from the sweep machinery so that the local runner (sweep.py) and
the Ray runner (ray_sweep.py) both sit below the command that chooses between them."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lcdp.eval.experiments import sweep
from lcdp.eval.experiments.sweep import SweepConfig, collect, print_commands, run_sweep, run_unit, units


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = sweep.__doc__.split("\n\n")[0]
    parser.add_argument("config", help="sweep YAML (see eval/experiments/sweeps/ for the paper's grids)")
    parser.add_argument("--out", default=None, help="override the config's output folder")
    parser.add_argument("--print-commands", action="store_true", help="print the shell lines instead of running")
    parser.add_argument("--cell", default=None,
                        help="run only this training run (a cell's name) and its evaluations; its encoder source must be done")
    parser.add_argument("--collect", action="store_true", help="gather finished cells into the table and plots")
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help="run the cells as Ray tasks on the cluster at ADDRESS (HOST:PORT or `auto`), or on a "
                        "private local Ray instance without one (`jobs` is then not used)")


def run(args: argparse.Namespace) -> int:
    try:
        config = SweepConfig.load(args.config)
    except (OSError, ValueError) as err:
        where = "" if str(args.config) in str(err) else f"{args.config}: "  # the loader's errors name the file
        print(f"lcdp sweep: error: {where}{err}", file=sys.stderr)
        return 2
    if args.out:
        config.out = config.overrides["out"] = args.out
    if args.print_commands:
        print("\n".join(print_commands(config, args.config)))
        return 0
    if args.cell:
        unit = units(config).get(args.cell)
        if unit is None:
            print(f"lcdp sweep: error: --cell {args.cell}: no such cell; cells: {', '.join(units(config))}",
                  file=sys.stderr)
            return 2
        try:
            run_unit(config, unit, f"sweep: {args.cell}")
        except ValueError as err:  # its source is not done, or its best checkpoint is not known yet
            print(f"lcdp sweep: error: --cell {args.cell}: {err}", file=sys.stderr)
            return 2
        return 0
    if args.collect:
        table = collect(config)
    elif args.ray is not None:
        from lcdp.eval.experiments.ray_sweep import run_sweep_ray

        table = run_sweep_ray(config, args.ray)
    else:
        table = run_sweep(config)
    print((Path(config.out) / "results.md").read_text())
    print(f"results: {Path(config.out) / 'results.json'}, plot: {Path(config.out) / 'success_vs_context.png'}")
    print(json.dumps(table))
    return 0
