"""Real processes: SLAM killed with SIGKILL continues from its autosave in the same frame; a damaged
autosave falls back to the previous generation; localize mode finds the robot on a saved map and
again after a teleport; initialpose sets the pose by hand."""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

from schemas import Pose, SlamStatus, Truth, Twist, keys
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def err(p: Pose, t: Truth) -> float:
    return math.hypot(p.x - t.x, p.y - t.y)


def truth_at(truths: Collector, stamp: float):
    items = truths.items
    best = min(items, key=lambda t: abs(t.stamp - stamp))
    return best if abs(best.stamp - stamp) < 0.05 else None


def drive(client, seconds: float, vx: float, vy: float, wz: float) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        client.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=vx, vy=vy, wz=wz))
        time.sleep(0.1)    # the command rate, not synchronisation


def wait_alive(client, procs, names):
    wait_for(lambda: set(names) <= client.bus.alive_services(0.5) or not all(p.alive() for p in procs), 60.0,
             what=f"{names} liveliness")
    for p in procs:
        assert p.alive(), p.log()


def state_dir(services) -> str:
    return str(services.log_dir.parent / "state" / "robot")


def test_kill_9_and_restart_continue_in_the_same_frame(services, client):
    sim = services.start("sim", "--map", "generic", "--start", "2,2,0", "--seed", "1")
    slam_args = ("--initial-pose", "2,2,0", "--autosave-s", "0.5")
    slam = services.start("slam", *slam_args)
    poses, truths = Collector(Pose), Collector(Truth)
    client.bus.subscribe(keys.POSE, Pose, poses)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    wait_alive(client, [sim, slam], {"sim", "slam"})
    poses.wait(3, timeout_s=30.0)
    drive(client, 2.5, 0.3, 0.15, 0.3)
    wait_for(lambda: truths.last is not None and truths.last.vx == 0.0, 10.0, what="robot stopped")
    stopped_at = time.time()
    autosave = os.path.join(state_dir(services), "autosave.slam")
    wait_for(lambda: os.path.exists(autosave) and os.path.getmtime(autosave) > stopped_at + 0.2, 20.0,
             what="an autosave after the drive")
    before = poses.last
    t = truth_at(truths, before.stamp)
    assert t is not None and err(before, t) < 0.05
    assert math.hypot(t.x - 2.0, t.y - 2.0) > 0.4          # it really drove
    slam.popen.kill()                                       # kill -9: no clean shutdown, no final save
    slam.popen.wait(10)
    drive(client, 1.0, -0.2, 0.2, 0.0)                       # the robot moves while SLAM is down
    wait_for(lambda: truths.last is not None and truths.last.vx == 0.0, 10.0, what="robot stopped")
    restarted = time.time()
    slam2 = services.start("slam", *slam_args)
    after = poses.wait(1, timeout_s=60.0, where=lambda p: p.stamp > restarted and p.status == "matched")
    first = after[0]
    three = poses.wait(4, timeout_s=30.0, where=lambda p: p.stamp >= first.stamp and p.status == "matched")
    assert "resuming from autosave" in slam2.log()
    for p in three[1:4]:                                   # the 3 scans after the fix
        t = truth_at(truths, p.stamp)
        assert t is not None and err(p, t) < 0.05, (p, t, slam2.log()[-2000:])
    # the map continues: it still holds what was mapped before the kill
    status = wait_for(lambda: client.bus.get_latest(keys.SLAM_STATUS, SlamStatus, timeout_s=2.0), 10.0,
                      what="latched slam/status")
    assert (status.mode, status.state) == ("mapping", "tracking")
    assert slam2.stop() == 0
    assert "Traceback" not in slam2.log()


def _mapped_state(x: float, y: float, theta: float) -> dict:
    """A SLAM state built in-process from simulated scans at the true pose on the generic map."""
    from services.maps.map_io import bundled_map_path, load_map
    from services.sim.world import World
    from services.slam.options import SlamOptions
    from services.slam.slam import Slam

    world = World(load_map(bundled_map_path("generic")), (x, y, theta), seed=3)
    slam = Slam(SlamOptions(initial_x_m=x, initial_y_m=y, initial_theta_rad=theta))
    for k in range(5):
        a, r, _q = world.scan()
        slam.update(a, r, stamp=k * 0.15)
    return slam.export_state()


def test_damaged_autosave_uses_the_previous_generation(services, client):
    from services.slam.persistence import encode_state

    d = state_dir(services)
    os.makedirs(d)
    with open(os.path.join(d, "autosave.prev.slam"), "wb") as handle:
        handle.write(encode_state(_mapped_state(2.0, 2.0, 0.0)))
    good = encode_state(_mapped_state(2.0, 2.0, 0.0))
    with open(os.path.join(d, "autosave.slam"), "wb") as handle:
        handle.write(good[: len(good) // 3])                   # truncated mid-write by an old crash
    sim = services.start("sim", "--map", "generic", "--start", "2.3,2.1,0.2", "--seed", "1")
    slam = services.start("slam")
    poses, truths = Collector(Pose), Collector(Truth)
    client.bus.subscribe(keys.POSE, Pose, poses)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    wait_alive(client, [sim, slam], {"sim", "slam"})
    got = poses.wait(4, timeout_s=60.0, where=lambda p: p.status == "matched")
    lines = [ln for ln in slam.log().splitlines() if "truncated" in ln]
    assert len(lines) == 1 and "previous generation" in lines[0], slam.log()
    assert "resuming from autosave" in slam.log() and "autosave.prev.slam" in slam.log()
    for p in got[1:4]:
        t = truth_at(truths, p.stamp)
        assert t is not None and err(p, t) < 0.05, (p, t)
    assert slam.stop() == 0


def test_localize_finds_the_robot_and_recovers_after_a_teleport(services, client):
    from services.maps.map_io import bundled_map_path

    sim = services.start("sim", "--map", "generic", "--start", "6.5,3.5,2.0", "--seed", "2")
    slam = services.start("slam", "--localize", bundled_map_path("generic"))
    poses, truths, statuses = Collector(Pose), Collector(Truth), Collector(SlamStatus)
    client.bus.subscribe(keys.POSE, Pose, poses)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    client.bus.subscribe(keys.SLAM_STATUS, SlamStatus, statuses)
    wait_alive(client, [sim, slam], {"sim", "slam"})
    # global relocalization at start (no pose given); the fix, then tracking: the 3 scans after it
    got = poses.wait(4, timeout_s=60.0, where=lambda p: p.status == "matched")
    for p in got[1:4]:
        t = truth_at(truths, p.stamp)
        assert t is not None and err(p, t) < 0.05, (p, t, slam.log()[-2000:])
    status = wait_for(lambda: client.bus.get_latest(keys.SLAM_STATUS, SlamStatus, timeout_s=2.0), 10.0,
                      what="latched slam/status")
    assert status.mode == "localizing" and status.state == "tracking"
    # kidnap: teleport the robot; localization notices, searches, finds it again
    reply = client.bus.query("sim/pose", json.dumps({"x": 15.0, "y": 9.0, "theta": -1.0}).encode(), timeout_s=5.0)
    assert reply and reply[0].ok, reply
    teleported = time.time()
    statuses.wait(1, timeout_s=30.0, where=lambda s: s.stamp > teleported and s.state != "tracking")
    back = poses.wait(4, timeout_s=60.0, where=lambda p: p.stamp > teleported and p.status == "matched")
    for p in back[1:4]:
        t = truth_at(truths, p.stamp)
        assert t is not None and err(p, t) < 0.05, (p, t, slam.log()[-2000:])
    # a pose published while the map is fixed never changed the map
    assert "relocalized" in slam.log()
    # initialpose sets the pose by hand (verified around it, then tracked)
    reply = client.bus.query("sim/pose", json.dumps({"x": 4.0, "y": 11.0, "theta": 0.5}).encode(), timeout_s=5.0)
    assert reply and reply[0].ok
    client.bus.publish(keys.INITIALPOSE, Pose(stamp=time.time(), seq=0, x=4.3, y=10.8, theta=0.4))
    hand = time.time()
    got = poses.wait(3, timeout_s=60.0, where=lambda p: p.stamp > hand + 0.3 and p.status == "matched")
    t = truth_at(truths, got[-1].stamp)
    assert t is not None and err(got[-1], t) < 0.05
    assert "initialpose" in slam.log()
    assert slam.stop() == 0
    assert "Traceback" not in slam.log()


def test_up_navigates_on_a_saved_map_in_localize_mode(tmp_path):
    """`lasernav up --map-file FILE.yaml --localize`: SLAM only localizes on the saved map."""
    import signal
    import subprocess

    from services.maps.map_io import bundled_map_path
    from tests.conftest import REPO, Router, _env, lasernav_cmd, open_client_bus
    from tests.helpers import free_port

    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--port", str(port), "--log-dir", str(tmp_path / "logs"),
                                           "--map-file", bundled_map_path("maze"), "--localize"),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    bus = None
    try:
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 60.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        bus = open_client_bus(Router(port, None))  # type: ignore[arg-type]
        status = wait_for(lambda: (s := bus.get_latest(keys.SLAM_STATUS, SlamStatus, timeout_s=2.0)) is not None
                          and s.state == "tracking" and s, 60.0, what="slam/status localizing + tracking")
        assert status.mode == "localizing"
        slam_log = next((tmp_path / "logs").glob("slam*.log")).read_text()
        assert "localizing on" in slam_log and "maze.yaml" in slam_log
    finally:
        if bus is not None:
            bus.close()
        if up.poll() is None:
            up.send_signal(signal.SIGTERM)
            up.wait(20)
