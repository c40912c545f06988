"""`lcdp eval TASK --ckpt PATH | --policy expert [--ray [ADDRESS]]`, and `lcdp eval merge OUT SHARD...`.

One subcommand per registered task (plugins included), all sharing the evaluation options, and
`merge`. Building the parser reads the registry only (no Drake, no torch).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields, replace
from pathlib import Path

from lcdp.eval import settings as eval_settings
from lcdp.eval.config import EvalConfig, PolicySpec
from lcdp.eval.settings import EvalSettings
from lcdp.settings import add_flags, default_of, flag_fields


def _evaluation_options() -> argparse.ArgumentParser:
    """The options of `lcdp eval TASK` (a parent parser shared by every task's subcommand): those that
    choose the policy and the output, then one per `EvalSettings` field (eval/settings.py)."""
    parser = argparse.ArgumentParser(add_help=False)
    a = parser.add_argument
    a("--ckpt", help="a checkpoint folder, or a run folder: every checkpoint it saved")
    a("--policy", default=None, metavar="{checkpoint,expert,py:MODULE:FACTORY,remote:HOST:PORT}",
      help="`expert` scores the scripted expert through the same path; `py:MODULE:FACTORY` a Python policy "
      "FACTORY() builds (reset(), act(obs) -> action chunk); `remote:HOST:PORT` a policy server speaking "
      "lcdp's wire protocol (README: Benchmark your own policy). Default: checkpoint")
    a("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
      help="run the trials as Ray tasks: on the cluster at ADDRESS (HOST:PORT, or `auto` for the one "
      "`ray start` runs here), or on a private local Ray instance without one; the cluster's CPUs "
      "decide how many run at once (--workers is not used)")
    a("--out", default=None, help="output folder (default: runs/eval/TASK-POLICY)")
    a("--resume", action="store_true", help="run only the trials not yet recorded in --out")
    a("--shard", default="0/1", help="run the slice i/n of the trials (by trial index)")
    a("--quiet", action="store_true", help="no progress bars")
    add_flags(parser, eval_settings.EvalSettings)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lcdp.envs import TASKS

    parser.description = (
        "Evaluate a checkpoint (or a training run's checkpoints, or the scripted expert) in simulation. "
        "Memory tasks run half the trials per spawn side. `lcdp eval merge OUT SHARD...` combines shards. "
        "`lcdp eval TASK --help` for the options."
    )
    sub = parser.add_subparsers(dest="command", required=True, title="tasks, and merge")
    common = _evaluation_options()
    for name in TASKS.names():
        task = TASKS[name]
        about = f"Evaluate a policy on {name}" + (f": {task.description}." if task.description else ".")
        sub.add_parser(name, parents=[common], help=(task.description or about).replace("%", "%%"),
                       description=about).set_defaults(task=name)
    merge = sub.add_parser("merge", help="combine the trial records of shards into one evaluation",
                           description="Combine the trial records of shards (eval folders or trials*.jsonl "
                           "files of one task) into OUT/trials.jsonl and OUT/summary.json.")
    merge.add_argument("out", metavar="OUT", help="output folder of the merged evaluation")
    merge.add_argument("shards", metavar="SHARD", nargs="+", help="an eval folder or a trials*.jsonl file")


def parse_shard(text: str) -> tuple[int, int]:
    i, _, n = text.partition("/")
    try:
        return int(i), int(n or 1)
    except ValueError:
        raise ValueError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None


def settings_of(args: argparse.Namespace) -> EvalSettings:
    """The evaluation settings the command line gave (their defaults where it gave none, or where `args`
    lacks them: a namespace built by hand)."""
    cls = eval_settings.EvalSettings
    return cls(**{f.name: getattr(args, f.name, default_of(f)) for f in flag_fields(cls)})


def _held_by(cls, settings: EvalSettings) -> dict:
    """The settings that `cls` (EvalConfig, PolicySpec) holds as fields of the same name."""
    names = {f.name for f in fields(cls)}
    return {f.name: getattr(settings, f.name) for f in fields(settings) if f.name in names}


def policy_specs(args: argparse.Namespace, skipped: list[str] | None = None) -> list[PolicySpec]:
    """The expert, or every checkpoint `--ckpt` names (one folder, or the checkpoints a run saved).
    With a `skipped` list, a run's unreadable checkpoints are left out and their errors added to it."""
    settings = settings_of(args)
    if (args.policy or "checkpoint") != "checkpoint":
        return [PolicySpec.parse(args.policy, timeout=settings.policy_timeout)]
    if not args.ckpt:
        raise ValueError("pass --ckpt PATH (a checkpoint or a training run), or --policy expert")
    from lcdp.policy.checkpoint import list_checkpoints

    held = _held_by(PolicySpec, settings)  # device, context, n_action_steps, verify
    specs = [PolicySpec(kind="checkpoint", ckpt=str(ckpt), **held) for ckpt in list_checkpoints(args.ckpt, skipped)]
    if not specs:
        raise ValueError(f"--ckpt {args.ckpt}: no readable checkpoint ({'; '.join(skipped or [])})")
    return specs


def eval_configs(args: argparse.Namespace, skipped: list[str] | None = None) -> tuple[Path, list[EvalConfig]]:
    """The output folder and one EvalConfig per policy (a run's checkpoints each get a subfolder)."""
    specs = policy_specs(args, skipped)
    name = Path(args.ckpt).name if specs[0].kind == "checkpoint" else specs[0].name
    out = Path(args.out) if args.out else Path("runs/eval") / f"{args.task}-{name}"
    shard = parse_shard(args.shard)
    alone = len(specs) + len(skipped or []) == 1  # one checkpoint: its records in OUT itself
    held = _held_by(EvalConfig, settings_of(args))
    configs = [EvalConfig(task=args.task, policy=spec, out=str(out if alone else out / spec.name), resume=args.resume,
                          shard=shard, progress=not args.quiet, **held)
               for spec in specs]
    return out, configs


def _pool(args: argparse.Namespace):
    """Where the trials run: Ray tasks with --ray, else the local process pool."""
    if args.ray is not None:
        from lcdp.eval.ray_backend import RayPool

        return RayPool(args.ray, device=args.device, progress=not args.quiet)
    from lcdp.eval.workers import make_pool

    return make_pool(args.workers)


def _merge(args: argparse.Namespace) -> int:
    from lcdp.eval.merge import merge
    from lcdp.eval.metrics import markdown_table

    summary = merge(args.out, args.shards)
    print(markdown_table(summary))
    print(json.dumps(summary))
    return 0


def _check_selection(args: argparse.Namespace) -> None:
    if args.select_trials < 0:
        raise ValueError(f"--select-trials must be >= 0, got {args.select_trials}")
    if args.select_trials and parse_shard(args.shard)[1] > 1:
        raise ValueError("--select-trials chooses on all the selection trials at once: it cannot run as a --shard")


def _evaluate_all(args, configs: list[EvalConfig], out: Path, skipped: list[str]) -> tuple[list[dict], dict | None]:
    """Run every evaluation (or choose one on selection trials, then report it): the summaries, and the
    selected one. A bad checkpoint of several is skipped (added to `skipped`); StopEvaluation passes on,
    its `running` attribute the folder it stopped in."""
    from lcdp.eval.evaluate import evaluate, lock_evaluation
    from lcdp.eval.metrics import markdown_table
    from lcdp.eval.runner import StopEvaluation
    from lcdp.policy.checkpoint import CheckpointError

    # refuse a second evaluation into these folders before any worker starts; a run's checkpoints are
    # locked through the run's folder (each checkpoint's own folder is made only if it is evaluated)
    locks = [lock_evaluation(configs[0] if len(configs) == 1 else replace(configs[0], out=out))] if configs else []
    pool = _pool(args)
    running = [out]  # the folder of the evaluation under way

    def evaluate_one(config):
        running.append(config.out)
        try:
            summary = evaluate(config, pool)
        except CheckpointError as err:
            if len(configs) + len(skipped) == 1:
                raise
            skipped.append(str(err))  # one bad checkpoint of a run: evaluate the others
            print(f"lcdp eval: warning: skipping a checkpoint: {err}", file=sys.stderr)
            return None
        print(markdown_table(summary))
        return summary

    try:
        if args.select_trials and len(configs) > 1:
            from lcdp.eval.selection import select_then_report

            return [], select_then_report(args.task, configs, out, args.select_trials, evaluate_one, skipped)
        return [s for s in map(evaluate_one, configs) if s is not None], None
    except StopEvaluation as err:
        err.running = running[-1]
        raise
    finally:
        pool.shutdown(cancel_futures=True)
        for lock in locks:
            lock.release()


def _final(args, out: Path, summaries: list[dict], selected: dict | None, skipped: list[str]) -> dict:
    """The evaluation's result (the selected checkpoint's, the one checkpoint's, or the best of several),
    with a line saying where its records are."""
    from lcdp.eval.evaluate import best_of

    if selected is not None:
        print(f"chosen checkpoint: {selected['best']} (on {args.select_trials} selection trials); reported on "
              f"{args.trials} others: task success {selected['metrics']['task_success']['rate']:.3f}; all: "
              f"{out / 'summary.json'}")
        return selected
    if not summaries:
        raise ValueError(f"--ckpt {args.ckpt}: no checkpoint could be evaluated ({'; '.join(skipped)})")
    if len(summaries) == 1 and not skipped:
        print(f"records: {out / 'trials.jsonl'}   summary: {out / 'summary.json'}")
        return summaries[0]
    final = best_of(args.task, summaries, out, skipped)
    print(f"best checkpoint: {final['best']} (task success {final['metrics']['task_success']['rate']:.3f}, the "
          f"best of {len(summaries)} on its own trials: biased upward; --select-trials K chooses on other trials); "
          f"all: {out / 'summary.json'}")
    return final


def run(args: argparse.Namespace) -> int:
    if args.command == "merge":
        return _merge(args)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    skipped: list[str] = []
    out, configs = eval_configs(args, skipped)
    from lcdp.eval.runner import StopEvaluation

    for error in skipped:
        print(f"lcdp eval: warning: skipping a checkpoint: {error}", file=sys.stderr)
    _check_selection(args)
    try:
        summaries, selected = _evaluate_all(args, configs, out, skipped)
    except StopEvaluation as err:
        # (from Ray: its task error, a subclass, holds the original as its cause)
        print(f"lcdp eval: error: {getattr(err, 'cause', None) or err}. The records finished so far are kept in "
              f"{getattr(err, 'running', out)}; rerun with --resume to run the rest", file=sys.stderr)
        return 2
    print(json.dumps(_final(args, out, summaries, selected, skipped)))
    if skipped:
        print(f"lcdp eval: error: {len(skipped)} checkpoint(s) of {args.ckpt} were not evaluated: "
              f"{'; '.join(skipped)}. Fix or remove them and rerun with --resume (the others' records are kept)",
              file=sys.stderr)
        return 2
    return 0
