"""``lasernav info run.mcap``: duration, keys, message types, counts, rates and sizes of a log
(``ros2 bag info``). A damaged file is summarised up to the damage, with the reason.

    lasernav info run.mcap
    lasernav info run.mcap --json       # one JSON object instead of the table
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap", help="a log written by `lasernav record` or an import")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from services.logs.mcap_io import LogError, format_summary, summarize, summary_json

    warnings: list[str] = []
    try:
        summary = summarize(args.file, warn=warnings.append)
    except LogError as exc:
        sys.stderr.write(f"lasernav info: {exc}\n")
        return 1
    for w in warnings:
        sys.stderr.write(f"lasernav info: warning: {w}\n")
    print(json.dumps(summary_json(summary)) if args.json else format_summary(summary))
    return 0
