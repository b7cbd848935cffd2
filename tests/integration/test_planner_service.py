"""`lasernav planner` with real `lasernav sim` + `lasernav slam` processes on a real router.

The maze's suggested start is (1.5, 1.5); SLAM starts there too, so goals share the map frame.
Ground truth (sim/truth) judges arrival and collisions, not the planner's own opinion.
"""

from __future__ import annotations

import json
import math
import time

import pytest

from schemas import CellGrid, Goal, NavStatus, OccupancyGrid, Path, Truth, Twist, keys
from tests.helpers import Collector, wait_for, wait_ready

pytestmark = pytest.mark.integration
START = "1.5,1.5,0"


def start_stack(services, client, *planner_args: str):
    services.start("sim", "--map", "maze", "--start", START)
    services.start("slam", "--initial-pose", START)
    services.start("safety")  # the planner drives the sim through it (cmd_vel/planner -> cmd_vel)
    planner = services.start("planner", *planner_args)
    # 60 s: four processes start on two cores, and the planner's kernels compile first when numba's cache is cold
    wait_for(lambda: {"sim", "slam", "safety", "planner"} <= client.bus.alive_services(timeout_s=0.5), 60.0,
             what="sim, slam, safety and planner liveliness")
    status, truth, cmds = Collector(NavStatus), Collector(Truth), Collector(Twist)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, status)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truth)
    client.bus.subscribe(keys.cmd_vel_source_key("planner"), Twist, cmds)  # the planner's own commands
    truth.wait(1, 10.0)
    wait_for(lambda: client.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=0.5), 15.0, what="a SLAM map")
    wait_ready(client.bus, "planner")  # its token shows before its goal subscriber; goals are put once
    return planner, status, truth, cmds


def state_is(status: Collector, *states: str):
    last = status.last
    return last is not None and last.state in states and last


def test_maze_goal_reached_without_collision(services, client):
    planner, status, truth, cmds = start_stack(services, client)
    paths = Collector(Path)
    client.bus.subscribe(keys.PATH, Path, paths)
    goal = (1.5, 4.5)  # behind the wall at y = 3: the straight line is blocked
    client.bus.publish(keys.GOAL, Goal(x=goal[0], y=goal[1]))
    wait_for(lambda: state_is(status, "navigating"), 10.0, what="navigating")
    try:
        final = wait_for(lambda: state_is(status, "reached", "no_path", "blocked", "canceled"), 120.0,
                         what="navigation to end")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; last status {status.last}; planner log:\n{planner.log()[-3000:]}") from None
    assert final.state == "reached", (final, planner.log()[-2000:])
    t = wait_for(lambda: truth.last if math.hypot(truth.last.vx, truth.last.vy) < 1e-3 else None, 5.0,
                 what="robot at rest after reached")
    assert math.hypot(t.x - goal[0], t.y - goal[1]) < 0.3, t
    assert t.collisions == 0
    assert final.replans > 5  # replanned as it went
    p = paths.wait(1)[-1]
    assert p.cells > 0 and p.heuristic == "octile"
    cells = client.bus.get_latest(keys.PLANNER_CELLS, CellGrid)
    # the costmap planner's view: lethal / free / unknown at the map's own resolution
    grid = client.bus.get_latest(keys.MAP, OccupancyGrid)
    assert cells is not None and cells.resolution == pytest.approx(grid.resolution)
    planner_cmds = [c for c in cmds.items if c.source == "planner"]
    assert len(planner_cmds) > 50
    assert planner.alive()


def test_json_goal_no_path_teleop_cancel_and_garbage(services, client):
    planner, status, truth, cmds = start_stack(services, client, "--kinematics", "omni")
    # garbage on the goal key: survived (logged, dropped)
    for junk in (b"\x00\xffnot msgpack", b'{"x": "far", "y": 1}', b"[1, 2]", b'{"x": NaN, "y": 0}'):
        client.bus.publish(keys.GOAL, junk)
    # config is queryable and settable
    cfg = json.loads(client.bus.get("planner/config")[0])
    assert cfg["heuristic"] == "octile" and cfg["safety_distance_m"] == pytest.approx(0.2)
    assert "perc_occupancy" in cfg and cfg["kinematics"] == "omni"
    new = json.loads(client.bus.get("planner/config", json.dumps({"lookahead_m": 0.9}).encode())[0])
    assert new["lookahead_m"] == pytest.approx(0.9)
    refused = client.bus.query("planner/config", json.dumps({"max_speed_mps": 0.35}).encode())
    assert not refused[0].ok and "safety limit" in refused[0].payload.decode()  # read-only over the bus

    # a goal sent as JSON bytes works
    client.bus.publish(keys.GOAL, json.dumps({"x": 2.5, "y": 1.5}).encode())
    wait_for(lambda: state_is(status, "reached", "no_path", "blocked"), 90.0, what="JSON goal done")
    assert status.last.state == "reached", status.last
    assert math.hypot(truth.last.x - 2.5, truth.last.y - 1.5) < 0.3

    # an unreachable goal (far outside the map): no_path with a reason, the robot stops
    client.bus.publish(keys.GOAL, json.dumps({"x": 80.0, "y": -60.0}).encode())
    st = wait_for(lambda: state_is(status, "no_path"), 10.0, what="no_path")
    assert "outside the map" in st.message and "goal refused" in st.message
    wait_for(lambda: math.hypot(truth.last.vx, truth.last.vy) < 1e-3, 5.0, what="robot stopped after no_path")
    n = len(cmds.items)
    time.sleep(0.5)  # an observation window, not synchronisation: no motion command may appear in it
    assert all(c.vx == 0 and c.vy == 0 and c.wz == 0 for c in cmds.items[n:] if c.source == "planner")

    # a teleop Twist cancels navigation
    client.bus.publish(keys.GOAL, Goal(x=4.5, y=1.5))
    wait_for(lambda: state_is(status, "navigating") and status.last.replans > 0, 10.0, what="navigating again")
    client.bus.publish(keys.cmd_vel_source_key("teleop"), Twist(stamp=time.time(), vx=0.0, source="teleop"))
    st = wait_for(lambda: state_is(status, "canceled"), 5.0, what="canceled")
    assert st.message == "manual override"
    n = len(cmds.items)
    time.sleep(0.5)  # an observation window: the planner yields to teleop, no Twist of its own may appear
    assert not [c for c in cmds.items[n:] if c.source == "planner"]
    path = client.bus.get_latest(keys.PATH, Path)
    assert path is not None and len(path.points) == 0  # the latched path is cleared

    # garbage did not kill it, and it logged one line per bad payload
    assert planner.alive()
    log = planner.log()
    assert "dropped bad payload" in log and "Traceback" not in log
    assert planner.stop() == 0
