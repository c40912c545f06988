"""Where push-and-return trials fail and what the returned side follows, from an evaluation's step logs
(`lcdp eval push-return --log-steps`).

Every trial falls in one class, checked in this order:

    success          the task done
    wrong_side       returned to the other marker after visiting neutral
    pass_through     delivered onto a spawn marker from the center without visiting neutral
    after_center     reached the center, then timed out (or failed otherwise) without a return
    short_square     never reached the center: at its closest the block was within `near` of the
                     center marker's middle and square to it (yaw within `square_deg`), just outside
                     the 95% the monitor asks for
    short_turned     never reached it, the block turned by `square_deg` or more where it came closest
    short_far        never reached it, never within `near`, and square

Then, over the trials that visited neutral and returned, the origin against the returned side
(Fisher's exact test) and the block's pose when the pusher leaves neutral (the first tick it is 5 mm
from where it arrived), by origin and by returned side (Mann-Whitney): what a side-blind policy's
choice of marker follows. Run it as `python3 -m lcdp.eval.experiments.push_return_failures EVAL_DIR`:
the tables, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

CLASSES = ("success", "wrong_side", "pass_through", "after_center", "short_square", "short_turned", "short_far")
POSE = ("block x", "block y", "block yaw")


def _yaw_error(yaw: np.ndarray, yaw0: float) -> np.ndarray:
    """Degrees from the nominal yaw, modulo the square's 90 degrees."""
    return np.degrees(np.abs((yaw - yaw0 + np.pi / 4) % (np.pi / 2) - np.pi / 4))


def classify(log: dict, record: dict, center: np.ndarray, yaw0: float, near: float = 0.02,
             square_deg: float = 10.0) -> dict:
    events = [e["event"] for e in record["events"]]
    state = log["state"]
    distance = np.linalg.norm(state[:, :2] - center, axis=1)
    closest = int(np.argmin(distance))
    info = {"trial": record["trial"], "mode": record["mode"], "closest_mm": round(float(distance[closest]) * 1e3, 1),
            "yaw_error_deg": round(float(_yaw_error(state[closest, 2], yaw0)), 1)}
    if record["task_success"]:
        info["class"] = "success"
    elif "returned" in events:
        info["class"] = "wrong_side" if "neutral" in events else "pass_through"
    elif "center" in events:
        info["class"] = "after_center"
    elif info["yaw_error_deg"] >= square_deg:
        info["class"] = "short_turned"
    else:
        info["class"] = "short_square" if distance[closest] <= near else "short_far"
    return info


def departure(log: dict, record: dict) -> dict | None:
    """The block's pose when the pusher leaves neutral, for a trial that visited neutral and returned."""
    times = {e["event"]: e["t"] for e in record["events"]}
    if "neutral" not in times or "returned" not in times:
        return None
    t, state = log["t"], log["state"]
    arrived = int(np.searchsorted(t, times["neutral"]))
    moved = np.flatnonzero(np.linalg.norm(state[arrived:, 3:5] - state[arrived, 3:5], axis=1) > 0.005)
    leave = arrived + (int(moved[0]) if len(moved) else 0)
    returned = next(e["detail"] for e in record["events"] if e["event"] == "returned")
    return {"mode": record["mode"], "returned": returned, "pose": state[leave, :3].astype(float).tolist()}


def analyse(eval_dir: str | Path) -> dict:
    from scipy.stats import fisher_exact, mannwhitneyu

    import lcdp.envs
    from lcdp.eval import steps
    from lcdp.eval.records import read_records, trial_files

    eval_dir = Path(eval_dir)
    records = [r for f in trial_files(eval_dir) for r in read_records(f)]
    if not records:
        raise ValueError(f"{eval_dir}: no trial records")
    if not (eval_dir / steps.STEPS).is_dir():
        raise ValueError(f"{eval_dir}: no per-step logs; evaluate with --log-steps")
    scene = lcdp.envs.get_task("push-return").make_scene(cameras=False)
    center = np.array(scene.center_marker.centroid.coords[0])
    yaw0 = float(np.deg2rad(scene.params.get("spawn_yaw_deg", 0.0)))
    trials, leaving = [], []
    for record in records:
        log = steps.load(eval_dir, record["trial"])
        trials.append(classify(log, record, center, yaw0))
        if (d := departure(log, record)) is not None:
            leaving.append(d)
    counts = Counter(t["class"] for t in trials)
    result = {"eval_dir": str(eval_dir), "trials": len(trials), "classes": {c: counts.get(c, 0) for c in CLASSES}}
    if leaving:
        sides = ("left", "right")
        table = [[sum(d["mode"] == o and d["returned"] == r for d in leaving) for r in sides] for o in sides]
        pose = np.array([d["pose"] for d in leaving])
        origin = np.array([d["mode"] for d in leaving])
        returned = np.array([d["returned"] for d in leaving])

        def compare(labels, a, b):
            out = {}
            for i, name in enumerate(POSE):
                x, y = pose[labels == a, i], pose[labels == b, i]
                out[name] = {a: round(float(x.mean()), 4) if len(x) else None,
                             b: round(float(y.mean()), 4) if len(y) else None,
                             "p": round(float(mannwhitneyu(x, y).pvalue), 4) if len(x) and len(y) else None}
            return out

        result["via_neutral"] = {"n": len(leaving), "origin_x_returned": table,
                                 "fisher_p": round(float(fisher_exact(table).pvalue), 4),
                                 "pose_by_origin": compare(origin, "left", "right"),
                                 "pose_by_returned": compare(returned, "left", "right")}
    result["short"] = sorted(({k: t[k] for k in ("trial", "mode", "class", "closest_mm", "yaw_error_deg")}
                              for t in trials if t["class"].startswith("short")), key=lambda t: t["closest_mm"])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m lcdp.eval.experiments.push_return_failures",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("eval_dir", help="an `lcdp eval push-return --log-steps` folder")
    args = parser.parse_args(argv)
    try:
        result = analyse(args.eval_dir)
    except (OSError, ValueError) as err:
        print(f"push_return_failures: {err}", file=sys.stderr)
        return 2
    n = result["trials"]
    print(f"{args.eval_dir}: {n} trials")
    for name, k in result["classes"].items():
        print(f"  {name:<14}{k:>5}  ({k / n:.2f})")
    if "via_neutral" in result:
        v = result["via_neutral"]
        print(f"visited neutral and returned: {v['n']}; origin (rows left, right) x returned (columns): "
              f"{v['origin_x_returned']}, Fisher p = {v['fisher_p']:.3g}")
        for title, key in (("by origin", "pose_by_origin"), ("by returned side", "pose_by_returned")):
            cells = "; ".join(f"{name} {c['left']} vs {c['right']} (p = {c['p']})" for name, c in v[key].items())
            print(f"  the block's pose leaving neutral, {title} (left vs right): {cells}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
