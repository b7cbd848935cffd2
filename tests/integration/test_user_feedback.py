"""What a user sees when things go wrong or take time: bad input reported on {ns}/log (none lost to
rate limiting), `goal --wait` feedback with distance remaining and ETA, `status` hints."""

from __future__ import annotations

import json

import pytest

from schemas import keys
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def test_two_bad_goals_within_a_second_are_both_reported_on_the_log_key(services, client):
    lines = Collector()
    client.bus.subscribe_raw(keys.LOG, lambda payload: lines(json.loads(payload)))
    planner = services.start("planner")
    wait_for(lambda: "planner" in client.bus.alive_services(), 30.0, what="planner alive")
    client.bus.publish(keys.GOAL, b'{"x": "north", "y": 1.0}')  # as `zenoh put -k robot/goal -v ...` does
    client.bus.publish(keys.GOAL, b'{"x": 1.0}')
    first = lines.wait(1, 10.0)[0]
    assert first["service"] == "planner" and "goal" in first["message"] and first["level"] == "warning"
    summary = lines.wait(2, 10.0)[1]  # the second one, inside the rate limit, is summarised, not dropped
    assert "1 more within" in summary["message"], summary
    assert planner.alive()
    assert planner.log().count("goal") >= 2


def test_goal_wait_prints_remaining_distance_and_eta(services, client):
    services.start("sim", "--map", "generic")
    services.start("slam", "--initial-pose", "2.0,2.0,0.0")
    services.start("safety")  # the planner drives the sim through it (cmd_vel/planner -> cmd_vel)
    services.start("planner")
    wait_for(lambda: {"sim", "slam", "safety", "planner"} <= client.bus.alive_services(), 30.0,
             what="sim, slam, safety, planner")
    wait_for(lambda: client.bus.get(keys.MAP, timeout_s=1.0), 30.0, what="a SLAM map")
    out = services.run("goal", "4.0", "2.0", "--wait", "--timeout-s", "90", "--feedback-s", "0.5", timeout_s=120)
    assert out.returncode == 0, out.stdout + out.stderr
    feedback = [line for line in out.stdout.splitlines() if "ETA" in line]
    assert feedback, out.stdout
    assert "remaining" in feedback[0] and "m/s" in feedback[0]
    assert out.stdout.strip().splitlines()[-1].startswith("reached")


def test_status_with_nothing_alive_says_what_to_do(services):
    out = services.run("status", "--window-s", "0.3")
    assert out.returncode == 0, out.stderr
    assert "(none)" in out.stdout or "router" in out.stdout
    lonely = services.run("status", "--window-s", "0.3", "--namespace", "nobody_here")
    assert "no service answered on namespace 'nobody_here'" in lonely.stdout and "lasernav up" in lonely.stdout
