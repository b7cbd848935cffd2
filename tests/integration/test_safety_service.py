"""`lasernav safety` between real command sources and a real `lasernav sim`, on a real router.

The sim obeys only `cmd_vel`, which only the safety layer publishes; sources publish on
`cmd_vel/{source}`. Ground truth (sim/truth) judges motion and collisions.
"""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest

from schemas import Goal, NavStatus, OccupancyGrid, SafetyStatus, Truth, Twist, keys
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for, wait_ready

pytestmark = pytest.mark.integration
MAZE_START = "1.5,1.5,0"


def start(services, client, *safety_args: str, sim_args=("--map", "generic"), scan_timeout_s: str | None = "1.0"):
    """sim + safety. The scan timeout is 1 s but where staleness is the subject (``None``: the
    0.25 s default, under two scan periods: on a loaded machine a late scan stops the robot)."""
    if scan_timeout_s is not None:
        safety_args = ("--scan-timeout-s", scan_timeout_s, *safety_args)
    truths, outs, statuses = Collector(Truth), Collector(Twist), Collector(SafetyStatus)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    client.bus.subscribe(keys.CMD_VEL, Twist, outs)
    client.bus.subscribe(keys.SAFETY_STATUS, SafetyStatus, statuses)
    services.start("sim", *sim_args)
    safety = services.start("safety", *safety_args)
    wait_for(lambda: {"sim", "safety"} <= client.bus.alive_services(timeout_s=0.5), 30.0, what="sim + safety alive")
    truths.wait(1, 10.0)
    statuses.wait(1, 10.0, where=lambda s: s.state == "ok")  # scans arrive: not stale
    return safety, truths, outs, statuses


class Source:
    """A command source publishing one Twist at ``rate_hz`` on cmd_vel/{name} from a thread."""

    def __init__(self, bus, name: str, vx: float = 0.0, vy: float = 0.0, rate_hz: float = 10.0) -> None:
        self.bus, self.name, self.v, self.rate_hz = bus, name, (vx, vy, 0.0), rate_hz
        self.sent = 0
        self.last_sent = 0.0  # time.monotonic() of the last put
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "Source":
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else 0.0
        while not self._stop.is_set():
            vx, vy, wz = self.v
            self.bus.publish(keys.cmd_vel_source_key(self.name), Twist(time.time(), vx, vy, wz, self.name))
            self.last_sent = time.monotonic()
            self.sent += 1
            if period:
                self._stop.wait(period)


def speed(t: Truth) -> float:
    return math.hypot(t.vx, t.vy)


def test_teleop_overrides_planner_and_planner_resumes_when_teleop_times_out(services, client):
    safety, truths, outs, statuses = start(services, client)
    with Source(client.bus, "planner", vx=0.2):
        wait_for(lambda: truths.last.vx > 0.15, 10.0, what="the planner driving forward")
        assert outs.last.source == "planner"
        with Source(client.bus, "teleop", vy=0.2) as teleop:
            wait_for(lambda: truths.last.vy > 0.15 and abs(truths.last.vx) < 1e-6, 10.0,
                     what="teleop strafing, the planner overridden")
            assert statuses.wait(1, 5.0, where=lambda s: s.source == "teleop")
            n = len(outs.items)
            time.sleep(0.5)  # an observation window: while teleop is fresh the planner never drives
            assert {o.source for o in outs.items[n:]} == {"teleop"}
        wait_for(lambda: truths.last.vx > 0.15 and abs(truths.last.vy) < 1e-6, 10.0,
                 what="the planner resumed after teleop timed out")
        # not before teleop's 0.5 s timeout, counted from its last put (a late join or poll only adds to it)
        assert time.monotonic() - teleop.last_sent >= 0.3
        statuses.wait(1, 5.0, where=lambda s: s.source == "planner" and s.stamp > time.time() - 2.0)
    # every source gone: the deadman brings the robot to rest, the last output is a zero
    wait_for(lambda: speed(truths.last) < 1e-6, 10.0, what="robot at rest after the deadman")
    wait_for(lambda: outs.last.vx == outs.last.vy == outs.last.wz == 0.0, 5.0, what="a final zero Twist")
    assert safety.alive() and "Traceback" not in safety.log()


def test_flood_from_a_lower_source_cannot_starve_teleop(services, client, router):
    safety, truths, outs, statuses = start(services, client)
    flood_bus = open_client_bus(router, name="flood")
    try:
        with Source(flood_bus, "explore", vx=0.3, rate_hz=0) as flood, Source(client.bus, "teleop", vy=0.15) as tele:
            wait_for(lambda: flood.sent > 2000 and tele.sent > 5, 20.0, what="flood running")
            n = len(outs.items)
            t0 = time.monotonic()
            time.sleep(2.0)  # an observation window under the flood
            window = outs.items[n:]
            elapsed = time.monotonic() - t0
            rate = flood.sent
        assert window, "no output during the flood"
        assert {o.source for o in window} == {"teleop"}, {o.source for o in window}
        assert all(o.vx == 0.0 and o.vy == pytest.approx(0.15) for o in window)
        assert len(window) >= 0.5 * 20 * elapsed  # kept its output rate (20 Hz + events, capped at 100 Hz)
        assert len(window) <= 100 * elapsed * 1.5 + 5  # the flood did not turn into an output flood
        assert truths.last.vy == pytest.approx(0.15) and abs(truths.last.vx) < 1e-6
        assert rate > 2000
    finally:
        flood_bus.close()
    assert safety.alive()


def test_stale_scan_stops_the_robot_and_fresh_scans_let_it_go(services, client):
    safety, truths, outs, statuses = start(services, client, scan_timeout_s=None)
    with Source(client.bus, "teleop", vx=0.2):
        wait_for(lambda: truths.last.vx > 0.15, 10.0, what="driving")
        client.bus.get("sim/config", json.dumps({"rate_hz": 0.1}).encode())  # the lidar goes quiet
        st = statuses.wait(1, 10.0, where=lambda s: s.state == "stale")[-1]
        assert "no scan" in st.message
        wait_for(lambda: speed(truths.last) < 1e-6, 5.0, what="robot stopped on a stale scan")
        n = len(outs.items)
        time.sleep(0.5)  # observation window: teleop still commands, the base only gets zeros
        assert outs.items[n:] and all(o.vx == 0.0 and o.vy == 0.0 for o in outs.items[n:])
        client.bus.get("sim/config", json.dumps({"rate_hz": 7.0}).encode())
        wait_for(lambda: truths.last.vx > 0.15, 15.0, what="driving again once scans are back")
    assert safety.alive()


def test_lock_stops_everything_until_unlocked_and_bad_payloads_are_survived(services, client):
    safety, truths, outs, statuses = start(services, client)
    with Source(client.bus, "teleop", vx=0.2):
        wait_for(lambda: truths.last.vx > 0.15, 10.0, what="driving")
        client.bus.publish(keys.SAFETY_LOCK, json.dumps({"locked": True, "reason": "e-stop test"}).encode())
        st = statuses.wait(1, 5.0, where=lambda s: s.state == "stopped")[-1]
        assert st.message == "locked: e-stop test"
        wait_for(lambda: speed(truths.last) < 1e-6, 5.0, what="robot stopped by the lock")
        assert json.loads(client.bus.get(keys.SAFETY_LOCK)[0]) == {"locked": True, "reason": "e-stop test"}
        client.bus.publish(keys.SAFETY_LOCK, b"false")  # a bare false does not unlock
        for junk in (b"\x00\xffjunk", b"{}", json.dumps({"vx": "fast"}).encode()):
            client.bus.publish(keys.cmd_vel_source_key("teleop"), junk)
        time.sleep(0.5)  # observation window: still locked
        assert speed(truths.last) < 1e-6
        client.bus.publish(keys.SAFETY_LOCK, json.dumps({"locked": False}).encode())
        wait_for(lambda: truths.last.vx > 0.15, 10.0, what="driving after unlock")
    assert safety.alive()
    log = safety.log()
    assert "dropped bad payload on 'robot/cmd_vel/teleop'" in log and "Traceback" not in log


def test_limits_are_read_only_over_the_bus_unless_allowed(services, client):
    safety, truths, outs, statuses = start(services, client)
    cfg = json.loads(client.bus.get("safety/config")[0])
    assert cfg["max_vx_mps"] == pytest.approx(0.5) and cfg["stop_distance_m"] == pytest.approx(0.25)
    replies = client.bus.query("safety/config", json.dumps({"max_vx_mps": 20.0}).encode())
    assert replies and not replies[0].ok
    assert "read-only" in json.loads(replies[0].payload)["error"]
    describe = json.loads(client.bus.get("safety/config/describe")[0])
    assert describe["max_vx_mps"]["read_only"] is True
    with Source(client.bus, "teleop", vx=3.0):  # asks for more than the limit
        wait_for(lambda: truths.last.vx > 0.45, 10.0, what="driving at the limit")
        time.sleep(0.3)  # observation window
        assert max(o.vx for o in outs.items) == pytest.approx(0.5)
    assert safety.stop() == 0

    open_ = services.start("safety", "--allow-limit-changes", "--max-vx-mps", "0.3", namespace="robot")
    # the second one's config answers (the log line can come before its queryable reaches the router)
    wait_for(lambda: any(json.loads(p)["max_vx_mps"] == pytest.approx(0.3)
                         for p in client.bus.get("safety/config", timeout_s=1.0)) or not open_.alive(), 30.0,
             interval_s=0.1, what="second safety's config")
    assert open_.alive(), open_.log()
    new = json.loads(client.bus.get("safety/config", json.dumps({"max_vx_mps": 0.2}).encode())[0])
    assert new["max_vx_mps"] == pytest.approx(0.2)
    bad = client.bus.query("safety/config", json.dumps({"max_vx_mps": 20.0}).encode())
    assert bad and not bad[0].ok and "<=" in json.loads(bad[0].payload)["error"]  # ranges still hold


def test_false_map_through_a_wall_stops_short_of_it(services, client):
    """The planner plans on a map whose wall at y = 3 is erased and drives straight at it, its own
    obstacle stop off (a planner bug): the safety layer stops the robot short of the real wall."""
    from services.maps.map_io import load_map, resolve_map_argument

    true_map = load_map(resolve_map_argument("maze"))
    false = true_map.to_occupancy_grid(stamp=time.time())
    data = false.data.copy()
    rows = (np.arange(false.height) + 0.5) * false.resolution + false.origin_y
    data[(rows > 2.7) & (rows < 3.3), 4:-4] = 0  # erase the wall between y = 2.9 and 3.1
    false.data = data
    client.bus.latched("test/false_map").put(false)
    safety, truths, outs, statuses = start(services, client, sim_args=("--map", "maze", "--start", MAZE_START))
    nav = Collector(NavStatus)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, nav)
    planner = services.start("planner", "--map-key", "test/false_map", "--pose-key", "sim/truth",
                             "--stop-distance-m", "0", "--blocked-timeout-s", "60")
    wait_for(lambda: "planner" in client.bus.alive_services(timeout_s=0.5), 60.0, what="planner alive")
    goal = Goal(x=1.5, y=4.5)
    wait_for(lambda: (client.bus.publish(keys.GOAL, goal) or True) and nav.last is not None
             and nav.last.state == "navigating", 20.0, interval_s=0.5, what="navigating on the false map")
    wait_for(lambda: truths.last.y > 1.8, 20.0, what="the robot heading for the wall")
    st = statuses.wait(1, 30.0, where=lambda s: s.state == "stopped" and s.source == "planner")[-1]
    rest = wait_for(lambda: truths.last if speed(truths.last) < 1e-6 and truths.last.y > 2.0 else None, 10.0,
                    what="robot at rest in front of the wall")
    time.sleep(1.0)  # observation window: the planner keeps pushing
    last = truths.last
    assert last.collisions == 0
    # it may inch forward (each restart is slower, so its stop zone shorter) up to the stop distance
    assert -0.01 < last.y - rest.y < 0.06
    assert max(t.y for t in truths.items) <= last.y + 0.01
    gap = 2.9 - last.y - 0.2  # wall face at y = 2.9, robot radius 0.2
    assert abs(gap - 0.25) <= 0.08, (gap, st)
    assert nav.last.state == "navigating"  # the planner itself never noticed
    assert planner.alive() and safety.alive()


def test_slam_paused_stops_the_planner_driven_robot_and_it_resumes(services, client):
    """The issue's case: SLAM paused (SIGSTOP) while the planner drives on its pose. The safety
    layer holds the planner once poses stop (stale pose) and the robot comes to rest well within
    the planner's 0.35 m stop distance; when SLAM continues, navigation goes on."""
    import os
    import signal

    from schemas import Pose

    safety, truths, outs, statuses = start(services, client, sim_args=("--map", "maze", "--start", MAZE_START))
    slam = services.start("slam", "--initial-pose", MAZE_START)
    planner = services.start("planner")
    poses, nav = Collector(Pose), Collector(NavStatus)
    client.bus.subscribe(keys.POSE, Pose, poses)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, nav)
    wait_for(lambda: {"slam", "planner"} <= client.bus.alive_services(timeout_s=0.5), 60.0, what="slam + planner")
    wait_for(lambda: client.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=0.5), 30.0, what="a SLAM map")
    wait_ready(client.bus, "planner")  # its token shows before its goal subscriber; the goal is put once
    client.bus.publish(keys.GOAL, Goal(x=4.5, y=1.5))  # along the first corridor
    wait_for(lambda: speed(truths.last) > 0.1, 30.0, what="the planner driving")
    os.kill(slam.popen.pid, signal.SIGSTOP)
    try:
        t_stop = time.monotonic()
        last_pose_t = poses.times[-1]
        st = statuses.wait(1, 10.0, where=lambda s: s.state == "stale" and s.source == "planner")[-1]
        assert "no pose" in st.message
        # where the robot was when the last pose was taken vs where it comes to rest
        at_last_pose = next(t for t, tt in zip(reversed(truths.items), reversed(truths.times)) if tt <= last_pose_t)
        rest = wait_for(lambda: truths.last if speed(truths.last) < 1e-6 else None, 10.0, what="robot at rest")
        driven = math.hypot(rest.x - at_last_pose.x, rest.y - at_last_pose.y)
        assert driven < 0.35, driven
        time.sleep(0.5)  # observation window: the planner still commands, the base gets zeros
        assert speed(truths.last) < 1e-6 and planner.alive()
        assert time.monotonic() - t_stop < 30.0
    finally:
        os.kill(slam.popen.pid, signal.SIGCONT)
    wait_for(lambda: speed(truths.last) > 0.05 or (nav.last is not None and nav.last.state == "reached"), 30.0,
             what="navigation going on once SLAM continues")
    assert truths.last.collisions == 0
