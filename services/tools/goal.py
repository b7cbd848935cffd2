"""``lasernav goal X Y [--theta-deg DEG | --theta RAD]``: send a navigation goal (map frame, metres).

Publishes a Goal on ``{ns}/goal`` and prints the planner's answer (its NavStatus for this goal)
when one arrives within ``--ack-timeout-s``. With no planner alive it sends nothing and exits 1
(``--no-check`` sends anyway). With ``--wait`` it follows the navigation like Nav2's feedback —
distance remaining, speed and ETA, once a second — and exits 0 when the goal is reached, 1 on
no_path / blocked / canceled or timeout.

    lasernav goal 2.0 1.5
    lasernav goal 18 13 --theta-deg 90 --wait --timeout-s 120
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time

from schemas import Goal, NavStatus, keys
from services import runtime
from services.tools.common import finite_float, open_tool_bus, positive_float
from services.tools.zenoh_cli_codec import to_json_line

log = logging.getLogger("lasernav.goal")

GOAL_MATCH_M = 0.25  # a NavStatus whose goal is this close to ours is the answer to it [m]
TERMINAL_FAIL = ("no_path", "blocked", "canceled")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=finite_float, help="goal x in the map frame [m]")
    parser.add_argument("y", type=finite_float, help="goal y in the map frame [m]")
    heading = parser.add_mutually_exclusive_group()
    heading.add_argument("--theta-deg", type=finite_float, default=None,
                         help="goal heading, CCW from +x [degrees, like the TUI's g]")
    heading.add_argument("--theta", "--theta-rad", dest="theta", type=finite_float, default=None,
                         help="goal heading, CCW from +x [rad]")
    parser.add_argument("--no-check", action="store_true",
                        help="send the goal even when no planner is alive")
    parser.add_argument("--feedback-s", type=positive_float, default=1.0,
                        help="with --wait: print distance remaining and ETA this often [s]")
    parser.add_argument("--ack-timeout-s", type=float, default=2.0,
                        help="how long to wait for the planner's status (0 = do not wait) [s]")
    parser.add_argument("--wait", action="store_true", help="follow the navigation until it ends")
    parser.add_argument("--timeout-s", type=positive_float, default=300.0, help="with --wait: give up after [s]")


class StatusWatch:
    """Latest NavStatus answering a given goal (thread-safe; filled by the bus callback)."""

    def __init__(self, x: float, y: float) -> None:
        self.x, self.y = x, y
        self.changed = threading.Condition()
        self.latest: NavStatus | None = None

    def matches(self, status: NavStatus) -> bool:
        goal = status.goal
        return goal is not None and math.hypot(goal["x"] - self.x, goal["y"] - self.y) <= GOAL_MATCH_M

    def on_status(self, status: NavStatus) -> None:
        if not self.matches(status) and not (status.state == "canceled" and self.latest is not None):
            return
        with self.changed:
            self.latest = status
            self.changed.notify_all()

    def wait(self, predicate, timeout_s: float, stop: threading.Event) -> NavStatus | None:
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not stop.is_set():
                if self.latest is not None and predicate(self.latest):
                    return self.latest
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.changed.wait(min(left, 0.1))
        return None


class Progress:
    """Speed and ETA from successive remaining distances (monotonic clock) [m, s]."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self.samples: list[tuple[float, float]] = []

    def add(self, t_s: float, remaining_m: float) -> None:
        self.samples = [(t, r) for t, r in self.samples if t_s - t <= self.window_s] + [(t_s, remaining_m)]

    def speed_mps(self) -> float | None:
        """Rate at which the remaining distance shrinks over the window, None before 2 samples."""
        if len(self.samples) < 2 or self.samples[-1][0] - self.samples[0][0] <= 0:
            return None
        (t0, r0), (t1, r1) = self.samples[0], self.samples[-1]
        return (r0 - r1) / (t1 - t0)

    def line(self, status: NavStatus, elapsed_s: float) -> str:
        speed = self.speed_mps()
        eta = (f"ETA {status.remaining_m / speed:.0f} s" if speed is not None and speed > 0.02
               else "ETA -")
        speed_text = f"{speed:.2f} m/s" if speed is not None else "- m/s"
        return (f"{status.state}: remaining {status.remaining_m:.2f} m, {speed_text}, {eta}, "
                f"elapsed {elapsed_s:.0f} s, replans {status.replans}")


def run(args: argparse.Namespace) -> int:
    stop = runtime.stop_event()
    theta = math.radians(args.theta_deg) if args.theta_deg is not None else args.theta
    goal = Goal(x=args.x, y=args.y, theta=theta, stamp=time.time())
    watch = StatusWatch(goal.x, goal.y)
    with open_tool_bus(args, "goal", stop) as bus:
        bus.subscribe(keys.NAV_STATUS, NavStatus, watch.on_status)
        if "planner" not in bus.alive_services(timeout_s=1.0) and not args.no_check:
            sys.stderr.write(f"lasernav goal: no planner alive on '{bus.namespace}' "
                             f"({bus.key(keys.alive_key('planner'))}): goal not sent. Start one (`lasernav up` or "
                             "`lasernav planner`), check --connect/--namespace, or send anyway with --no-check\n")
            return 1
        bus.publish(keys.GOAL, goal)
        print(f"goal sent on {bus.key(keys.GOAL)}: {to_json_line(goal.to_jsonable())}", flush=True)
        if args.wait:
            last_state = None
            started = time.monotonic()
            deadline = started + args.timeout_s
            progress = Progress()
            next_feedback = 0.0
            while not stop.is_set() and time.monotonic() < deadline:
                wake = min(deadline, time.monotonic() + args.feedback_s)
                status = watch.wait(lambda s: s.state != last_state, wake - time.monotonic(), stop)
                now = time.monotonic()
                if status is None:  # no state change: periodic feedback while navigating
                    latest = watch.latest
                    if latest is not None and latest.state == "navigating" and now >= next_feedback:
                        progress.add(now, latest.remaining_m)
                        print(progress.line(latest, now - started), flush=True)
                        next_feedback = now + args.feedback_s
                    continue
                last_state = status.state
                progress.add(now, status.remaining_m)
                print(f"{status.state}: remaining {status.remaining_m:.2f} m, replans {status.replans}"
                      + (f" - {status.message}" if status.message else ""), flush=True)
                next_feedback = now + args.feedback_s
                if status.state == "reached":
                    return 0
                if status.state in TERMINAL_FAIL:
                    return 1
            if not stop.is_set():
                sys.stderr.write(f"lasernav goal: not reached within {args.timeout_s:g} s "
                                 f"(last state: {last_state or 'none'})\n")
            return 1
        if args.ack_timeout_s > 0:
            status = watch.wait(lambda s: True, args.ack_timeout_s, stop)
            if status is None:
                sys.stderr.write(f"lasernav goal: no status from the planner for this goal within "
                                 f"{args.ack_timeout_s:g} s\n")
            else:
                print(f"planner: {status.state}" + (f" - {status.message}" if status.message else ""), flush=True)
    return 0
