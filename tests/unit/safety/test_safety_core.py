"""The safety pipeline (mux -> smoother -> collision monitor, staleness, lock), clock passed in."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.safety.collision_monitor import MonitorOptions
from services.safety.core import SafetyCore, SafetyOptions
from services.safety.mux import MuxOptions
from services.safety.smoother import SmootherOptions

FAST = SmootherOptions(accel_vx_mps2=100.0, accel_vy_mps2=100.0, accel_wz_radps2=100.0,
                       decel_vx_mps2=100.0, decel_vy_mps2=100.0, decel_wz_radps2=100.0)


def open_scan(n: int = 360, r: float = 6.0):
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    return a, np.full(n, r)


def wall_ahead(x_m: float):
    """Polar returns of a wall x = x_m in front, plus open space elsewhere."""
    a = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    r = np.full(a.shape, 6.0)
    front = np.abs(a) < 1.3
    r[front] = x_m / np.cos(a[front])
    return a, r


def core(**kw) -> SafetyCore:
    return SafetyCore(SafetyOptions(smoother=kw.pop("smoother", FAST), **kw))


def test_no_scan_yet_is_stale_and_a_fresh_scan_lets_it_drive():
    c = core()
    c.on_command("teleop", 0.3, 0.0, 0.0, 0.0)
    r = c.step(0.0)
    assert r.status.state == "stale" and r.cmd == (0.0, 0.0, 0.0) and "no scan yet" in r.status.message
    c.on_scan(*open_scan(), 0.01)
    r = c.step(0.05)
    assert r.status.state == "ok" and r.status.source == "teleop" and r.cmd[0] == pytest.approx(0.3)


def test_stale_scan_stops_at_once_after_the_timeout():
    c = core(scan_timeout_s=0.25)
    t = 0.0
    c.on_scan(*open_scan(), t)
    states = []
    while t < 1.0:
        c.on_command("planner", 0.4, 0.0, 0.0, t)
        r = c.step(t)
        states.append((round(t, 2), r.status.state, r.cmd))
        t += 0.05
    moving = [s for s in states if s[2] and s[2][0] > 0]
    assert moving and max(s[0] for s in moving) <= 0.25 + 1e-9  # last scan at 0: nothing moves after 0.25 s
    assert all(s[1] == "stale" and s[2] == (0.0, 0.0, 0.0) for s in states if s[0] > 0.26)


def test_deadman_ramps_down_then_final_zeros_then_silence():
    c = core(smoother=SmootherOptions(decel_vx_mps2=2.0), mux=MuxOptions(default_timeout_s=0.5))
    c.smoother.set_current((0.4, 0.0, 0.0))
    c.on_command("teleop", 0.4, 0.0, 0.0, 0.0)
    outs, braking = [], []
    for i in range(40):
        t = i * 0.05
        c.on_scan(*open_scan(), t)
        outs.append(c.step(t).cmd)
        braking.append(c.braking)
    assert braking[:10] == [False] * 10 and braking[11] is True  # teleop fresh until 0.5 s, then the ramp
    first_zero = next(i for i, o in enumerate(outs) if o == (0.0, 0.0, 0.0))
    assert not c.braking
    assert 0.5 < first_zero * 0.05 <= 0.5 + 0.2 + 0.05 + 1e-9  # timeout, then 0.4 m/s at 2 m/s^2
    assert outs[first_zero:first_zero + 3] == [(0.0, 0.0, 0.0)] * 3  # final zeros
    assert all(o is None for o in outs[first_zero + 3:])  # then silence


def test_lock_stops_everything_and_unlock_resumes():
    c = core()
    c.on_scan(*open_scan(), 0.0)
    c.on_command("teleop", 0.3, 0.0, 0.0, 0.0)
    assert c.step(0.0).cmd[0] == pytest.approx(0.3)
    assert c.on_lock(True, "e-stop", 0.01)
    r = c.step(0.02)
    assert r.cmd == (0.0, 0.0, 0.0) and r.status.state == "stopped" and r.status.message == "locked: e-stop"
    c.on_command("teleop", 0.3, 0.0, 0.0, 0.03)
    assert c.step(0.04).cmd == (0.0, 0.0, 0.0)
    c.on_lock(False, "", 0.05)
    c.on_command("teleop", 0.3, 0.0, 0.0, 0.06)
    assert c.step(0.07).cmd[0] == pytest.approx(0.3)


def test_stale_pose_holds_planner_but_not_teleop():
    c = core(pose_timeout_s=0.25)
    c.on_scan(*open_scan(), 0.0)
    c.on_command("planner", 0.4, 0.0, 0.0, 0.0)
    assert c.step(0.0).cmd[0] == pytest.approx(0.4)  # no localisation running at all: not watched
    c.on_pose("matched", 0.0)
    for i in range(1, 10):
        t = i * 0.05
        c.on_scan(*open_scan(), t)
        c.on_command("planner", 0.4, 0.0, 0.0, t)
        r = c.step(t)
        if t <= 0.25:
            assert r.cmd[0] == pytest.approx(0.4)
        else:
            assert r.cmd == (0.0, 0.0, 0.0) and r.status.state == "stale" and r.status.source == "planner"
    c.on_command("teleop", 0.2, 0.0, 0.0, 0.5)
    r = c.step(0.5)
    assert r.cmd[0] == pytest.approx(0.2) and r.status.source == "teleop"
    c.on_pose("lost", 0.55)  # fresh but lost: still held
    c.on_command("planner", 0.4, 0.0, 0.0, 1.2)
    c.on_scan(*open_scan(), 1.2)
    assert c.step(1.2).cmd == (0.0, 0.0, 0.0)
    c.on_pose("matched", 1.25)
    c.on_scan(*open_scan(), 1.25)
    assert c.step(1.25).cmd[0] == pytest.approx(0.4)


def test_wall_ahead_stops_and_the_robot_may_back_away():
    c = core()
    c.on_scan(*wall_ahead(0.56), 0.0)  # 0.36 m from the disc's front: in the zone at 0.5 m/s (0.25 + 0.125)
    c.on_command("planner", 0.5, 0.0, 0.0, 0.0)
    r = c.step(0.0)
    assert r.status.state == "stopped" and r.cmd == (0.0, 0.0, 0.0) and r.status.reason == "obstacle"
    assert r.status.nearest_m == pytest.approx(0.36, abs=1e-6)
    c.on_scan(*wall_ahead(0.59), 0.005)  # 0.39 m: outside the stop zone at full speed, slowed only
    c.on_command("planner", 0.5, 0.0, 0.0, 0.005)
    assert c.step(0.005).status.state == "slowed"
    c.on_command("teleop", -0.2, 0.0, 0.0, 0.01)
    r = c.step(0.01)
    assert r.cmd[0] == pytest.approx(-0.2) and r.status.state == "ok"


def test_slowdown_then_stop_ends_near_the_stop_distance():
    """A closed loop in one dimension: the robot at 0.5 m/s towards a wall, 10 Hz scans, 20 Hz steps,
    the base obeying each output at once: it must come to rest within 0.05 m of stop_distance_m."""
    mon = MonitorOptions(stop_distance_m=0.25, stop_time_s=0.25)
    c = core(smoother=SmootherOptions(), monitor=mon)
    x = 0.0
    wall = 3.0
    v = (0.0, 0.0, 0.0)
    for i in range(400):
        t = i * 0.05
        if i % 2 == 0:
            c.on_scan(*wall_ahead(wall - x), t)
        c.on_command("planner", 0.5, 0.0, 0.0, t)
        r = c.step(t)
        v = r.cmd if r.cmd is not None else (0.0, 0.0, 0.0)
        x += v[0] * 0.05
    gap = wall - x - mon.radius_m
    assert v == (0.0, 0.0, 0.0)
    assert abs(gap - mon.stop_distance_m) <= 0.05, gap


def test_set_options_keeps_state():
    c = core()
    c.on_scan(*open_scan(), 0.0)
    c.on_lock(True, "x", 0.0)
    c.set_options(SafetyOptions(smoother=SmootherOptions(max_vx_mps=0.2)))
    assert c.mux.lock_state.locked
    c.on_lock(False, "", 0.0)
    for i in range(10):
        c.on_scan(*open_scan(), i * 0.05)
        c.on_command("teleop", 1.0, 0.0, 0.0, i * 0.05)
        out = c.step(i * 0.05).cmd
    assert out[0] == pytest.approx(0.2)


def test_next_deadline_is_the_earliest_timeout():
    c = core(scan_timeout_s=0.25, pose_timeout_s=0.3, mux=MuxOptions(default_timeout_s=0.5))
    assert math.isinf(c.next_deadline(0.0))
    c.on_scan(*open_scan(), 1.0)
    c.on_command("teleop", 0.2, 0.0, 0.0, 0.9)
    c.on_pose("matched", 0.95)
    assert c.next_deadline(1.0) == pytest.approx(1.25)
    assert c.next_deadline(1.25) == pytest.approx(1.4)  # teleop's
    assert math.isinf(c.next_deadline(1.5))  # everything expired already
