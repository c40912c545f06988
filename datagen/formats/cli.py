"""`lcdp dataset export-lerobot SRC DST` and `lcdp dataset import-lerobot SRC DST`: lcdp datasets to and
from LeRobot's dataset format v3.0 (datagen/formats/lerobot.py). Each ends with one JSON line."""

from __future__ import annotations

import argparse
import json
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Convert datasets between lcdp's zarr layout and LeRobot's dataset format v3.0."
    sub = parser.add_subparsers(dest="action", required=True, title="conversions")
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


def run(args: argparse.Namespace) -> int:
    started = time.time()
    if args.action == "export-lerobot":
        from lcdp.datagen.formats.lerobot import export_lerobot

        if args.crf is not None and not 0 <= args.crf <= 51:
            raise ValueError(f"--crf must be within 0-51, got {args.crf}")
        result = export_lerobot(args.src, args.dst, video=not args.images, crf=args.crf, progress=not args.quiet)
    else:
        from lcdp.datagen.formats.lerobot_import import import_lerobot

        result = import_lerobot(args.src, args.dst, task=args.task, mode=args.mode, progress=not args.quiet)
    print(json.dumps({**result, "seconds": round(time.time() - started, 2)}))
    return 0
