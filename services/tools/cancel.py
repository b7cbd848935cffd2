"""``lasernav cancel``: cancel the current navigation goal (publishes on ``{ns}/goal/cancel``).

The planner accepts any payload there; this sends a small msgpack map ``{"stamp": <epoch s>}``
and prints the planner's next status when it arrives within ``--ack-timeout-s``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import msgpack

from schemas import NavStatus, keys
from services import runtime
from services.tools.common import open_tool_bus


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ack-timeout-s", type=float, default=2.0,
                        help="how long to wait for the planner to report 'canceled' (0 = do not wait) [s]")


def cancel_payload(now_s: float | None = None) -> bytes:
    """The payload ``lasernav cancel`` sends (any payload cancels)."""
    return msgpack.packb({"stamp": time.time() if now_s is None else now_s}, use_bin_type=True)


def run(args: argparse.Namespace) -> int:
    stop = runtime.stop_event()
    canceled = threading.Event()
    with open_tool_bus(args, "cancel", stop) as bus:
        bus.subscribe(keys.NAV_STATUS, NavStatus,
                      lambda status: canceled.set() if status.state == "canceled" else None)
        if "planner" not in bus.alive_services(timeout_s=1.0):
            sys.stderr.write(f"lasernav cancel: warning: no planner alive on '{bus.namespace}'; sent anyway\n")
        bus.publish(keys.GOAL_CANCEL, cancel_payload())
        print(f"cancel sent on {bus.key(keys.GOAL_CANCEL)}", flush=True)
        if args.ack_timeout_s > 0:
            deadline = time.monotonic() + args.ack_timeout_s
            while not stop.is_set() and not canceled.is_set() and time.monotonic() < deadline:
                canceled.wait(0.05)
            if canceled.is_set():
                print("planner: canceled", flush=True)
            else:
                sys.stderr.write(f"lasernav cancel: no 'canceled' status from the planner within "
                                 f"{args.ack_timeout_s:g} s\n")
    return 0
