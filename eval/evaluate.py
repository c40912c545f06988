"""One evaluation: many trials over worker processes (or Ray tasks), recorded as JSON lines, summarised with Wilson intervals.

Output folder:
    eval_config.json  the `EvalConfig` as run, and its `identity` (task, seed base, time limit, policy: the
                      checkpoint's sha256 and how it runs); `--resume` refuses records of another identity
    trials.jsonl      one record per finished trial, appended as trials finish (shards: trials-I-of-N.jsonl)
    summary.json      the metrics, per mode, failure reasons
    summary.md        the same as a Markdown table
    videos/           `--videos K`: the first K trials, both cameras side by side (GIF)
    meshcat/          `--meshcat-html K`: Meshcat recordings of the first K trials (open in a browser)
    steps/            `--log-steps`: each trial's per-step log (`lcdp.eval.steps`)
With `--ckpt RUN_DIR` each checkpoint gets a subfolder and `best_of` writes a `summary.json` holding
all of them and the best.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from lcdp import durable
from lcdp.eval.config import EXTERNAL_KINDS, EvalConfig
from lcdp.eval.policy_systems import check_policy, policy_info, policy_needs_cameras
from lcdp.eval.records import append_record, read_records, records_path, repair_records, write_summary
from lcdp.eval.runner import trial_plan
from lcdp.eval.steps import write_steps
from lcdp.eval.workers import make_pool, run_trial, run_trials_lockstep


def evaluate(config: EvalConfig, pool=None) -> dict:
    """Run the trials of `config` not yet recorded in its folder (all of them unless resuming) and
    return the summary of its shard. `pool` (from `workers.make_pool`) may be shared between calls.
    The folder (a shard: its records file) is locked meanwhile: a second writer is refused (durable.FolderBusy)."""
    with lock_evaluation(config):
        return _evaluate(config, pool)


def lock_evaluation(config: EvalConfig) -> durable.FolderLock:
    """One writer per records file. A whole evaluation locks its folder; shards i/n are meant to share
    one folder (each writes trials-I-of-N.jsonl, the rest atomically), so each locks only its own file."""
    i, n = config.shard
    if n == 1:
        return durable.lock_folder(config.out, "evaluation")
    return durable.lock_folder(config.out, f"evaluation shard {i}/{n}", lock_file=f".lcdp-trials-{i}-of-{n}.lock")


def _evaluate(config: EvalConfig, pool) -> dict:
    from lcdp.envs import get_task

    out = Path(config.out)
    path = records_path(out, config.shard)
    done = read_records(path, report=False)
    if done and not config.resume:
        raise ValueError(f"{path} already holds {len(done)} trial records; pass --resume to continue it "
                         "or choose another --out")
    identity = run_identity(config)
    if done:
        check_same_run(config, path, len(done), identity)
    check_policy(config.policy, config.task)
    if done:
        done = repair_records(path)
    cameras = policy_needs_cameras(config.policy, config.task)
    i, n = config.shard
    plan = [t for t in trial_plan(get_task(config.task).modes, config.trials, config.seed) if t.index % n == i]
    planned = {t.index for t in plan}
    finished = {r["trial"] for r in done}
    todo = [t for t in plan if t.index not in finished]
    durable.write_json(out / EVAL_CONFIG, {**asdict(config), "identity": identity})

    own_pool = pool is None
    pool = pool or make_pool(config.workers)
    records = [r for r in done if r["trial"] in planned]
    bar = tqdm(total=len(plan), initial=len(plan) - len(todo), desc=f"eval {config.task} {config.policy.name}",
               unit="trial", disable=not config.progress)
    try:
        futures = _submit(pool, config, todo, cameras)
        # A pool that can say which trials finished first (Ray's) hands them over as they finish.
        for future in getattr(pool, "as_completed", iter)(futures):
            result = future.result()
            for record in result if isinstance(result, list) else [result]:
                steps = record.pop("_steps", None)
                if steps is not None:  # on disk before its record: a recorded trial has its log
                    record["steps_log"] = str(write_steps(out, record["trial"], steps).relative_to(out))
                append_record(path, record)
                records.append(record)
                bar.update(1)
            bar.set_postfix(success=f"{sum(r['task_success'] for r in records)}/{len(records)}")
    finally:
        bar.close()
        if own_pool:
            pool.shutdown(cancel_futures=True)
    return write_summary(out, config.task, records, policy=config.policy.name,
                         policy_info=policy_info(config.policy, config.task), time_limit=config.time_limit,
                         shard=f"{i}/{n}" if n > 1 else None)


EVAL_CONFIG = "eval_config.json"


def run_identity(config: EvalConfig) -> dict:
    """What decides a trial's record: task, seed base, time limit and the policy (for a checkpoint:
    the sha256 of its weights and config, and how it is run). `--resume` refuses records of another."""
    spec = config.policy
    identity = {"task": config.task, "seed": config.seed, "time_limit": config.time_limit, "policy": spec.kind,
                **({"log_steps": True} if config.log_steps else {})}
    if spec.kind == "checkpoint":
        from lcdp.policy.checkpoint import checkpoint_digest, read_checkpoint_config

        stored = read_checkpoint_config(Path(spec.ckpt))[1]["policy"]
        identity.update(checkpoint_sha256=checkpoint_digest(spec.ckpt), context=spec.context or stored["context"],
                        n_action_steps=spec.n_action_steps or stored.get("n_action_steps"), verify=spec.verify)
    if spec.kind in EXTERNAL_KINDS:  # a remote policy is known by the name its server gives, not its address
        from lcdp.eval.policy_systems import external_info

        identity.update(external_info(spec, config.task), **({"target": spec.target} if spec.kind == "py" else {}))
    return identity


def check_same_run(config: EvalConfig, path: Path, n: int, identity: dict) -> None:
    """Refuse to add to the records in `path` when they were made by another evaluation."""
    out = Path(config.out)
    try:
        stored = json.loads((out / EVAL_CONFIG).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        raise ValueError(f"--resume: {path} holds {n} records but {out / EVAL_CONFIG} is missing or unreadable, so "
                         "what made them is unknown; choose another --out") from None
    before = stored.get("identity")
    if before is None:  # written before identities were recorded: compare what it holds
        policy = stored.get("policy") or {}
        before = {"task": stored.get("task"), "seed": stored.get("seed"), "time_limit": stored.get("time_limit"),
                  "policy": policy.get("kind"), "ckpt": policy.get("ckpt") and str(Path(policy["ckpt"]).resolve())}
        now = {**{key: identity.get(key) for key in before},
               "ckpt": config.policy.ckpt and str(Path(config.policy.ckpt).resolve())}
    else:
        now = identity
    differ = [f"{key} {before.get(key)!r} there, {now.get(key)!r} now" for key in sorted(set(before) | set(now))
              if before.get(key) != now.get(key)]
    if differ:
        raise ValueError(f"--resume: the {n} records in {path} were made by another evaluation ({'; '.join(differ)}); "
                         "resume with the same policy and flags, or choose another --out")


def _submit(pool, config: EvalConfig, todo: list, cameras: bool) -> list:
    """Futures for the trials in `todo`: trials with videos or recordings one at a time, the rest of a
    checkpoint's trials in lockstep batches of `config.batch`."""
    batched = config.batch > 1 and config.policy.kind == "checkpoint"
    recorded = max(config.videos, config.meshcat_html)
    alone = [t for t in todo if not batched or t.index < recorded]
    together = [t for t in todo if batched and t.index >= recorded]
    futures = [pool.submit(run_trial, config.task, config.policy, t, cameras, config.out, t.index < config.videos,
                           t.index < config.meshcat_html, config.time_limit, config.log_steps) for t in alone]
    futures += [pool.submit(run_trials_lockstep, config.task, config.policy, together[k : k + config.batch], cameras,
                            config.time_limit, config.log_steps) for k in range(0, len(together), config.batch)]
    return futures


def best_of(task: str, summaries: list[dict], out: Path, skipped: list[str] | None = None) -> dict:
    """The evaluations of a run's checkpoints in one summary (written to OUT/summary.json), and the best
    by task success (ties: the later name), marked as chosen on its own trials when there are several
    (`lcdp.eval.selection`); `skipped`: why the checkpoints left out were."""
    from lcdp.eval.selection import BIASED, chosen

    best = chosen(summaries)
    final = {"task": task, "checkpoints": summaries, "best": best["policy"], "metrics": best["metrics"],
             "per_mode": best["per_mode"],
             **{key: best[key] for key in ("coverage", "side_independence", "pass_throughs") if key in best},
             **({"checkpoint_choice": {"method": BIASED, "n": len(summaries)}} if len(summaries) > 1 else {}),
             **({"skipped": skipped} if skipped else {})}
    durable.write_json(Path(out) / "summary.json", final)
    return final
