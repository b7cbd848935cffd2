"""``lasernav import carmen|rosbag SOURCE -o run.mcap``: other people's data as a lasernav log.

    lasernav import carmen /work/shared/data/carmen/fhw-corrected.log.gz -o fhw.mcap
    lasernav import rosbag my_bag/ -o run.mcap --scan-topic /scan --reference-topic /ground_truth

The result replays like a recording (``lasernav slam --replay run.mcap``, ``lasernav play``):

- scans on ``scan`` (Scan, A1M8 fields via ``Scan.from_polar``; no-return readings as 0);
- reference poses, when the source has them, on ``reference/pose`` (Pose);
- odometry on ``odom`` (Odometry).

CARMEN (read by services/logs/carmen.py, the one CARMEN reader): every laser line becomes a Scan;
the pose on the line (the corrected pose in Radish "corrected" logs) becomes the reference; ODOM
lines (or, without any, the odometry on the laser lines) become odometry. Poses are turned into
the laser's pose (the front-laser offset PARAM, or ROBOTLASER1's laser pose), since SLAM tracks
the lidar. ROS bags: see services/logs/rosbag.py.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

log = logging.getLogger("lasernav.import")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    c = sub.add_parser("carmen", help="a CARMEN log (.log or .log.gz): FLASER / ROBOTLASER1 / ODOM lines",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    c.add_argument("source", metavar="LOG[.gz]")
    c.add_argument("-o", "--output", required=True, metavar="FILE.mcap")
    c.add_argument("--fov-deg", type=float, default=180.0, help="FLASER field of view (the lines do not say) [deg]")
    c.add_argument("--max-range-m", type=float, default=None,
                   help="readings at or beyond are no return (default: from the log's PARAMs or inferred)")
    c.add_argument("--namespace", default="robot", help="namespace recorded in the file")
    r = sub.add_parser("rosbag", help="a ROS 1 .bag or ROS 2 bag directory with sensor_msgs/LaserScan (+ odometry)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("source", metavar="BAG")
    r.add_argument("-o", "--output", required=True, metavar="FILE.mcap")
    r.add_argument("--scan-topic", default=None, help="LaserScan topic (default: the first one)")
    r.add_argument("--odom-topic", default=None, help="nav_msgs/Odometry topic (default: the first; 'none' to skip)")
    r.add_argument("--reference-topic", default=None,
                   help="reference poses: a PoseStamped / PoseWithCovarianceStamped / Odometry topic "
                        "(default: the first PoseStamped-like topic; 'none' to skip)")
    r.add_argument("--namespace", default="robot", help="namespace recorded in the file")


def _compose(p, d):
    c, s = math.cos(p[2]), math.sin(p[2])
    return (p[0] + c * d[0] - s * d[1], p[1] + s * d[0] + c * d[1], math.atan2(math.sin(p[2] + d[2]), math.cos(p[2] + d[2])))


def carmen_stamps_usable(carmen_log) -> bool:
    """True when the laser lines' timestamps strictly increase (some logs carry 0 or garbage)."""
    import numpy as np

    st = np.array([s.stamp for s in carmen_log.scans], np.float64)
    return len(st) < 2 or bool(np.all(np.isfinite(st)) and np.all(np.diff(st) > 0) and st[0] >= 0)


def carmen_messages(carmen_log, period_s: float = 1.0) -> list[tuple[str, object]]:
    """(key, message) of a CarmenLog, sorted by stamp (see the module docstring).

    When the laser lines' timestamps are unusable (not strictly increasing, e.g. all 0 in
    orebro-corrected), scan i is stamped ``i * period_s`` and the odometry is the one on the
    laser lines (the ODOM lines' times cannot be matched to the scans).
    """
    import numpy as np

    from schemas import Odometry, Pose, Scan

    out: list[tuple[float, int, str, object]] = []
    front = carmen_log.front_laser_offset
    usable = carmen_stamps_usable(carmen_log)
    for i, s in enumerate(carmen_log.scans):
        stamp = s.stamp if usable else i * period_s
        off = s.laser_offset if s.laser_offset is not None else (front if s.kind in ("FLASER", "RLASER") else (0, 0, 0))
        ranges = np.where(s.valid, s.ranges_m, 0.0)
        # FLASER angles: robot frame, laser yaw 0; ROBOTLASER1: laser frame. Either way the laser
        # frame is our "robot" frame (SLAM tracks the lidar)
        scan = Scan.from_polar(s.angles_rad, ranges, stamp=stamp, seq=i + 1, source="carmen")
        out.append((stamp, 0, "scan", scan))
        if s.pose is not None:
            x, y, t = _compose(s.pose, off)
            out.append((stamp, 1, "reference/pose", Pose(stamp=stamp, seq=i + 1, x=x, y=y, theta=t)))
        if not usable and s.odom is not None:
            x, y, t = _compose(s.odom, off)
            out.append((stamp, 2, "odom", Odometry(stamp=stamp, x=x, y=y, theta=t)))
    if usable:
        odom = carmen_log.odom or [(s.stamp, *s.odom) for s in carmen_log.scans if s.odom is not None]
        first = carmen_log.scans[0].laser_offset if carmen_log.scans else None
        odom_off = first if first is not None else front
        for stamp, x, y, t in odom:
            if stamp < 0:           # a garbled line (seen in fhw-corrected: one ODOM at -20 s): not a time
                continue
            lx, ly, lt = _compose((x, y, t), odom_off)
            out.append((stamp, 2, "odom", Odometry(stamp=stamp, x=lx, y=ly, theta=lt)))
    out.sort(key=lambda r: (r[0], r[1]))
    return [(k, m) for _s, _o, k, m in out]


def write_messages(path: str, namespace: str, source: str, items, metadata: dict[str, str]) -> dict[str, int]:
    """Write (key, message) or (key, log_time_ns, message) items; counts per key."""
    from services.logs.mcap_io import LogWriter

    counts: dict[str, int] = {}
    with LogWriter(path, namespace, source=source, metadata=metadata) as w:
        for item in items:
            if len(item) == 3:
                key, t_ns, msg = item
            else:
                (key, msg), t_ns = item, None
            w.write_message(key, msg, t_ns)
            counts[key] = counts.get(key, 0) + 1
    return counts


def import_carmen(source: str, output: str, *, fov_rad: float = math.pi, max_range_m: float | None = None,
                  namespace: str = "robot") -> dict[str, int]:
    from services.logs.carmen import read_carmen

    carmen_log = read_carmen(source, fov_rad=fov_rad, max_range_m=max_range_m)
    meta = {"original": Path(source).name, "format": "carmen",
            "front_laser_offset_m": str(carmen_log.front_laser_offset[0]),
            "max_range_m": str(carmen_log.scans[0].max_range_m), "skipped_lines": str(carmen_log.skipped_lines),
            "synthetic_stamps": str(not carmen_stamps_usable(carmen_log)).lower()}
    if meta["synthetic_stamps"] == "true":
        log.warning("%s: the laser lines' timestamps do not increase: scans stamped 1 s apart, "
                    "odometry taken from the laser lines", source)
    return write_messages(output, namespace, "carmen", carmen_messages(carmen_log), meta)


def import_rosbag(source: str, output: str, *, scan_topic=None, odom_topic=None, reference_topic=None,
                  namespace: str = "robot") -> tuple[dict[str, int], object]:
    from services.logs.rosbag import convert_bag

    topics, items = convert_bag(source, scan_topic=scan_topic, odom_topic=odom_topic, reference_topic=reference_topic)
    meta = {"original": Path(source).name, "format": "rosbag", "scan_topic": topics.scan or "",
            "odom_topic": topics.odom or "", "reference_topic": topics.reference or ""}
    return write_messages(output, namespace, "rosbag", items, meta), topics


def run(args: argparse.Namespace) -> int:
    from services.logs.carmen import CarmenFormatError
    from services.logs.mcap_io import LogError
    from services.logs.rosbag import RosbagError

    t0 = time.perf_counter()
    try:
        if args.format == "carmen":
            if not (0 < args.fov_deg <= 360):
                sys.stderr.write("lasernav import carmen: --fov-deg must be in (0, 360]\n")
                return EXIT_USAGE
            counts = import_carmen(args.source, args.output, fov_rad=math.radians(args.fov_deg),
                                   max_range_m=args.max_range_m, namespace=args.namespace)
            note = ""
        else:
            counts, topics = import_rosbag(args.source, args.output, scan_topic=args.scan_topic,
                                           odom_topic=args.odom_topic, reference_topic=args.reference_topic,
                                           namespace=args.namespace)
            note = (f" (scan {topics.scan}, odom {topics.odom or '-'}, reference {topics.reference or '-'})")
    except (CarmenFormatError, RosbagError, LogError) as exc:
        sys.stderr.write(f"lasernav import {args.format}: {exc}\n")
        return 1
    dt = time.perf_counter() - t0
    print(f"imported {args.source} -> {args.output}{note}: "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + f" in {dt:.2f} s", flush=True)
    return 0
