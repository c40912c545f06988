"""A sweep's grid: its YAML config, the cells it expands to, and the chains between them.

A cell is one training run (one `RunConfig`, OUT/cells/NAME/train) and its evaluations (one per
past-token verification K: OUT/cells/NAME/eval, OUT/cells/NAME/eval-verifyK). The axes (a value or a
list each; one cell per combination): data scale `data.n`, and under `train:` `arch`, `obs`,
`context`, `history`, `past` and `seeds`; `eval.verify` gives the evaluations of every cell.

`groups:` (optional) splits the grid into named groups of cells, each the `train:` grid with some of
its keys replaced (`policy:` and `train:` are merged instead) plus these of its own:
    verify:              the group's past-token verification axis (default: eval.verify)
    evaluate:            false: train only (an encoder stage nothing reports on)
    encoder_from:        GROUP (or one cell's NAME): every cell of this group takes its observation
                         encoder from that group's cell with the same data scale (and seed, when the
                         group has several) and freezes it (`--encoder-from ... --freeze-encoder`, so its
                         embeddings are cached once); the source cell trains first
    encoder_checkpoint:  which of the source's checkpoints: `latest` (default: its last step, the EMA
                         weights `lcdp train` ended with; the source need not be evaluated) or `best`
                         (the checkpoint its evaluation without verification scored highest, the paper's
                         "best short-context policy"; the source is then evaluated before its users train)
Without `groups:` the `train:` grid is the one group (its cells' names carry no group prefix).

The other sections are settings dataclasses, documented by their fields' help: `data:` is a
`DatagenSettings` (datagen/settings.py; `n` an axis), `eval:` an `EvalSettings` (eval/settings.py; the
fields marked as sweep keys, `verify` an axis). Every section is read by the one loader
(`lcdp.settings.load`): an unknown key or a value of the wrong type is one line naming it and the file.
"""

from __future__ import annotations

import dataclasses
import itertools
import typing
from dataclasses import InitVar, dataclass, field
from pathlib import Path

from lcdp.datagen import settings as datagen_settings
from lcdp.datagen.settings import DatagenSettings
from lcdp.eval import settings as eval_settings
from lcdp.eval.settings import DEFAULT_SELECT_TRIALS, EvalSettings
from lcdp.policy.config import MAX_CONTEXT, PolicyConfig, RunConfig, TrainConfig, parse_past
from lcdp.settings import check_keys, load, read_yaml, typed


def _as_list(value) -> list:
    return list(value) if isinstance(value, (list, tuple)) else [value]


# Fields of the training config that the grid itself sets for each cell.
_SET_BY_GRID = {"policy": {"arch", "obs", "context"},
                "train": {"task", "data", "out", "history", "seed", "resume"}}
_AXES = ("arch", "obs", "context", "history", "seeds", "past")


@dataclass
class TrainGrid:
    """The training axes and what every cell shares: `policy` / `train` hold PolicyConfig / TrainConfig
    fields (the dataclass defaults for the rest). `past` as an axis: None takes `policy.past` (full)."""

    arch: list[str] = field(default_factory=lambda: ["unet_xattn"])
    obs: list[str] = field(default_factory=lambda: ["image"])
    context: list[int] = field(default_factory=lambda: [4])
    history: list[str] = field(default_factory=lambda: ["fixed"])
    seeds: list[int] = field(default_factory=lambda: [0])
    past: list[str] | None = None
    policy: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)
    threads: int | None = None
    where: InitVar[str] = "sweep: train"  # the file and section, for the errors

    def __post_init__(self, where: str):
        for section, cls in (("policy", PolicyConfig), ("train", TrainConfig)):
            setattr(self, section, _config_fields(cls, getattr(self, section), f"{where}.{section}"))
        if self.past is not None and "past" in self.policy:
            raise ValueError("sweep train: `past` is an axis here; remove train.policy.past")


def _config_fields(cls, values, where: str) -> dict:
    """`values` checked against the fields of `cls` (by the one loader's rules, lcdp.settings): a known
    name, not one the grid sets, a value of the field's type."""
    section = where.rpartition(".")[2]
    check_keys(values, {f.name for f in dataclasses.fields(cls)}, where)
    hints = typing.get_type_hints(cls)
    for name in values:
        if name in _SET_BY_GRID[section]:
            raise ValueError(f"{where}.{name} is set by the sweep for each cell (an axis, or the cell's "
                             "data, folder, history or seed)")
    return {name: typed(hints[name], value, f"{where}.{name}") for name, value in values.items()}


@dataclass
class Group:
    """One group of cells: its training grid, verification axis, whether it is evaluated, and where its
    encoder comes from (see the module docstring)."""

    name: str | None
    grid: TrainGrid
    verify: list[int]
    evaluate: bool = True
    encoder_from: str | None = None
    encoder_checkpoint: str = "latest"


_GROUP_KEYS = {"verify", "evaluate", "encoder_from", "encoder_checkpoint"}

# Keys of older sweep files, and where their settings go now.
_MOVED = {
    "train": (("extra", "preset", "steps", "batch_size", "min_context"),
              "training settings are PolicyConfig / TrainConfig fields under train.policy / train.train, "
              "e.g. train: {policy: {preset: tiny}, train: {steps: 2000, lr: 1.0e-3}}"),
    "eval": (("extra",), "the evaluated policies' torch device is eval.device"),
}


def _build(klass, values: dict, section: str, listed, source: str = "sweep"):
    """A section of the sweep file as `klass`, by the one loader (lcdp.settings.load); `listed` are its axes."""
    values = dict(values or {})
    old_keys, where_now = _MOVED.get(section, ((), ""))
    moved = sorted(set(values) & set(old_keys) - {f.name for f in dataclasses.fields(klass)})
    if moved:
        raise ValueError(f"sweep {section}: {moved} are no longer sweep keys; {where_now}")
    return load(klass, values, f"{source}: {section}", listed=tuple(listed), where=f"{source}: {section}")


def _settings_section(cls, values, where: str, keys: list[str], axes: tuple[str, ...]):
    """A settings dataclass from its section: only `keys`, by the one loader; an axis is a list (its
    default alone when the section does not set it)."""
    values = dict(values or {})
    check_keys(values, keys, where)
    section = load(cls, values, where, listed=axes)
    for name in axes:
        if name not in values:
            setattr(section, name, [getattr(section, name)])
    return section


def _data_section(values, source: str) -> DatagenSettings:
    """The sweep's `data:` section: the `DatagenSettings` fields marked as sweep keys (datagen/settings.py)."""
    cls = datagen_settings.DatagenSettings
    return _settings_section(cls, values, f"{source}: data", datagen_settings.sweep_keys(cls), ("n",))


def _eval_section(values, source: str) -> EvalSettings:
    """The sweep's `eval:` section: the `EvalSettings` fields marked as sweep keys (eval/settings.py).
    `select_trials` unset (or null) with `checkpoints: all` is DEFAULT_SELECT_TRIALS; with `latest`, 0."""
    cls = eval_settings.EvalSettings
    values = dict(values or {})
    keys = eval_settings.sweep_keys(cls)
    old_keys, where_now = _MOVED["eval"]
    if set(values) & set(old_keys) - set(keys):
        raise ValueError(f"sweep eval: {sorted(set(values) & set(old_keys))} are no longer sweep keys; {where_now}")
    check_keys(values, keys, f"{source}: eval")
    chosen = values.pop("select_trials", None)
    if chosen is not None and (typed(int, chosen, f"{source}: eval.select_trials") < 0):
        raise ValueError(f"eval.select_trials must be a whole number >= 0, got {chosen!r}")
    section = _settings_section(cls, values, f"{source}: eval", keys, eval_settings.axes(cls))
    if section.checkpoints != "all":
        section.select_trials = 0
    else:
        section.select_trials = DEFAULT_SELECT_TRIALS if chosen is None else chosen
    return section


def _group(name: str, values, base: dict, eval_grid: EvalSettings, source: str) -> Group:
    if not isinstance(values, dict):
        raise ValueError(f"sweep group {name!r}: expected a mapping, got {type(values).__name__}")
    if not name.replace("_", "").isalnum():
        raise ValueError(f"sweep group {name!r}: a group name is letters, digits and _ (it starts its cells' names)")
    grid = {k: v for k, v in values.items() if k not in _GROUP_KEYS}
    merged = {**base, **grid}
    for section in ("policy", "train"):
        merged[section] = {**(base.get(section) or {}), **(grid.get(section) or {})}
    if "past" in grid:
        merged["policy"].pop("past", None)
    where = f"{source}: groups.{name}"
    group = Group(name, _build(TrainGrid, merged, f"groups.{name}", _AXES, source),
                  verify=[typed(int, k, f"{where}.verify") for k in _as_list(values.get("verify", eval_grid.verify))],
                  evaluate=typed(bool, values.get("evaluate", True), f"{where}.evaluate"),
                  encoder_from=values.get("encoder_from"),
                  encoder_checkpoint=values.get("encoder_checkpoint", "latest"))
    if group.encoder_checkpoint not in ("latest", "best"):
        raise ValueError(f"sweep group {name!r}: encoder_checkpoint must be `latest` or `best`")
    return group


def _claims(values) -> list:
    """The sweep's `claims:` (a list of Claim mappings, README "How sure the numbers are")."""
    from lcdp.eval.experiments.claims import Claim

    if values is None:
        return []
    if not isinstance(values, list) or not all(isinstance(v, dict) for v in values):
        raise ValueError("sweep `claims` must be a list of mappings (cell, metric, says, ...)")
    try:
        return [Claim(**v) for v in values]
    except TypeError as err:
        raise ValueError(f"sweep claims: {err}") from None


@dataclass
class SweepConfig:
    task: str
    out: str
    data: DatagenSettings = field(default_factory=lambda: _data_section({}, "sweep"))
    train: TrainGrid = field(default_factory=TrainGrid)
    eval: EvalSettings = field(default_factory=lambda: _eval_section({}, "sweep"))
    jobs: int = 1
    groups: list[Group] | None = None  # None: `train` is the one group
    claims: list = field(default_factory=list)  # lcdp.eval.experiments.claims.Claim: judged on the results
    # settings a command changed after reading the file (key as in the file -> value), recorded with the run
    overrides: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict, source: str = "sweep") -> "SweepConfig":
        """The sweep a mapping describes (`source`: where it comes from, for the errors)."""
        check_keys(d, {"task", "out", "data", "train", "eval", "jobs", "groups", "claims"}, source)
        if "task" not in d or "out" not in d:
            raise ValueError(f"{source}: a sweep config needs `task` and `out`")
        from lcdp.envs import get_task

        get_task(d["task"])  # an unknown task fails here, listing the known ones
        eval_grid = _eval_section(d.get("eval"), source)
        groups = d.get("groups")
        if groups is not None and (not isinstance(groups, dict) or not groups):
            raise ValueError("sweep `groups` must be a mapping of group names to their settings")
        config = cls(task=d["task"], out=str(d["out"]), data=_data_section(d.get("data"), source),
                     train=_build(TrainGrid, d.get("train"), "train", _AXES, source), eval=eval_grid,
                     jobs=typed(int, d.get("jobs", 1), f"{source}: jobs"),
                     groups=[_group(str(k), v, dict(d.get("train") or {}), eval_grid, source) for k, v in groups.items()]
                     if groups else None, claims=_claims(d.get("claims")))
        config.validate()
        return config

    @classmethod
    def load(cls, path: str | Path) -> "SweepConfig":
        return cls.from_dict(read_yaml(path), str(path))

    def all_groups(self) -> list[Group]:
        return self.groups or [Group(None, self.train, list(self.eval.verify))]

    def validate(self) -> None:
        """Every cell's training config is valid and every chain resolves, before anything runs."""
        if self.jobs < 1:
            raise ValueError("jobs must be at least 1")
        if self.eval.checkpoints not in eval_settings.CHECKPOINTS:
            raise ValueError("eval.checkpoints must be `all` or `latest`")
        if isinstance(self.eval.select_trials, bool) or not isinstance(self.eval.select_trials, int) or \
                self.eval.select_trials < 0:
            raise ValueError(f"eval.select_trials must be a whole number >= 0, got {self.eval.select_trials!r}")
        for group in self.all_groups():
            if any(k != 0 and k < 2 for k in group.verify):
                raise ValueError(f"verify {group.verify}: K is 0 (off) or at least 2 samples")
        expanded = cells(self)  # resolves encoder_from, refuses cycles
        for cell in expanded:
            run_config = cell_run_config(self, cell)
            run_config.policy.resolved()
            run_config.train.validate()
        by_name = {c.name: c for c in expanded}
        for cell in expanded:
            if cell.encoder_from:
                _check_encoder_source(self, cell, by_name[cell.encoder_from])


@dataclass(frozen=True)
class Cell:
    task: str
    data: int
    arch: str
    obs: str
    context: int
    history: str
    seed: int
    past: str | None = None  # the cell's past-action prediction when `past` is an axis (resolved)
    group: str | None = None
    verify: int = 0  # past-token verification K of this evaluation
    evaluate: bool = True
    encoder_from: str | None = None  # the name of the cell whose encoder it freezes
    encoder_checkpoint: str = "latest"

    @property
    def name(self) -> str:
        """The training run's name (cells differing only in `verify` share it)."""
        past = "" if self.past is None else "-p" + self.past.replace(":", "")
        group = f"{self.group}-" if self.group else ""
        return f"{group}n{self.data}-{self.arch}-{self.obs}-T{self.context}-{self.history}-s{self.seed}{past}"

    @property
    def eval_name(self) -> str:
        return "eval" if self.verify == 0 else f"eval-verify{self.verify}"

    @property
    def label(self) -> str:
        return self.name + (f" verify {self.verify}" if self.verify else "")


def resolved_past(past: str, context: int) -> str:
    """`short:K` for a context within K predicts all of its past actions: `full`."""
    return "full" if past != "full" and context <= parse_past(past, MAX_CONTEXT) else past


def _group_cells(config: SweepConfig, group: Group) -> list[Cell]:
    t = group.grid
    pasts = t.past if t.past is not None else [None]
    verify = group.verify if group.evaluate else [0]
    out = []
    for n, arch, obs, context, history, seed, past, k in itertools.product(
            config.data.n, t.arch, t.obs, t.context, t.history, t.seeds, pasts, verify):
        out.append(Cell(config.task, n, arch, obs, context, history, seed,
                        None if past is None else resolved_past(str(past), context), group.name, int(k),
                        group.evaluate, None, group.encoder_checkpoint))
    return list(dict.fromkeys(out))  # a `short:K` within K and `full` are one cell


def _source_for(cell: Cell, ref: str, by_group: dict[str, list[Cell]], names: dict[str, Cell]) -> str:
    """The name of the cell whose encoder `cell` takes (`ref`: a group, or one cell's name)."""
    if ref in by_group:
        pool = [c for c in by_group[ref] if c.data == cell.data]
        if len({c.name for c in pool}) > 1:
            pool = [c for c in pool if c.seed == cell.seed]
        found = sorted({c.name for c in pool})
        if len(found) != 1:
            raise ValueError(f"cell {cell.name}: encoder_from {ref!r} must match one cell with data {cell.data} "
                             f"(and seed {cell.seed}); it matches {found or 'none'}")
        return found[0]
    if ref in names:
        return ref
    raise ValueError(f"cell {cell.name}: encoder_from {ref!r} is neither a group ({sorted(by_group)}) nor a cell")


def cells(config: SweepConfig) -> list[Cell]:
    """Every evaluation cell of the grid (a training run with several `verify` values gives several), its
    encoder source resolved, sources before the cells that use them."""
    groups = config.all_groups()
    by_group = {g.name: _group_cells(config, g) for g in groups}
    names = {c.name: c for cs in by_group.values() for c in cs}
    out = []
    for group in groups:
        for cell in by_group[group.name]:
            if group.encoder_from is not None:
                cell = dataclasses.replace(cell, encoder_from=_source_for(cell, str(group.encoder_from), by_group, names))
            out.append(cell)
    return ordered(out)


def ordered(cells_: list[Cell]) -> list[Cell]:
    """`cells_` with every encoder source before its users (otherwise in grid order); a cycle is refused."""
    by_name: dict[str, list[Cell]] = {}
    for c in cells_:
        by_name.setdefault(c.name, []).append(c)
    done: list[str] = []
    state: dict[str, str] = {}

    def visit(name: str, path: list[str]) -> None:
        if state.get(name) == "done":
            return
        if state.get(name) == "visiting":
            raise ValueError(f"encoder_from chain has a cycle: {' -> '.join(path + [name])}")
        if name not in by_name:
            raise ValueError(f"encoder_from {name!r} names no cell of this sweep")
        state[name] = "visiting"
        source = by_name[name][0].encoder_from
        if source:
            visit(source, path + [name])
        state[name] = "done"
        done.append(name)

    for name in by_name:
        visit(name, [])
    return [c for name in done for c in by_name[name]]


def dataset_path(config: SweepConfig, n: int) -> Path:
    return Path(config.out) / "data" / f"{config.task}-n{n}.zarr"


def cell_folder(config: SweepConfig, cell: Cell) -> Path:
    return Path(config.out) / "cells" / cell.name


def _group_of(config: SweepConfig, cell: Cell) -> Group:
    return next(g for g in config.all_groups() if g.name == cell.group)


def encoder_source(config: SweepConfig, source: Cell, which: str) -> Path:
    """The source cell's checkpoint a chained cell takes its encoder from (see the module docstring):
    `latest`, or `best`, the one its evaluation named (which must exist by then)."""
    checkpoints = cell_folder(config, source) / "train" / "checkpoints"
    if which == "latest":
        return checkpoints / "latest"
    import json

    summary = cell_folder(config, source) / "eval" / "summary.json"
    if not summary.is_file():
        raise ValueError(f"cell {source.name} has not been evaluated ({summary} is missing): its best checkpoint "
                         "is not known yet; run its line of the sweep first")
    data = json.loads(summary.read_text())
    return checkpoints / data.get("best", data.get("policy"))


def cell_run_config(config: SweepConfig, cell: Cell, encoder: Path | None = None) -> RunConfig:
    """The cell's training config: the group's shared fields, then the cell's axes, data and folder; a
    chained cell's encoder comes from `encoder` (default: the source's `latest` checkpoint path)."""
    t = _group_of(config, cell).grid
    policy = {**t.policy, "arch": cell.arch, "obs": cell.obs, "context": cell.context}
    policy["past"] = cell.past if cell.past is not None else resolved_past(policy.get("past", "full"), cell.context)
    if cell.history == "fixed":
        policy.pop("min_context", None)
    train = {**t.train, "data": str(dataset_path(config, cell.data)), "history": cell.history,
             "seed": cell.seed, "out": str(cell_folder(config, cell) / "train")}
    if cell.encoder_from:
        if "encoder_from" in t.train or "freeze_encoder" in t.train:
            raise ValueError(f"cell {cell.name}: its group's encoder_from sets train.encoder_from / freeze_encoder")
        latest = Path(config.out) / "cells" / cell.encoder_from / "train" / "checkpoints" / "latest"
        train.update(encoder_from=str(encoder or latest), freeze_encoder=True)
    return RunConfig.from_dict({"policy": policy, "train": train}, f"sweep cell {cell.name}")


def _check_encoder_source(config: SweepConfig, cell: Cell, source: Cell) -> None:
    """A frozen encoder must come from an image cell whose encoder has this cell's shape."""
    if cell.obs != "image" or source.obs != "image":
        raise ValueError(f"cell {cell.name}: encoder_from needs image policies on both sides "
                         f"({cell.obs} from {source.obs})")
    mine, theirs = (cell_run_config(config, c).policy.resolved() for c in (cell, source))
    for knob in ("resnet_width", "keypoints", "feature_dim", "crop_shape"):
        if getattr(mine, knob) != getattr(theirs, knob):
            raise ValueError(f"cell {cell.name}: its encoder's {knob} {getattr(mine, knob)} differs from that of "
                             f"{source.name} ({getattr(theirs, knob)}), whose encoder it takes")
    if cell.encoder_checkpoint == "best" and (not source.evaluate or 0 not in _group_of(config, source).verify):
        raise ValueError(f"cell {cell.name}: encoder_checkpoint best needs {source.name} evaluated without "
                         "verification (its group has evaluate: false, or no verify 0); use `latest`")
