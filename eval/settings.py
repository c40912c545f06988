"""How evaluations run: `EvalSettings`, the one definition of every evaluation setting.

Each field is a `knob` (lcdp/settings.py). From these fields come the `lcdp eval TASK` options and their
help (`flag`), the keys of a sweep's `eval:` section, which quickstart YAMLs use too (`sweep`), and the
`lcdp eval` command line a sweep runs for each cell (`sweep_flags`). `sweep` is one of:
    "always"   a sweep key, always written on the cell's command line
    True       a sweep key, written when it differs from `lcdp eval`'s default
    "axis"     a sweep key taking a value or a list: one evaluation of every cell per value
    "own"      a sweep key with no `lcdp eval` option (the sweep turns it into the command itself)
A field without `sweep` is an `lcdp eval` option only. Adding an evaluation option is adding a field
here (and, when `EvalConfig` or `PolicySpec` should hold it, a field of the same name there).

The options that choose the policy and the output (--ckpt, --policy, --out, --resume, --shard, --ray,
--quiet) are written out in eval/cli.py.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from lcdp.settings import command_flags, knob

# Trial seeds start here by default: datagen's default seeds count up from 0, so the two never meet
# for datasets under a million episodes.
DEFAULT_TRIAL_SEED = 1_000_000
DEFAULT_SELECT_TRIALS = 50  # a sweep's selection trials per run with `checkpoints: all` (unless select_trials)
CHECKPOINTS = ("all", "latest")


@dataclass
class EvalSettings:
    """The settings of an evaluation (see the module docstring); a sweep's `eval:` section is one."""

    policy_timeout: float = knob(30.0, "remote policies: seconds the server may take to connect or to answer one "
                                       "request", flag=True)
    trials: int = knob(200, "trials to run (memory tasks: half per spawn side)", flag=True, sweep="always")
    seed: int = knob(DEFAULT_TRIAL_SEED, "first trial seed (disjoint from datagen's)", flag=True)
    workers: int = knob(1, "simulation processes (spawned)", flag=True, sweep="always")
    context: int | None = knob(None, "context length to run (variable-history checkpoints)", flag=True)
    n_action_steps: int | None = knob(None, "actions executed per replanning (default: the checkpoint's, 8)",
                                      flag=True)
    videos: int = knob(0, "write videos of the first K trials", flag=True)
    meshcat_html: int = knob(0, "write Meshcat recordings of the first K trials", flag=True)
    time_limit: float | None = knob(None, "end trials earlier than the task's limit (quick checks only; recorded "
                                          "in the summary)", flag=True, sweep=True)
    batch: int = knob(1, "checkpoint policies: trials each worker runs side by side, sampled in one denoiser batch",
                      flag=True, sweep=True)
    verify: int = knob(0, "past-token verification: sample K chunks, keep the best match (sweep: K per "
                          "evaluation, a value or a list; 0: off)", flag=True, sweep="axis")
    select_trials: int | None = knob(
        0, "--ckpt RUN: choose the checkpoint on K selection trials (seeds disjoint from the reporting ones) and "
        "evaluate only the chosen one on --trials; without it the best of a run's checkpoints is chosen on the "
        "trials it is reported on, and marked so (sweep: with checkpoints all, unset or null means "
        f"{DEFAULT_SELECT_TRIALS}, 0 the best on its own trials)", flag=True, sweep=True, metavar="K")
    device: str = knob("cpu", "torch device of the policy", flag=True, sweep=True)
    threads: int = knob(1, "torch threads per process (0: torch's default)", flag=True)
    log_steps: bool = knob(False, "write each trial's per-step log (state, proprio, actions at the policy rate) to "
                                  "OUT/steps/ (lcdp.eval.steps.load(OUT, trial))", flag=True)
    checkpoints: str = knob("all", "sweep: which of each run's checkpoints are evaluated: all (one chosen on "
                                   "selection trials, see select_trials) or latest", sweep="own", choices=CHECKPOINTS)


def sweep_keys(cls=None) -> list[str]:
    """The keys of a sweep's `eval:` section."""
    return [f.name for f in fields(cls or EvalSettings) if f.metadata.get("sweep")]


def axes(cls=None) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls or EvalSettings) if f.metadata.get("sweep") == "axis")


def sweep_flags(settings: EvalSettings, **axis_values) -> tuple[list[str], list[str]]:
    """The `lcdp eval` options of one sweep evaluation, from its settings and the cell's axis values
    (`verify=K`): (those always written, those that differ from `lcdp eval`'s defaults)."""
    return command_flags(settings, "sweep", **axis_values)
