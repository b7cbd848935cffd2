"""What a user sees when things go wrong or take time: bad input reported on {ns}/log (none lost to
rate limiting), `goal --wait` feedback with distance remaining and ETA, `status` hints."""

from __future__ import annotations

import json

import pytest

from schemas import keys
from tests.helpers import Collector, wait_for, wait_ready

pytestmark = pytest.mark.integration


def test_two_bad_goals_within_a_second_are_both_reported_on_the_log_key(services, client):
    lines = Collector()
    client.bus.subscribe_raw(keys.LOG, lambda payload: lines(json.loads(payload)))
    planner = services.start("planner")
    wait_for(lambda: "planner" in client.bus.alive_services(), 60.0, what="planner alive")  # cold numba cache: compiles
    wait_ready(client.bus, "planner")  # its token shows before its goal subscriber: one put each, no resend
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
    wait_for(lambda: {"sim", "slam", "safety", "planner"} <= client.bus.alive_services(), 60.0,
             what="sim, slam, safety, planner")
    wait_for(lambda: client.bus.get(keys.MAP, timeout_s=1.0), 30.0, what="a SLAM map")
    wait_ready(client.bus, "planner")  # `goal` sends once, when the planner's token shows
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


def test_goal_beyond_the_outer_walls_ends_in_no_path_and_an_unseen_goal_inside_is_reached(services, client):
    """Issue 14.7: a goal in the unknown margin outside the building, (-3, -3) on the bundled map, used
    to send the robot round every unseen stretch of the outer wall (38 m, 96 s) before no_path. The
    map never grows towards such a goal, so the planner gives up once the robot drove
    outside_patience_m (8 m) without the goal coming closer to the map. A goal in unseen space inside
    the building is still reached: the map grows towards it."""
    from schemas import OccupancyGrid, Truth

    services.start("sim", "--map", "generic")
    services.start("slam", "--initial-pose", "2.0,2.0,0.0")
    services.start("safety")
    services.start("planner")
    wait_for(lambda: {"sim", "slam", "safety", "planner"} <= client.bus.alive_services(), 60.0,
             what="sim, slam, safety, planner")
    wait_for(lambda: client.bus.get(keys.MAP, timeout_s=1.0), 30.0, what="a SLAM map")
    wait_ready(client.bus, "planner")  # `goal` sends once, when the planner's token shows
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    truths.wait(1, timeout_s=10.0)

    def driven() -> float:
        pts = [(t.x, t.y) for t in truths.items]
        return sum(((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 for (x0, y0), (x1, y1) in zip(pts, pts[1:]))

    def unseen(x: float, y: float) -> bool:
        grid = client.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=2.0)
        c, r = int((x - grid.origin_x) / grid.resolution), int((y - grid.origin_y) / grid.resolution)
        return not (0 <= r < grid.height and 0 <= c < grid.width) or grid.data[r, c] < 0

    assert unseen(-3.0, -3.0) and unseen(18.0, 13.0)  # both beyond what the first scans showed
    out = services.run("goal", "-3", "-3", "--wait", "--timeout-s", "240", "--feedback-s", "5", timeout_s=300)
    assert out.returncode == 1, out.stdout + out.stderr
    last = out.stdout.strip().splitlines()[-1]
    assert last.startswith("no_path") and "outside the mapped area" in last and "behind walls" in last, last
    assert driven() < 16.0, f"drove {driven():.1f} m towards a goal outside the building"  # was 38 m
    assert unseen(18.0, 13.0), "the test's unseen goal was seen on the way: pick another"
    out = services.run("goal", "18", "13", "--wait", "--timeout-s", "300", "--feedback-s", "5", timeout_s=360)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.strip().splitlines()[-1].startswith("reached"), out.stdout
