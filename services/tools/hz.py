"""``lasernav hz KEY``: the publishing rate of a key (like ``ros2 topic hz``).

Every ``--every-s`` it prints the average rate and the min / max / std dev of the period over
the last ``--window-msgs`` arrivals; it stops after ``--count`` messages, ``--duration-s`` seconds
or Ctrl-C. Arrival times are taken when the sample reaches this process (monotonic clock).

    lasernav hz scan
    lasernav hz sim/truth --window-msgs 50 --duration-s 5 --json
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import threading
import time
from typing import Any

from services import runtime
from services.tools.common import (KeyArgumentError, RateStats, full_key, open_tool_bus, positive_float,
                                   positive_int)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", help="key under the namespace (scan, pose, sim/truth), or /absolute/key")
    parser.add_argument("--window-msgs", "--window", dest="window", type=positive_int, default=10000,
                        help="number of most recent arrivals the statistics use [messages, not seconds; "
                             "--window is the old name]")
    parser.add_argument("--count", type=positive_int, default=None, help="stop after N messages")
    parser.add_argument("--duration-s", "--duration", dest="duration_s", type=positive_float, default=None,
                        help="stop after this long [s]")
    parser.add_argument("--every-s", type=positive_float, default=1.0, help="report period [s]")
    parser.add_argument("--json", action="store_true",
                        help="print each report as one JSON line (key, count, rate_hz, min_s, max_s, std_s)")


class RateMeter:
    """Thread-safe arrival log: ``tick()`` from the Zenoh callback, ``stats()`` from the main thread."""

    def __init__(self, window: int) -> None:
        self.times_s: collections.deque[float] = collections.deque(maxlen=max(2, window))
        self.total = 0
        self._lock = threading.Lock()
        self.new = threading.Event()

    def tick(self, t_s: float | None = None) -> None:
        with self._lock:
            self.times_s.append(time.monotonic() if t_s is None else t_s)
            self.total += 1
        self.new.set()

    def stats(self) -> RateStats:
        with self._lock:
            times = list(self.times_s)
        return RateStats.from_times(times)


def _report(key: str, meter: RateMeter, as_json: bool, final: bool = False) -> None:
    stats = meter.stats()
    if as_json:
        line: dict[str, Any] = {"key": key, "total": meter.total, **stats.as_dict()}
        if final:
            line["final"] = True
        print(json.dumps(line), flush=True)
    elif stats.count >= 2:
        print(stats.ros_text(), flush=True)


def run(args: argparse.Namespace) -> int:
    try:
        key = full_key(args.namespace, args.key)
    except KeyArgumentError as exc:
        sys.stderr.write(f"lasernav hz: {exc}\n")
        return 2
    stop = runtime.stop_event()
    meter = RateMeter(args.window)
    started = time.monotonic()
    with open_tool_bus(args, "hz", stop) as bus:
        try:
            subscriber = bus.session.declare_subscriber(key, lambda _sample: meter.tick())
        except Exception as exc:  # zenoh.ZError: invalid key expression
            sys.stderr.write(f"lasernav hz: cannot subscribe to '{key}': {exc}\n")
            return 2
        end = started + args.duration_s if args.duration_s else float("inf")
        next_report = started + args.every_s
        reported_total = 0
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= end or (args.count is not None and meter.total >= args.count):
                    break
                stop.wait(min(0.05, max(0.0, next_report - now), max(0.0, end - now)))
                if time.monotonic() >= next_report:
                    next_report += args.every_s
                    if meter.total == reported_total and not args.json:
                        print("no new messages", flush=True)
                    else:
                        _report(key, meter, args.json)
                    reported_total = meter.total
        finally:
            subscriber.undeclare()
    if meter.total < 2:
        sys.stderr.write(f"lasernav hz: {meter.total} message(s) on '{key}' in "
                         f"{time.monotonic() - started:.1f} s, no rate\n")
        if args.json:
            _report(key, meter, True, final=True)
        return 1
    if args.json or meter.total != reported_total:  # text: no repeat of the report just printed
        _report(key, meter, args.json, final=True)
    return 0
