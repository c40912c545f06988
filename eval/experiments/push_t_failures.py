"""Where push-T trials fail, per trial, from an evaluation's step logs (`lcdp eval push-t --log-steps`).

Every failed trial falls in one class, checked in this order:

    dropped          the T left the table
    never_contact    the pusher never touched the T
    near_oscillating the T came near the goal (largest coverage >= `near`) and the last 20 s hold
                     at least 3 pushes but no coverage gain of 0.02: pushing back and forth
    near_stalled     it came near the goal and stopped short of the threshold otherwise (few pushes
                     late on, or still gaining slowly: the final alignment not finished)
    wrong_pushes     it never came near and most pushes increased the T's pose error to the goal
                     (the mean squared displacement of its area, the scripted expert's measure)
    far_slow         it never came near although most pushes reduced the pose error

Pushes and faces are read as for the demos (`lcdp.datagen.push_t_demos.pushes`). Run it as
`python3 -m lcdp.eval.experiments.push_t_failures EVAL_DIR`: a table of the classes, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

CLASSES = ("dropped", "never_contact", "near_oscillating", "near_stalled", "wrong_pushes", "far_slow")


def coverage_trace(states: np.ndarray, scene) -> np.ndarray:
    from lcdp.envs.monitor import overlap_fraction

    return np.array([overlap_fraction(scene.object_polygon(s), scene.goal) for s in states])


def classify(log: dict, record: dict, scene, model, near: float = 0.8, late_s: float = 20.0) -> dict:
    """One trial's class and the numbers behind it. `model`: the expert's QuasiStaticPush (pose error)."""
    from lcdp.datagen.push_t_demos import pushes

    state, t = log["state"], log["t"]
    runs = pushes(state, scene.object_footprint, model.radius)
    cover = coverage_trace(state, scene)
    error = model.pose_error(state[:, :3], scene.goal_pose)
    helped = [error[min(e, len(error) - 1)] < error[s] for s, e, _ in runs]
    faces = [f for _, _, f in runs]
    late = t >= t[-1] - late_s
    late_pushes = sum(1 for s, _, _ in runs if t[s] >= t[-1] - late_s)
    late_gain = float(cover[-1] - cover[late][0]) if late.any() else 0.0
    info = {"trial": record["trial"], "success": bool(record["task_success"]), "max_coverage": float(cover.max()),
            "final_coverage": float(cover[-1]), "pushes": len(runs),
            "push_frames": float(np.median([e - s for s, e, _ in runs])) if runs else None,
            "switches": int(sum(a != b for a, b in zip(faces, faces[1:]))),
            "helping_pushes": float(np.mean(helped)) if helped else None, "late_pushes": late_pushes,
            "late_gain": late_gain}
    if info["success"]:
        info["class"] = "success"
    elif record.get("failure_reason") == "dropped":
        info["class"] = "dropped"
    elif not runs:
        info["class"] = "never_contact"
    elif info["max_coverage"] >= near:
        info["class"] = "near_oscillating" if late_pushes >= 3 and late_gain < 0.02 else "near_stalled"
    else:
        info["class"] = "wrong_pushes" if np.mean(helped) < 0.5 else "far_slow"
    return info


def failures(eval_dir: str | Path) -> dict:
    from lcdp.datagen.experts.push_t import scene_push_model
    from lcdp.envs import make_scene
    from lcdp.eval.compare import evaluation_folder
    from lcdp.eval.records import read_records, trial_files
    from lcdp.eval.steps import load

    folder = evaluation_folder(eval_dir)
    records = [r for f in trial_files(folder) for r in read_records(f)]
    scene = make_scene("push-t", cameras=False)
    model = scene_push_model(scene, 1.0)
    trials = [classify(load(folder, r["trial"]), r, scene, model) for r in sorted(records, key=lambda r: r["trial"])]
    counts = Counter(x["class"] for x in trials)

    def mean(key, rows):
        vals = [x[key] for x in rows if x[key] is not None]
        return round(float(np.mean(vals)), 3) if vals else None

    return {"folder": str(folder), "trials": len(trials),
            "classes": {c: counts.get(c, 0) for c in ("success", *CLASSES)},
            "pushes_mean": mean("pushes", trials), "push_frames_median_mean": mean("push_frames", trials),
            "switches_mean": mean("switches", trials),
            "helping_pushes_mean": mean("helping_pushes", trials), "per_trial": trials}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m lcdp.eval.experiments.push_t_failures",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("eval_dir", metavar="EVAL_DIR", help="an `lcdp eval push-t --log-steps` output folder")
    args = parser.parse_args(argv)
    try:
        report = failures(args.eval_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"push_t_failures: {err}", file=sys.stderr)
        return 2
    n = report["trials"]
    for c, k in report["classes"].items():
        print(f"{c:17s} {k:4d} / {n}")
    print(f"pushes per trial {report['pushes_mean']} (median length {report['push_frames_median_mean']} frames), "
          f"face switches {report['switches_mean']}, "
          f"share of pushes that reduce the pose error {report['helping_pushes_mean']}")
    print(json.dumps({k: v for k, v in report.items() if k != "per_trial"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
