"""Success rates with 95% Wilson score intervals, and the three metrics of the memory tasks.

task success            k = trials that met the stated objective, n = all trials
manipulation completion k = trials that took the object to the center and back to either spawn
contextual success      task success / manipulation completion: k = task successes, n = trials
                        that completed the manipulation; undefined (rate and interval None) when
                        no trial completed it
"""

from __future__ import annotations

import math
from collections import defaultdict

Z95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    if n <= 0:
        raise ValueError("a Wilson interval needs n > 0")
    if not 0 <= k <= n:
        raise ValueError(f"k = {k} outside 0..{n}")
    p = k / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, center - half)
    hi = 1.0 if k == n else min(1.0, center + half)
    return lo, hi


def rate(k: int, n: int) -> dict:
    if n == 0:
        return {"k": 0, "n": 0, "rate": None, "ci95": None}
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": k / n, "ci95": [round(lo, 4), round(hi, 4)]}


def metrics(records: list[dict], memory_task: bool) -> dict:
    """The metrics of a set of trial records (each with `task_success` and `manipulation_completion`)."""
    n = len(records)
    success = sum(bool(r["task_success"]) for r in records)
    out = {"task_success": rate(success, n)}
    if memory_task:
        completed = [r for r in records if r["manipulation_completion"]]
        out["manipulation_completion"] = rate(len(completed), n)
        out["contextual_success"] = rate(sum(bool(r["task_success"]) for r in completed), len(completed))
    return out


def coverage_summary(records: list[dict], threshold: float | None) -> dict | None:
    """Goal coverage over the trials that record it (push-T): the mean final coverage, the mean of each
    trial's largest coverage, and diffusion_policy's push-T score, the mean over trials of
    min(1, largest coverage / success threshold). None when no trial records a coverage."""
    covered = [r for r in records if r.get("coverage") is not None]
    if not covered:
        return None
    final = [float(r["coverage"]) for r in covered]
    largest = [float(r.get("max_coverage", r["coverage"])) for r in covered]
    out = {"n": len(covered), "final_mean": round(sum(final) / len(final), 4),
           "max_mean": round(sum(largest) / len(largest), 4)}
    if threshold:
        out["threshold"] = threshold
        out["score_mean"] = round(sum(min(1.0, c / threshold) for c in largest) / len(largest), 4)
    return out


def summarize(task: str, records: list[dict], memory_task: bool, coverage_threshold: float | None = None,
              **extra) -> dict:
    """summary.json: overall metrics and a per-mode breakdown, and the goal coverage of
    tasks whose trials record one (push-T)."""
    by_mode = defaultdict(list)
    for r in records:
        by_mode[r["mode"]].append(r)
    reasons = defaultdict(int)
    for r in records:
        if not r["task_success"]:
            reasons[r.get("failure_reason") or "unknown"] += 1
    return {
        "task": task,
        "trials": len(records),
        "metrics": metrics(records, memory_task),
        "per_mode": {m: metrics(rs, memory_task) for m, rs in sorted(by_mode.items())},
        "failure_reasons": dict(sorted(reasons.items())),
        **({"coverage": coverage} if (coverage := coverage_summary(records, coverage_threshold)) else {}),
        **extra,
    }


def format_rate(m: dict) -> str:
    if m["n"] == 0:
        return "undefined (no trial completed the manipulation)"
    lo, hi = m["ci95"]
    return f"{m['k']:>3}/{m['n']:<3} = {m['rate']:.3f}  [{lo:.3f}, {hi:.3f}]"


def markdown_table(summary: dict) -> str:
    names = list(summary["metrics"])
    lines = [f"### {summary['task']}: {summary['trials']} trials", "",
             "| metric | overall | " + " | ".join(summary["per_mode"]) + " |",
             "|---|---|" + "---|" * len(summary["per_mode"])]
    for name in names:
        row = [format_rate(summary["metrics"][name])]
        row += [format_rate(pm[name]) for pm in summary["per_mode"].values()]
        lines.append(f"| {name.replace('_', ' ')} | " + " | ".join(row) + " |")
    if summary.get("coverage"):
        c = summary["coverage"]
        lines += ["", f"Goal coverage over {c['n']} trials: final {c['final_mean']:.3f} on average, largest "
                  f"{c['max_mean']:.3f}" + (f"; score {c['score_mean']:.3f} (mean of min(1, largest / "
                                             f"{c['threshold']}))" if "score_mean" in c else "")]
    if summary.get("failure_reasons"):
        lines += ["", "Failures: " + ", ".join(f"{k} {v}" for k, v in summary["failure_reasons"].items())]
    return "\n".join(lines) + "\n"
