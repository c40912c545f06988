"""`lcdp bench push-t`: does the push-T recipe still learn? Demos, one state T_o = 2 policy, 100 trials, score and success against their targets.

A learning check, not a timed one, and far too slow for the test suite: run it after a change to the
push-T scene, its expert or the trainer. It generates scripted demos with DART execution noise (8 mm
by default: without it the same recipe stalls at the final alignment, README "Push-T: the
diagnosis"; or takes `--data`), trains the
recipe (`policy/configs/push_t_state.yaml` unless `--config` names another; flags override it),
evaluates the last checkpoint with per-step logs, and exits 1 when the mean score or the task
success misses its target (README, "Push-T: the diagnosis"). Every stage resumes: a dataset is
filled up to `--n`, a training run continues from its last checkpoint, an evaluation adds only the
trials it lacks. Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

RECIPE = Path(__file__).resolve().parents[2] / "policy" / "configs" / "push_t_state.yaml"


def bench_push_t(out: str | Path, *, n: int = 160, data: str | Path | None = None, config: str | Path = RECIPE,
                 steps: int = 6000, batch_size: int = 128, trials: int = 100, workers: int = 2, seed: int = 0,
                 execution_noise: float = 0.008, min_score: float = 0.8, min_success: float = 0.5,
                 progress: bool = True) -> dict:
    from lcdp.datagen.generate import generate
    from lcdp.eval.config import PolicySpec, EvalConfig
    from lcdp.eval.evaluate import evaluate
    from lcdp.policy.train import train_from_argv

    for name, value, least in (("n", n, 2), ("steps", steps, 1), ("batch-size", batch_size, 1), ("trials", trials, 1)):
        if not isinstance(value, int) or value < least:
            raise ValueError(f"--{name} must be an integer >= {least}, got {value!r}")
    for name, value in (("min-score", min_score), ("min-success", min_success)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"--{name} must lie in [0, 1], got {value}")
    if not execution_noise >= 0:
        raise ValueError(f"--execution-noise must be >= 0 (m), got {execution_noise}")
    if not Path(config).is_file():
        raise ValueError(f"--config {config}: no such file")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    generated = data is None
    if generated:
        noise_tag = f"-dart{execution_noise * 1000:g}mm" if execution_noise else ""
        data = out / f"push-t-n{n}{noise_tag}.zarr"
        generate("push-t", n, data, seed=seed, workers=workers, images=False, progress=progress,
                 execution_noise=execution_noise)
    train_dir = out / "train"
    argv = ["--config", str(config), "--data", str(data), "--steps", str(steps), "--batch-size", str(batch_size),
            "--seed", str(seed), "--val-every", str(max(1, steps // 4)), "--threads", str(workers), "--out", str(train_dir)]
    if (train_dir / "checkpoints" / "latest").exists():
        argv.append("--resume")
    train_from_argv(argv, progress=progress)
    spec = PolicySpec(kind="checkpoint", ckpt=str(train_dir / "checkpoints" / "latest"))
    summary = evaluate(EvalConfig(task="push-t", policy=spec, out=str(out / "eval"), trials=trials, workers=workers,
                                  resume=True, log_steps=True, progress=progress))
    success = summary["metrics"]["task_success"]
    coverage = summary.get("coverage") or {}
    score = coverage.get("score_mean", 0.0)
    result = {"bench": "push-t", "data": str(data), "execution_noise": execution_noise if generated else None,
              "config": str(config), "steps": steps, "batch_size": batch_size,
              "seed": seed, "trials": success["n"], "task_success": success, "score_mean": score,
              "final_coverage_mean": coverage.get("final_mean"),
              "targets": {"score_mean": min_score, "task_success": min_success},
              "passed": bool(score >= min_score and success["rate"] >= min_success)}
    lo, hi = success["ci95"]
    rate = f"{success['k']}/{success['n']} = {success['rate']:.3f} [{lo:.3f}, {hi:.3f}]"
    print(f"lcdp bench push-t: state T_o = 2 policy, {steps} steps of batch {batch_size} on {data}")
    print(f"  {'measure':<16}{'value':>28}{'target':>10}")
    print(f"  {'task success':<16}{rate:>28}{'>= ' + format(min_success, 'g'):>10}")
    print(f"  {'mean score':<16}{score:>28.3f}{'>= ' + format(min_score, 'g'):>10}")
    print(f"  learning: {'yes' if result['passed'] else 'NO (a target is missed)'}; per-trial failure classes: "
          f"python3 -m lcdp.eval.experiments.push_t_failures {out / 'eval'}")
    print(json.dumps(result))
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--out", default="runs/bench-push-t", help="folder for the demos, the training run and the evaluation")
    a("--n", type=int, default=160, help="scripted demos (without --data)")
    a("--data", default=None, help="an lcdp push-T dataset instead of generating one")
    a("--config", default=str(RECIPE), help="the training recipe (an `lcdp train --config` file)")
    a("--steps", type=int, default=6000)
    a("--batch-size", type=int, default=128)
    a("--trials", type=int, default=100)
    a("--workers", type=int, default=2, help="processes for datagen and evaluation, torch threads for training")
    a("--seed", type=int, default=0, help="demo and training seed")
    a("--execution-noise", type=float, default=0.008, help="DART execution noise of the generated demos (m; 0: none)")
    a("--min-score", type=float, default=0.8)
    a("--min-success", type=float, default=0.5)


def run(args: argparse.Namespace) -> int:
    result = bench_push_t(args.out, n=args.n, data=args.data, config=args.config, steps=args.steps,
                          batch_size=args.batch_size, trials=args.trials, workers=args.workers, seed=args.seed,
                          execution_noise=args.execution_noise, min_score=args.min_score, min_success=args.min_success)
    return 0 if result["passed"] else 1
