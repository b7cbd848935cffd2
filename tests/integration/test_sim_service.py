"""`lasernav sim` on a real router: scans at rate, Twist moves Truth, garbage, deadman, signals, bad maps."""

from __future__ import annotations

import json
import math
import subprocess
import time

import numpy as np
import pytest

from schemas import Scan, Truth, Twist, keys
from tests.conftest import REPO, _env, lasernav_cmd
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def start_sim(services, client, *args):
    proc = services.start("sim", *args)
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    wait_for(lambda: "sim" in client.bus.alive_services(0.5) or not proc.alive(), 15.0, what="sim liveliness")
    assert proc.alive(), proc.log()
    truths.wait(2, timeout_s=10.0)
    return proc, truths


def settled(truths, quiet_s=0.3):
    """Wait until the truth pose stopped changing; return the last Truth."""
    def still():
        items = truths.items
        recent = [t for t in items if t.stamp >= items[-1].stamp - quiet_s]
        return items[-1] if len(recent) > 3 and recent[0].x == recent[-1].x and recent[0].y == recent[-1].y else None
    return wait_for(still, 10.0, what="robot at rest")


def test_scans_arrive_at_the_configured_rate(services, client):
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    proc, truths = start_sim(services, client, "--rate-hz", "10", "--seed", "3")
    got = scans.wait(12, timeout_s=15.0)
    times = scans.times
    wall_rate = (len(times) - 1) / (times[-1] - times[0])
    assert 3.0 < wall_rate < 20.0  # loose: the machine is shared; the exact check is on the stamps
    stamps = np.array([s.stamp for s in got])
    assert np.allclose(np.diff(stamps), 0.1, atol=1e-6)  # exact in sim time
    seqs = [s.seq for s in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for s in got:
        assert s.source == "sim" and s.scan_time == pytest.approx(0.1)
        assert 530 <= len(s) <= 630 and s.flag[0] == 1
        assert np.all(np.diff(s.device_angles_deg()) > 0)
        assert (s.dist_mm_q2 > 0).mean() > 0.5
    truth_times = truths.times[-20:]
    assert (len(truth_times) - 1) / (truth_times[-1] - truth_times[0]) > 10.0  # configured 30 Hz sim time
    assert proc.stop() == 0


def test_twist_moves_truth_the_expected_distance_and_deadman_stops(services, client):
    proc, truths = start_sim(services, client, "--start", "5,5,1.5707963", "--map", "generic", "--allow-limit-changes")
    t0 = settled(truths)
    assert (t0.x, t0.y) == pytest.approx((5.0, 5.0))
    # one Twist, then nothing: the deadman stops the robot after exactly 0.5 s of sim time
    client.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.4, vy=0.2, wz=0.0))
    wait_for(lambda: truths.last.x != t0.x, 5.0, what="robot moving")
    t1 = settled(truths)
    # facing +y: forward 0.4 * 0.5 along +y, left 0.2 * 0.5 along -x
    assert t1.y - t0.y == pytest.approx(0.2, abs=0.02)
    assert t1.x - t0.x == pytest.approx(-0.1, abs=0.01)
    assert t1.theta == pytest.approx(math.pi / 2, abs=1e-3)
    assert (t1.vx, t1.vy, t1.wz) == (0.0, 0.0, 0.0) and t1.collisions == 0

    # limits are settable at run time and clamp the command
    reply = client.bus.query("sim/config", json.dumps({"max_vx_mps": 0.2}).encode())
    assert reply and reply[0].ok and json.loads(reply[0].payload)["max_vx_mps"] == 0.2
    client.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=3.0))
    wait_for(lambda: truths.last.y != t1.y, 5.0, what="robot moving")
    t2 = settled(truths)
    assert t2.y - t1.y == pytest.approx(0.1, abs=0.02)
    assert proc.stop() == 0


def test_garbage_on_every_key_keeps_it_running_and_logging(services, client):
    proc, truths = start_sim(services, client)
    from schemas.codec import pack

    start = truths.last
    nan_twist = pack("Twist", {"stamp": 0.0, "vx": float("nan"), "vy": 0.0, "wz": float("inf"), "source": "x"})
    garbage = [b"", b"\x00\xff\xfe garbage", b"\x93\x01\x02\x03", b'{"vx": "fast"}',
               Twist(stamp=0.0, vx=1.0).encode()[:-3], nan_twist,
               b'{"x": 3.0, "y": 3.0, "theta": NaN}']  # a teleport to a NaN heading must be refused
    names = [keys.SCAN, keys.CMD_VEL, keys.POSE, keys.MAP, keys.GOAL, keys.GOAL_CANCEL, keys.PATH,
             keys.NAV_STATUS, keys.PLANNER_CELLS, keys.SIM_TRUTH, keys.A1M8_STATUS, "sim/map", "alive/sim"]
    for name in names:
        for payload in garbage:
            client.bus.publish(name, payload)
    for payload in garbage[1:]:
        for name in ("sim/config", "sim/pose"):
            replies = client.bus.query(name, payload, timeout_s=2.0)
            assert replies and not replies[0].ok, (name, payload)
    wait_for(lambda: "dropped bad payload on 'robot/cmd_vel'" in proc.log(), 5.0, what="warning logged")
    n = len(truths.items)
    truths.wait(n + 5, timeout_s=5.0)
    assert proc.alive()
    assert "Traceback" not in proc.log()
    assert client.bus.get("sim/config")
    last = truths.last
    assert (last.x, last.y, last.theta) == (start.x, start.y, start.theta)  # nothing moved the robot
    assert proc.stop() == 0


def test_speed_factor_and_sigterm_exits_zero_within_two_seconds(services, client):
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    proc, _truths = start_sim(services, client, "--speed", "4")
    got = scans.wait(30, timeout_s=15.0)[-25:]
    assert np.allclose(np.diff([s.stamp for s in got]), 1 / 7, atol=1e-6)  # sim-time spacing unchanged
    assert all(530 <= len(s) <= 630 and s.scan_time == pytest.approx(1 / 7) for s in got)
    times = scans.times[-25:]
    assert (len(times) - 1) / (times[-1] - times[0]) > 10.0  # 28 Hz of wall time nominally; loose
    t0 = time.monotonic()
    assert proc.stop(timeout_s=2.0) == 0
    assert time.monotonic() - t0 < 2.0


def run_sim(*args):
    return subprocess.run(lasernav_cmd("sim", *args, "--mode", "client", "--connect", "tcp/127.0.0.1:9",
                                       "--connect-wait-s", "1"),
                          capture_output=True, text=True, timeout=30, cwd=REPO, env=_env(), stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("case, expect", [
    ("missing", "file not found"),
    ("garbage", "not a readable image"),
    ("thresholds", "free_thresh < occupied_thresh"),
    ("no_image", "not found next to it"),
    ("inside_obstacle", "obstacle"),
    ("bad_start", "--start"),
    ("bad_seed", "--seed"),
    ("bad_lidar_yaw", "lidar_yaw_rad"),
])
def test_bad_map_or_start_exits_2_with_one_line(tmp_path, case, expect):
    args = []
    if case == "missing":
        args = ["--map", str(tmp_path / "nope.yaml")]
    elif case == "garbage":
        (tmp_path / "g.png").write_bytes(b"not an image at all")
        args = ["--map", str(tmp_path / "g.png")]
    elif case == "thresholds":
        (tmp_path / "t.yaml").write_text("image: t.png\nresolution: 0.05\norigin: [0, 0, 0]\n"
                                         "occupied_thresh: 0.1\nfree_thresh: 0.5\n")
        args = ["--map", str(tmp_path / "t.yaml")]
    elif case == "no_image":
        (tmp_path / "n.yaml").write_text("image: n.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
        args = ["--map", str(tmp_path / "n.yaml")]
    elif case == "inside_obstacle":
        args = ["--map", "generic", "--start", "0.05,0.05,0"]
    elif case == "bad_seed":
        args = ["--seed", "-1"]
    elif case == "bad_lidar_yaw":
        args = ["--lidar-yaw-rad", "nan"]  # used to pass validation and crash on the first scan
    else:
        args = ["--start", "1,two"]
    out = run_sim(*args)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and expect in errors[0], out.stderr
    assert "Traceback" not in out.stderr
