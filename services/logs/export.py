"""``lasernav export foxglove run.mcap -o view.mcap``: a log in Foxglove's well-known schemas.

    lasernav export foxglove run.mcap -o view.mcap     # then open view.mcap in Foxglove

The view holds LaserScan (/scan), Grid (/map, /sim/map, /planner/cells), PoseInFrame (/pose,
/sim/truth, /reference/pose, /odom), PosesInFrame (/trajectory), FrameTransform (/tf, map ->
base_link) and SceneUpdate (/path, /goal), protobuf-encoded by ``foxglove-sdk`` with the
original receive times, so it opens in Foxglove with no plugin (services/logs/foxglove_convert.py
has the mapping). A damaged log is exported up to the damage, with a warning.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    f = sub.add_parser("foxglove", help="Foxglove well-known schemas (LaserScan, Grid, PoseInFrame, SceneUpdate)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    f.add_argument("source", metavar="RUN.mcap", help="a lasernav log (record or import)")
    f.add_argument("-o", "--output", required=True, metavar="VIEW.mcap", help="the Foxglove MCAP file to write")


def run(args: argparse.Namespace) -> int:
    from services.logs.foxglove_convert import export_foxglove
    from services.logs.mcap_io import LogError

    if os.path.abspath(args.source) == os.path.abspath(args.output):
        sys.stderr.write("lasernav export foxglove: -o must differ from the source file\n")
        return 2
    t0 = time.perf_counter()
    warnings: list[str] = []
    try:
        counts = export_foxglove(args.source, args.output, warn=warnings.append)
    except LogError as exc:
        sys.stderr.write(f"lasernav export foxglove: {exc}\n")
        return 1
    for w in warnings:
        sys.stderr.write(f"lasernav export foxglove: warning: {w}\n")
    print(f"exported {args.source} -> {args.output} in {time.perf_counter() - t0:.2f} s: "
          + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "nothing to show"), flush=True)
    return 0
