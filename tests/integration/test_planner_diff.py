"""A differential-drive robot end to end: `lasernav up --kinematics diff` reaches a goal with a heading.

`up` must hand the kinematics to the planner too (a diff base driven by the omni follower never
arrives). Ground truth (sim/truth) judges arrival, heading and collisions.
"""

from __future__ import annotations

import math
import signal
import subprocess

import pytest

from schemas import Goal, NavStatus, Truth, keys
from tests.conftest import REPO, Router, _env, lasernav_cmd, open_client_bus
from tests.helpers import Collector, free_port, wait_for, wait_ready

pytestmark = pytest.mark.integration


def test_up_kinematics_diff_reaches_a_goal_with_its_heading(tmp_path):
    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--kinematics", "diff", "--map", "maze", "--start",
                                           "1.5,1.5,0", "--port", str(port), "--log-dir", str(tmp_path / "logs")),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    bus = None
    try:
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 90.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        bus = open_client_bus(Router(port, None))  # type: ignore[arg-type]
        status, truth = Collector(NavStatus), Collector(Truth)
        bus.subscribe(keys.NAV_STATUS, NavStatus, status)
        bus.subscribe(keys.SIM_TRUTH, Truth, truth)
        truth.wait(1, 15.0)
        planner_log = (tmp_path / "logs" / "planner.log")
        wait_for(lambda: planner_log.exists() and "diff base" in planner_log.read_text(), 30.0,
                 what="planner started as diff")
        wait_ready(bus, "planner")  # the log line can come before its goal subscriber reaches the router
        goal = (1.5, 4.5, math.pi)  # behind the wall at y = 3, facing -x at the end
        bus.publish(keys.GOAL, Goal(x=goal[0], y=goal[1], theta=goal[2]))
        final = wait_for(lambda: status.last if status.last is not None and status.last.goal is not None
                         and status.last.state in ("reached", "no_path", "blocked", "canceled") else None,
                         120.0, what="navigation to end")
        assert final.state == "reached", (final, planner_log.read_text()[-2000:])
        t = wait_for(lambda: truth.last if abs(truth.last.vx) < 1e-3 and abs(truth.last.wz) < 1e-3 else None,
                     10.0, what="robot at rest")
        assert math.hypot(t.x - goal[0], t.y - goal[1]) < 0.3, t
        assert abs(math.atan2(math.sin(t.theta - goal[2]), math.cos(t.theta - goal[2]))) < 0.3, t
        assert t.collisions == 0
        bus.close()
        bus = None
        up.send_signal(signal.SIGTERM)
        assert up.wait(20) == 0, log_path.read_text()
    finally:
        if bus is not None:
            bus.close()
        if up.poll() is None:
            up.kill()
            up.wait()
