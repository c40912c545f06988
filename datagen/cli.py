"""`lcdp datagen TASK --n N --out PATH`: scripted expert demonstrations (the options: datagen/settings.py)."""

from __future__ import annotations

import argparse

from lcdp.datagen import settings as datagen_settings
from lcdp.datagen.generate import generate, print_summary
from lcdp.settings import add_flags, default_of, flag_fields


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS

    parser.add_argument("task", choices=TASKS.names(lambda task: task.has_expert),
                        help="a registered task with a scripted expert")
    parser.add_argument("--out", default=None, help="dataset path (default: data/TASK.zarr); an existing one is resumed")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_flags(parser, datagen_settings.DatagenSettings)


def settings_of(args: argparse.Namespace) -> datagen_settings.DatagenSettings:
    """The datagen settings the command line gave (their defaults where `args` lacks them)."""
    cls = datagen_settings.DatagenSettings
    return cls(**{f.name: getattr(args, f.name, default_of(f)) for f in flag_fields(cls)})


def run(args: argparse.Namespace) -> int:
    out = args.out or f"data/{args.task}.zarr"
    settings = settings_of(args)
    summary = generate(args.task, settings.n, out, progress=not args.quiet,
                       **datagen_settings.generate_options(settings))
    print_summary(summary)
    return 0
