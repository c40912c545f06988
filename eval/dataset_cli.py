"""`lcdp dataset export-lerobot SRC DST` and `lcdp dataset import-lerobot SRC DST`: lcdp datasets to and
from LeRobot's dataset format v3.0 (datagen/formats/lerobot.py); `lcdp dataset side-cue DATA`: does a
memory task's demo show its mode where a short policy must act on it (eval/experiments/side_cue.py);
`lcdp dataset check PATH`: the validation every open runs, all its findings and a summary; `lcdp dataset
push-t-demos DATA`: what push-T demos ask a policy to learn (datagen/push_t_demos.py). Each
ends with one JSON line.

The command sits in eval/ because side-cue measures demos in a policy normaliser's units with a
Wilson interval: it needs the policy and evaluation layers, and imports only point down."""

from __future__ import annotations

import argparse
import json
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Convert datasets between lcdp's zarr layout and LeRobot's dataset format v3.0, validate "
                          "a dataset, and check a memory task's demos for a cue of their mode.")
    sub = parser.add_subparsers(dest="action", required=True, title="commands")
    export = sub.add_parser("export-lerobot", help="an lcdp dataset -> a LeRobot v3.0 dataset folder",
                            description="Write the lcdp dataset SRC as a LeRobot v3.0 dataset in the new folder DST: "
                            "parquet frames, meta/ (info, stats, tasks, episodes with lcdp's episode metadata) and "
                            "the cameras as MP4 videos (default) or, with --images, as PNG images in the parquet "
                            "frames (lossless: the round trip is exact).")
    export.add_argument("src", metavar="SRC", help="an lcdp dataset (.zarr folder)")
    export.add_argument("dst", metavar="DST", help="the LeRobot dataset folder to create (new or empty)")
    export.add_argument("--images", action="store_true",
                        help="store camera frames as PNG inside the parquet files instead of MP4 videos")
    export.add_argument("--crf", type=int, default=None,
                        help="video quality, H.264 constant rate factor 0-51 (default 18; lower: closer, larger)")
    export.add_argument("--quiet", action="store_true")
    imp = sub.add_parser("import-lerobot", help="a LeRobot v3.0 dataset folder -> a new lcdp dataset",
                         description="Read the LeRobot v3.0 dataset SRC (one written by export-lerobot, or with "
                         "--task one whose features match that task) into the new lcdp dataset DST.")
    imp.add_argument("src", metavar="SRC", help="a LeRobot v3.0 dataset folder")
    imp.add_argument("dst", metavar="DST", help="the lcdp dataset to create (.zarr, new or empty)")
    imp.add_argument("--task", default=None, help="the lcdp task of a dataset not exported by lcdp")
    imp.add_argument("--mode", default=None, help="the mode of every episode of a dataset not exported by lcdp")
    imp.add_argument("--quiet", action="store_true")
    check = sub.add_parser("check", help="validate a dataset as every open does and summarise it",
                           description="Run the validation every open of an lcdp dataset runs (episode ends strictly "
                           "increasing and equal to every array's length, finite numbers, modes and sources in range, "
                           "widths matching the stored dims) and print every problem found and a summary. Exit 2 "
                           "when the dataset is damaged; nothing is changed.")
    check.add_argument("path", metavar="PATH", help="an lcdp dataset (.zarr folder)")
    check.add_argument("--cut-tail", action="store_true",
                       help="cut frames and metadata past the last complete episode (what an append killed before "
                       "lcdp recorded appends left, which writers refuse); nothing else is changed")
    demos = sub.add_parser("push-t-demos", help="push-T demos: lengths, pushes, face switches, expert consistency",
                           description="For the push-T dataset DATA: demo lengths (frames), pushes and contact-face "
                           "switches per demo, and how consistently the expert acts in near-identical states of "
                           "different demos (how often the next pushed face differs, how often the commanded "
                           "motions point opposite ways), beside the same for random pairs.")
    demos.add_argument("data", metavar="DATA", help="an lcdp push-T dataset (.zarr folder)")
    cue = sub.add_parser("side-cue", help="do a memory task's demos show their mode where a short policy must act?",
                         description="For every demo of the memory-task dataset DATA, the K observation frames "
                         "ending at its first mode-dependent action (the carry back; leaving neutral when pushing): "
                         "the largest difference of their state and proprio means between the two modes (in pooled "
                         "standard deviations, in the policy normaliser's units, none below --resolution), and the "
                         "cross-validated accuracy of a logistic-regression classifier of the mode with its 95% "
                         "Wilson interval (at chance: the interval's lower end is at most 0.5).")
    cue.add_argument("data", metavar="DATA", help="an lcdp dataset of a memory task (.zarr folder)")
    cue.add_argument("--frames", type=int, default=8, help="K, the frames a T_o = K policy sees (default 8)")
    cue.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    cue.add_argument("--seed", type=int, default=0, help="the folds' shuffle (default 0)")
    cue.add_argument("--resolution", type=float, default=1e-3,
                     help="the smallest standard deviation that counts, in the policy normaliser's units "
                     "(default 0.001: a thousandth of a dimension's half-range over the dataset)")


def run(args: argparse.Namespace) -> int:
    started = time.time()
    if args.action == "export-lerobot":
        from lcdp.datagen.formats.lerobot import export_lerobot

        if args.crf is not None and not 0 <= args.crf <= 51:
            raise ValueError(f"--crf must be within 0-51, got {args.crf}")
        result = export_lerobot(args.src, args.dst, video=not args.images, crf=args.crf, progress=not args.quiet)
    elif args.action == "check":
        from lcdp.datagen.dataset import check_summary, cut_tail, tail_message

        if args.cut_tail:
            cut = cut_tail(args.path)
            print(f"{args.path}: cut {', '.join(cut)} past the last complete episode" if cut
                  else f"{args.path}: no tail to cut")
        result = check_summary(args.path)
        for problem in result["problems"]:
            print(f"problem: {problem}")
        if result["unrecorded_tail"]:
            print(f"warning: {tail_message(args.path, result['unrecorded_tail'])}")
        print(f"{args.path}: {'DAMAGED' if result['problems'] else 'ok'}; {result['episodes']} episodes, "
              f"{result['frames']} frames"
              + (f", an append in progress (PID {result['append_in_progress']})" if result["append_in_progress"] else ""))
        print(json.dumps({**result, "seconds": round(time.time() - started, 2)}))
        return 2 if result["problems"] else 0
    elif args.action == "side-cue":
        from lcdp.datagen.dataset import Dataset
        from lcdp.eval.experiments.side_cue import side_cue

        result = side_cue(Dataset(args.data), args.frames, args.folds, args.seed, args.resolution)
        _print_side_cue(result)
    elif args.action == "push-t-demos":
        from lcdp.datagen.dataset import Dataset
        from lcdp.datagen.push_t_demos import push_t_demos
        from lcdp.envs import make_scene

        ds = Dataset(args.data)
        if ds.task != "push-t":
            raise ValueError(f"{args.data} is a {ds.task} dataset; push-t-demos reads push-T demos")
        result = push_t_demos(ds, make_scene("push-t", cameras=False))
        _print_push_t_demos(result)
    else:
        from lcdp.datagen.formats.lerobot_import import import_lerobot

        result = import_lerobot(args.src, args.dst, task=args.task, mode=args.mode, progress=not args.quiet,
                                warn=lambda line: print(f"lcdp dataset: warning: {line}", file=sys.stderr))
    print(json.dumps({**result, "seconds": round(time.time() - started, 2)}))
    return 0


def _print_push_t_demos(r: dict) -> None:
    print(f"{r['task']}: {r['demos']} demos at {r['control_hz']:g} Hz (mean, median, 10th-90th percentile, range)")
    for key in ("frames", "pushes", "switches", "contact_frames"):
        v = r[key]
        print(f"  {key:15s} {v['mean']:7.1f} {v['median']:7.1f}   {v['p10']:6.1f}-{v['p90']:<6.1f} "
              f"{v['min']:5.0f}-{v['max']:.0f}")
    c = r["consistency"]
    near = c["near"]
    print(f"  near-identical states of different demos (T within {near['xy_m'] * 1000:g} mm and {near['yaw_deg']:g} deg, "
          f"pusher within {near['xy_m'] * 1000:g} mm); {c['frames_at_goal']:.0%} of frames are at the goal")
    for name, row in (("away from the goal", near["away_from_goal"]), ("at the goal", near["at_goal"]),
                      ("random pairs", c["random_pairs"])):
        face = "-" if row["next_face_differs"] is None else f"{row['next_face_differs']:.3f}"
        motion = "-" if row["direction_reverses"] is None else f"{row['direction_reverses']:.3f}"
        print(f"  {name:19s} next face differs {face} ({row['free_pairs']} free pairs), "
              f"motion reverses {motion} ({row['moving_pairs']} moving pairs)")


def _print_side_cue(r: dict) -> None:
    d, c = r["largest_mean_difference"], r["classifier"]
    acc = c["accuracy"]
    lo, hi = acc["ci95"]
    demos = ", ".join(f"{n} {m}" for m, n in r["demos"].items())
    skipped = f" ({len(r['skipped'])} skipped: no mode-dependent action found)" if r["skipped"] else ""
    print(f"{r['task']}: {demos} demos{skipped}; the {r['frames']} frames ending at the first mode-dependent action")
    print(f"  largest difference of the modes' means: {d['max']:.2f} pooled standard deviations "
          f"({d['feature']}, frame {d['frame']}; permutation p = {d['permutation_p']:.3f})")
    print(f"  logistic regression, {c['folds']}-fold: {acc['k']}/{acc['n']} = {acc['rate']:.3f} [{lo:.3f}, {hi:.3f}]"
          f" -> {'at chance' if c['at_chance'] else 'THE MODE IS VISIBLE'}")
