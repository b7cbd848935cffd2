"""`lasernav explore` with real router + sim + slam + planner processes on a small floor plan:
stop over the bus halts the robot; started again, the exploration ends by itself with the area
mapped and the map saved under the user's name."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from schemas import ExploreStatus, NavStatus, Truth, keys
from services.explore.loop import map_figures
from services.maps.floorplan import random_floor_plan, reachable_free
from services.maps.map_io import load_map, save_map
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def test_explore_stop_halts_then_explores_to_the_end_and_saves(services, client, tmp_path):
    plan = random_floor_plan(1, width_m=7.0, height_m=5.0, door_m=(0.8, 0.9))  # two rooms
    save_map(str(tmp_path / "world"), plan.map)
    x, y, th = plan.start
    start = f"{x:.3f},{y:.3f},{th:.3f}"
    services.start("sim", "--map", str(tmp_path / "world.yaml"), "--start", start)
    services.start("slam", "--initial-pose", start, "--maps-dir", str(tmp_path))  # saves name maps there
    services.start("safety")  # the planner drives the sim through it (cmd_vel/planner -> cmd_vel)
    services.start("planner")
    explore = services.start("explore")
    wait_for(lambda: {"sim", "slam", "safety", "planner", "explore"} <= client.bus.alive_services(timeout_s=0.5),
             40.0, what="sim, slam, safety, planner and explore liveliness")
    status, truth, nav = Collector(ExploreStatus), Collector(Truth), Collector(NavStatus)
    client.bus.subscribe(keys.EXPLORE_STATUS, ExploreStatus, status)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truth)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, nav)
    latched = wait_for(lambda: client.bus.get_latest(keys.EXPLORE_STATUS, ExploreStatus, timeout_s=0.5), 10.0,
                       what="latched explore status")
    assert latched.state == "idle"

    # start from the CLI verb; the robot starts moving
    done = services.run("explore", "start", "--name", "explored")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["state"] == "exploring"
    wait_for(lambda: truth.last is not None and math.hypot(truth.last.vx, truth.last.vy) > 0.05, 40.0,
             what="the robot driving to a frontier")

    # stop over the bus (a plain get on explore/stop): the planner's goal is canceled, the robot halts
    replies = client.bus.query(keys.EXPLORE_STOP, None, timeout_s=5.0)
    assert replies and replies[0].ok and json.loads(replies[0].payload)["state"] == "stopped"
    wait_for(lambda: nav.last is not None and nav.last.state == "canceled", 10.0, what="planner canceled")
    wait_for(lambda: truth.last is not None and math.hypot(truth.last.vx, truth.last.vy) < 1e-3
             and abs(truth.last.wz) < 1e-3, 10.0, what="robot at rest after stop")
    rest = truth.last
    stopped_count = len(truth.items)
    wait_for(lambda: len(truth.items) > stopped_count + 30, 10.0, what="more truth samples")
    assert math.hypot(truth.last.x - rest.x, truth.last.y - rest.y) < 0.02  # stays put
    wait_for(lambda: status.last is not None and status.last.state == "stopped", 10.0, what="explore status stopped")

    # started again: runs to the end by itself, saves the map
    replies = client.bus.query(keys.EXPLORE_START, json.dumps({"name": "explored"}).encode(),
                               timeout_s=5.0)
    assert replies and replies[0].ok
    final = wait_for(lambda: status.last if status.last.state in ("done", "failed") else None, 240.0,
                     interval_s=0.2, what="exploration to end")
    assert final.state == "done", (final, explore.log()[-3000:])
    saved = wait_for(lambda: status.last if "map saved" in status.last.message else None, 20.0,
                     what="map saved message")
    assert "explored" in saved.message
    assert final.explored_m2 > 10.0 and final.distance_m > 1.0
    assert truth.last.collisions == 0
    # the saved map covers the reachable free space
    mine = load_map(str(tmp_path / "explored.yaml"))
    grid = mine.to_occupancy_grid()
    coverage, recall = map_figures(plan.map, grid, reachable_free(plan.map, plan.start[:2], 0.2))
    assert coverage >= 0.95 and recall >= 0.9, (coverage, recall)
    # bad requests: one error reply each, the service keeps running
    replies = client.bus.query(keys.EXPLORE_START, b'{"area": [1, 2]}', timeout_s=5.0)
    assert replies and not replies[0].ok and "area" in replies[0].payload.decode()
    assert explore.alive()
    assert np.isfinite(final.distance_m)
    shown = services.run("explore", "status")
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout)["state"] == "done"
