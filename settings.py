"""Settings: dataclass fields that are also YAML keys and command-line options, defined once.

A setting is a dataclass field made with `knob(default, help, ...)`. Its metadata holds the help text,
the allowed values (`choices`), whether a command has an option for it (`flag`: True for
`--field-name`, or the option's name) and whatever else the module owning the group reads (e.g. the
sweep's `sweep` key). From the fields come:

    load(cls, values, where)    a mapping (one YAML section) as `cls`: an unknown key is refused, naming
                                it and `where` (the file and section); each value must have its field's
                                type (the one YAML loader: training configs, sweeps, quickstarts)
    read_yaml(path)             a YAML file as a mapping, or one clear line saying what is wrong with it
    add_flags(parser, cls)      one command-line option per field with a flag, its help from the field
    command_flags(values, key)  the options that hand an instance's values on to a command (a sweep's lines)

Type rules (`typed`): a float field takes an integer or a number written as a string (YAML 1.1 reads an
unquoted 1e-3 as one) and holds a float; an int is not a bool; a list field takes a list whose items
have the item type; `X | None` also takes null. Imports no other lcdp module: every layer uses it.
"""

from __future__ import annotations

import argparse
import types
import typing
from dataclasses import MISSING, Field, field, fields
from pathlib import Path
from typing import Any, Callable


class ConfigError(ValueError):
    """A configuration value (from YAML, the command line or a checkpoint) is invalid."""


def knob(default: Any = None, help: str = "", *, flag: bool | str = False,
         choices: tuple | Callable[[], list[str]] | None = None, **meta):
    """A settings field with its documentation: `help`, the allowed values (`choices`: a tuple, checked by
    `check_choices`, or a function giving them for the flag only), `flag` (True: `--field-name`; a string:
    that option name) and any further metadata `meta` its group reads. A list default is copied per instance."""
    metadata = {"help": help, "flag": flag, "choices": choices, **meta}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def default_of(f: Field):
    return f.default_factory() if f.default is MISSING else f.default


def check_choices(cfg) -> None:
    """Every field with a tuple of choices holds one of them."""
    for f in fields(cfg):
        choices = f.metadata.get("choices")
        if isinstance(choices, tuple) and getattr(cfg, f.name) not in choices:
            raise ConfigError(f"{f.name} {getattr(cfg, f.name)!r} is not one of {choices}")


# --- YAML ---------------------------------------------------------------------------------------------

def read_yaml(path: str | Path) -> dict:
    """The mapping a YAML file holds (an empty file: {}); a missing file, bad YAML or a non-mapping is one line."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"{path} is not valid YAML{where}: {getattr(err, 'problem', None) or err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path} is not a text (YAML) file: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    return data


def check_keys(values, known, where: str) -> None:
    """`values` is a mapping whose keys are all in `known`; else one line naming the first stray key and `where`."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(values).__name__}")
    unknown = [key for key in values if key not in known]
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")


def load(cls, values, where: str, /, *, listed: tuple[str, ...] = (), **fixed):
    """`cls(**values)`, each value checked against its field's type. `listed` fields take a value or a
    list of them (an axis: stored as a list of the field's type); `fixed` are passed as they are."""
    check_keys(values, {f.name for f in fields(cls)}, where)
    hints = typing.get_type_hints(cls)
    typed_values = {}
    for key, value in values.items():
        if key in listed and value is not None:
            items = value if isinstance(value, (list, tuple)) else [value]
            hint = _scalar(hints[key])
            typed_values[key] = [typed(hint, v, f"{where}.{key}[{i}]") for i, v in enumerate(items)]
        else:
            typed_values[key] = typed(hints[key], value, f"{where}.{key}")
    return cls(**typed_values, **fixed)


def _options(hint) -> tuple[list, bool]:
    """The non-None types of `hint`, and whether it takes None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        return [t for t in args if t is not type(None)], type(None) in args
    return [hint], False


def _scalar(hint):
    """The item type of an axis: `list[int]` -> int, `int` -> int."""
    kind = _options(hint)[0][0]
    return typing.get_args(kind)[0] if typing.get_origin(kind) is list else kind


def _plain(text: str) -> bool:
    """A string that reads as a number or a boolean once its quotes are gone."""
    if text.strip().lower() in ("true", "false", "yes", "no", "on", "off"):
        return True
    try:
        float(text)
    except ValueError:
        return False
    return True


_WANTED = {int: "int (a whole number)", float: "a number", bool: "true or false", str: "a string"}


def typed(hint, value, where: str):
    """`value` as the field type `hint` asks for (the rules are in the module docstring); anything else is
    one line naming `where`."""
    options, nullable = _options(hint)
    if value is None and nullable:
        return None
    kind = options[0]
    if typing.get_origin(kind) is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        (item,) = typing.get_args(kind)
        return [typed(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if kind is float and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    ok = {bool: (bool,), int: (int,), float: (int, float), str: (str,)}.get(kind)
    if ok is not None and (not isinstance(value, ok) or (kind in (int, float) and isinstance(value, bool))):
        quoted = " (a quoted string: remove the quotes)" if isinstance(value, str) and _plain(value) else ""
        raise ConfigError(f"{where}: expected {_WANTED[kind]}, got {value!r}{quoted}")
    return float(value) if kind is float else value


# --- command line -------------------------------------------------------------------------------------

def flag_fields(cls) -> list[Field]:
    return [f for f in fields(cls) if f.metadata.get("flag")]


def flag_name(f: Field, switch_off: bool = True) -> str:
    """`--field-name` (or the name the metadata gives); a True-by-default switch is `--no-NAME`."""
    name = f.metadata["flag"] if isinstance(f.metadata["flag"], str) else f.name.replace("_", "-")
    return f"--no-{name}" if switch_off and default_of(f) is True else f"--{name}"


def value_type(cls, f: Field) -> type:
    """The type a field's option parses: its annotation without `| None`, the item type for a list."""
    return _scalar(typing.get_type_hints(cls)[f.name])


def add_flags(parser: argparse.ArgumentParser, cls, *, defaults: bool = True) -> None:
    """One option per field of `cls` with a flag. With `defaults`, an option defaults to its field's
    default (shown in the help); without, to None, so only what is given overrides another source. A
    boolean that defaults to False is a switch (`--log-steps`), one that defaults to True a `--no-` switch."""
    for f in flag_fields(cls):
        kind, default, meta = value_type(cls, f), default_of(f), f.metadata
        if kind is bool:
            parser.add_argument(flag_name(f), dest=f.name, action="store_false" if default else "store_true",
                                default=default if defaults else None,
                                help=f"turn off: {meta['help']}" if default else meta["help"])
            continue
        choices = meta.get("choices")
        choices = list(choices() if callable(choices) else choices) if choices else None
        shown = "" if default is None or choices else f" [default: {default}]"
        parser.add_argument(flag_name(f), dest=f.name, type=kind, choices=choices,
                            default=default if defaults else None, metavar=meta.get("metavar"),
                            help=(meta["help"] + shown).replace("%", "%%"))


def command_flags(settings, marker: str, **axis_values) -> tuple[list[str], list[str]]:
    """The options that pass `settings` (a dataclass instance) on to a command, for the fields whose
    metadata `marker` is "always" (always written) or True (written when the value is not the field's
    default); an "axis" field's value comes from `axis_values` (one not there is left out). Returns (always, changed), each in
    field order; a boolean is its switch (`--log-steps`, or `--no-images` for one True by default)."""
    always, changed = [], []
    for f in fields(settings):
        how = f.metadata.get(marker)
        if how not in ("always", True, "axis") or (how == "axis" and f.name not in axis_values):
            continue
        value = axis_values[f.name] if how == "axis" else getattr(settings, f.name)
        if how != "always" and (value is None or value == default_of(f)):
            continue
        if isinstance(value, bool):
            option = [flag_name(f)]
        else:
            option = [flag_name(f, switch_off=False), flag_text(value)]
        (always if how == "always" else changed).extend(option)
    return always, changed


def flag_text(value) -> str:
    """A value as an option's argument: a float with no fraction written as an integer (20.0 -> 20)."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)
