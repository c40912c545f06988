"""`lcdp train`'s command line, generated from the config dataclasses (by `lcdp.settings.add_flags`).

Every field of PolicyConfig / TrainConfig whose `knob(...)` metadata has a `flag` becomes one option:
`--field-name` (or the name the metadata gives), its type from the field's annotation, its choices
and help from the metadata. A boolean that defaults to False is a switch (`--freeze-encoder`); one
that defaults to True is switched off (`--no-embedding-cache`). Every generated option defaults to
None, so only what is given on the command line overrides the YAML / preset / dataclass values.

The options that are not config fields are written out below: --config, --resume, --dry-run,
--threads, --stop-after.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import Field
from pathlib import Path

from .. import settings
from ..settings import flag_name  # noqa: F401 (resume.py names a knob's flag)
from .config import PolicyConfig, RunConfig, TrainConfig

SECTIONS = {"policy": PolicyConfig, "train": TrainConfig}


def flag_fields() -> list[tuple[str, Field]]:
    """(section, field) of every config field that has a flag, in declaration order."""
    return [(section, f) for section, cls in SECTIONS.items() for f in settings.flag_fields(cls)]


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per config field with a flag, each defaulting to None (the YAML / preset / dataclass
    value stands unless the flag is given)."""
    for cls in SECTIONS.values():
        settings.add_flags(parser, cls, defaults=False)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    a = parser.add_argument
    a("--config", help="YAML file with sections policy: and train: (RunConfig.write_yaml writes one)")
    a("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    a("--threads", type=int, help="torch CPU threads (default: torch's choice; 1 is best on a busy machine)")
    a("--stop-after", type=int, help="stop (as if interrupted) after this step; for testing --resume")
    a("--dry-run", action="store_true", help="print parameter counts as one JSON line and exit")


def build_config(args: argparse.Namespace) -> RunConfig:
    """dataclass defaults < preset < --config FILE (or, with --resume, the run's config.json) < flags;
    resolved and validated (a context over MAX_CONTEXT is refused here, before any data is read)."""
    cfg = RunConfig.from_yaml(args.config) if getattr(args, "config", None) else RunConfig()
    if getattr(args, "resume", False) and getattr(args, "out", None) and (Path(args.out) / "config.json").is_file():
        cfg = RunConfig.from_json(Path(args.out) / "config.json")
    for section, f in flag_fields():
        value = getattr(args, f.name, None)
        if value is not None:
            setattr(getattr(cfg, section), f.name, value)
    if getattr(args, "data", None):
        cfg.train.data = str(Path(args.data).absolute())  # stored in the run: --resume works from anywhere
    cfg.train.resume = bool(getattr(args, "resume", False))
    if cfg.train.history == "fixed" and cfg.policy.min_context not in (None, cfg.policy.context):
        print(f"note: --history fixed ignores --min-context {cfg.policy.min_context}", file=sys.stderr)
    return cfg.resolved()
