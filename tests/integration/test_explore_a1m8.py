"""`lasernav explore` when the lidar is the real A1M8 driver: `lasernav a1m8` reads `lasernav
a1m8-emulator` over a pseudo-terminal, the emulator casts each revolution from the simulated
robot's pose (``--pose-key sim/truth``), the simulator publishes truth only (``--no-scan``), and
SLAM (loop closure on: its default) maps from the driver's scans while the planner drives the sim.
Real router and processes; the exploration ends by itself with the small floor plan mapped."""

from __future__ import annotations

import json

import pytest

from schemas import ExploreStatus, Scan, SlamStatus, Truth, keys
from services.explore.loop import map_figures
from services.maps.floorplan import random_floor_plan, reachable_free
from services.maps.map_io import load_map, save_map
from tests.helpers import Collector, wait_for
from tests.integration.a1m8_support import emulator_port

pytestmark = pytest.mark.integration


def test_explore_on_the_a1m8_driver_reading_an_emulator_that_follows_the_sim(services, client, tmp_path):
    plan = random_floor_plan(1, width_m=7.0, height_m=5.0, door_m=(0.8, 0.9))  # two rooms
    save_map(str(tmp_path / "world"), plan.map)
    x, y, th = plan.start
    start = f"{x:.3f},{y:.3f},{th:.3f}"
    world = str(tmp_path / "world.yaml")
    scans, truth, status = Collector(Scan), Collector(Truth), Collector(ExploreStatus)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truth)
    client.bus.subscribe(keys.EXPLORE_STATUS, ExploreStatus, status)

    services.start("sim", "--map", world, "--start", start, "--no-scan")
    emu = services.start("a1m8-emulator", "--map", world, "--pose", start, "--pose-key", keys.SIM_TRUTH)
    port = emulator_port(emu)
    driver = services.start("a1m8", "--port", port)
    wait_for(lambda: "following the robot pose" in emu.log(), 20.0, what="the emulator following sim/truth")
    scans.wait(3, timeout_s=30.0)
    services.start("slam", "--initial-pose", start, "--maps-dir", str(tmp_path))
    services.start("safety")
    services.start("planner")
    explore = services.start("explore")
    wait_for(lambda: {"sim", "a1m8", "slam", "safety", "planner", "explore"}
             <= client.bus.alive_services(timeout_s=0.5), 40.0, what="the stack's liveliness")
    wait_for(lambda: client.bus.get_latest(keys.EXPLORE_STATUS, ExploreStatus, timeout_s=0.5), 10.0,
             what="latched explore status")

    replies = client.bus.query(keys.EXPLORE_START, json.dumps({"name": "a1m8map"}).encode(), timeout_s=5.0)
    assert replies and replies[0].ok, replies
    final = wait_for(lambda: status.last if status.last is not None and status.last.state in ("done", "failed")
                     else None, 300.0, interval_s=0.2, what="exploration to end")
    assert final.state == "done", (final, explore.log()[-3000:])
    wait_for(lambda: "map saved" in status.last.message, 20.0, what="map saved message")

    # every scan came from the driver (the sim published none), and they moved with the robot
    assert len(scans.items) > 100
    assert {s.source for s in scans.items} == {"a1m8"}
    assert truth.last.collisions == 0
    moved = [t for t in truth.items if abs(t.vx) + abs(t.vy) > 0.05]
    assert moved, "the robot never drove"
    # SLAM ran its back end (loop closure on): key frames in the pose graph
    slam = wait_for(lambda: client.bus.get_latest(keys.SLAM_STATUS, SlamStatus, timeout_s=0.5), 10.0,
                    what="SLAM status")
    assert slam.nodes > 0, slam
    # the saved map covers the reachable free space
    grid = load_map(str(tmp_path / "a1m8map.yaml")).to_occupancy_grid()
    coverage, recall = map_figures(plan.map, grid, reachable_free(plan.map, plan.start[:2], 0.2))
    assert coverage >= 0.95 and recall >= 0.9, (coverage, recall)
    assert driver.alive() and emu.alive()
