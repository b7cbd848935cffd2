"""`lasernav sim` + `lasernav slam` on a real router: pose follows Truth, latched map, save, reset, garbage."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from schemas import OccupancyGrid, Pose, Scan, Truth, Twist, keys
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def start_pair(services, client, *slam_args):
    sim = services.start("sim", "--map", "generic", "--start", "2,2,0", "--seed", "1")
    slam = services.start("slam", "--initial-pose", "2,2,0", *slam_args)
    poses, truths = Collector(Pose), Collector(Truth)
    client.bus.subscribe(keys.POSE, Pose, poses)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    wait_for(lambda: {"sim", "slam"} <= client.bus.alive_services(0.5) or not (sim.alive() and slam.alive()),
             20.0, what="sim and slam liveliness")
    assert sim.alive(), sim.log()
    assert slam.alive(), slam.log()
    poses.wait(3, timeout_s=20.0)
    return sim, slam, poses, truths


def truth_at(truths, stamp):
    items = truths.items
    best = min(items, key=lambda t: abs(t.stamp - stamp))
    return best if abs(best.stamp - stamp) < 0.05 else None


def test_pose_follows_truth_map_is_latched_and_saved(services, client, tmp_path):
    sim, slam, poses, truths = start_pair(services, client, "--maps-dir", str(tmp_path / "maps"))
    first = poses.items[-1]
    assert (first.x, first.y) == pytest.approx((2.0, 2.0), abs=0.03)
    # drive ~1.5 s forward while turning (cmd_vel at 10 Hz)
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:
        client.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.3, vy=0.1, wz=0.4))
        time.sleep(0.1)   # the command rate, not synchronisation
    wait_for(lambda: truths.last is not None and truths.last.vx == 0.0, 10.0, what="robot stopped (deadman)")
    start_stamp = first.stamp
    moved = wait_for(lambda: [p for p in poses.items if p.stamp > start_stamp + 1.9] or None, 20.0,
                     what="poses after the drive")
    checked = 0
    for p in poses.items:
        t = truth_at(truths, p.stamp)
        if t is None:
            continue
        assert math.hypot(p.x - t.x, p.y - t.y) < 0.05, (p, t)
        assert abs(math.atan2(math.sin(p.theta - t.theta), math.cos(p.theta - t.theta))) < math.radians(2.0)
        assert 0.0 <= p.score <= 1.0 and p.update_ms > 0
        checked += 1
    assert checked >= 10 and moved
    last_truth = truths.last
    assert math.hypot(last_truth.x - 2.0, last_truth.y - 2.0) > 0.3      # it really drove

    # a late subscriber gets the map with a get (latched)
    grid = wait_for(lambda: client.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=2.0), 10.0, what="latched map")
    assert grid.resolution == pytest.approx(0.05) and grid.width > 50 and grid.height > 50
    assert (grid.data > 50).sum() > 100 and ((grid.data >= 0) & (grid.data < 25)).sum() > 1000

    # save writes a ROS map_server pair that loads back
    from services.maps.map_io import load_map

    reply = client.bus.query("slam/save", json.dumps({"name": "saved"}).encode(), timeout_s=5.0)
    assert reply and reply[0].ok, reply
    body = json.loads(reply[0].payload)
    assert body["yaml"] == str(tmp_path / "maps" / "saved.yaml") and body["state"].endswith("saved.slam")
    img = load_map(body["yaml"])
    assert img.occupied.sum() > 100 and img.resolution == pytest.approx(0.05)
    bad = client.bus.query("slam/save", json.dumps({"nopath": 1}).encode(), timeout_s=5.0)
    assert bad and not bad[0].ok and b"name" in bad[0].payload
    # a save request names a map, not a path; an existing map is replaced only when asked
    for unsafe in (str(tmp_path / "abs"), "../up", "sub/dir"):
        bad = client.bus.query("slam/save", json.dumps({"name": unsafe}).encode(), timeout_s=5.0)
        assert bad and not bad[0].ok, unsafe
    assert not (tmp_path / "abs.yaml").exists() and not (tmp_path / "up.yaml").exists()
    again = client.bus.query("slam/save", json.dumps({"name": "saved"}).encode(), timeout_s=5.0)
    assert again and not again[0].ok and b"already exists" in again[0].payload
    again = client.bus.query("slam/save", json.dumps({"name": "saved", "overwrite": True}).encode(), timeout_s=5.0)
    assert again and again[0].ok

    # config is queryable and settable
    cfg = client.bus.query("slam/config", timeout_s=5.0)
    assert cfg and cfg[0].ok and json.loads(cfg[0].payload)["matcher"] == "fast"
    cfg = client.bus.query("slam/config", json.dumps({"w": 2.0}).encode(), timeout_s=5.0)
    assert cfg and not cfg[0].ok

    # reset: back to the given pose, fresh map (the robot has moved: the first pose after it is the new origin)
    n = len(poses.items)
    reply = client.bus.query("slam/reset", json.dumps({"x": 1.0, "y": 3.0, "theta": 0.5}).encode(), timeout_s=5.0)
    assert reply and reply[0].ok
    after = wait_for(lambda: [p for p in poses.items[n:] if p.seq == 1], 10.0, what="first pose after the reset")
    assert (after[0].x, after[0].y, after[0].theta) == pytest.approx((1.0, 3.0, 0.5))
    bad = client.bus.query("slam/reset", json.dumps({"x": "far"}).encode(), timeout_s=5.0)
    assert bad and not bad[0].ok and b"numbers" in bad[0].payload
    assert sim.alive() and slam.alive()
    assert slam.stop() == 0
    assert "processed" in slam.log()


def test_garbage_and_empty_scans_are_logged_and_survived(services, client):
    slam = services.start("slam", "--initial-pose", "0,0,0")
    poses = Collector(Pose)
    client.bus.subscribe(keys.POSE, Pose, poses)
    wait_for(lambda: "slam" in client.bus.alive_services(0.5) or not slam.alive(), 20.0, what="slam liveliness")
    empty = Scan.from_polar(np.linspace(-3, 3, 400), np.zeros(400), stamp=time.time())

    def send_bad_and_check():
        # liveliness comes before the subscription is declared: resend until both are logged
        client.bus.publish(keys.SCAN, b"\x00garbage\xff")
        client.bus.publish(keys.SCAN, empty)
        return "dropped bad payload" in slam.log() and "valid returns" in slam.log()

    wait_for(send_bad_and_check, 20.0, interval_s=0.2, what="two warning lines")
    assert slam.alive()
    # a good scan afterwards is processed
    angles = np.linspace(-math.pi, math.pi, 500, endpoint=False)
    ranges = 2.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))   # a 4 m x 4 m square room
    client.bus.publish(keys.SCAN, Scan.from_polar(angles, ranges, stamp=time.time()))
    got = poses.wait(1, timeout_s=10.0)
    assert (got[0].x, got[0].y) == pytest.approx((0.0, 0.0))
    assert "Traceback" not in slam.log()
    assert slam.stop() == 0
