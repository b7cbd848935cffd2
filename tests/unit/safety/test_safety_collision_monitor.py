"""Collision monitor on raw scan points: zones along the motion, disc and polygon footprints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.safety.collision_monitor import (CollisionMonitor, MonitorOptions, parse_polygon, polygon_clearance,
                                               sweep_poses)

RECT = ((0.3, 0.2), (-0.3, 0.2), (-0.3, -0.2), (0.3, -0.2))


def wall_x(x_m: float, n: int = 200, half_m: float = 3.0) -> np.ndarray:
    """Points of a wall x = x_m across the robot's path (robot frame)."""
    return np.stack([np.full(n, x_m), np.linspace(-half_m, half_m, n)], axis=1)


def test_polygon_clearance_signed_distance():
    poly = np.asarray(RECT)
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.6, 0.6], [0.25, 0.0]])
    c = polygon_clearance(pts, poly)
    assert c == pytest.approx([-0.2, 0.2, 0.3, math.hypot(0.3, 0.4), -0.05])


def test_sweep_poses_follow_the_arc_exactly():
    poses = sweep_poses((0.5, 0.0, 0.5), math.pi / 2, 1.0)  # radius 1 m, a quarter circle of length pi/2
    assert poses[0] == pytest.approx([0, 0, 0])
    assert poses[-1] == pytest.approx([1.0, 1.0, math.pi / 2], abs=1e-9)
    d = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    assert d.max() <= 0.02 + 1e-9
    omni = sweep_poses((0.0, 0.3, 0.0), 0.6, 1.0)
    assert omni[-1] == pytest.approx([0.0, 0.6, 0.0])
    assert sweep_poses((0.0, 0.0, 0.0), 1.0, 1.0).shape == (1, 3)


def test_stop_zone_grows_with_speed():
    o = MonitorOptions(radius_m=0.2, stop_distance_m=0.25, stop_time_s=0.25, stop_margin_m=0.03)
    mon = CollisionMonitor(o)
    # wall 0.5 m from the footprint's front (x = 0.7): outside the rest stop zone (0.25 m)
    assert mon.check(wall_x(0.7), (0.1, 0.0, 0.0)).state != "stopped"  # 0.25 + 0.025
    # at 1.0 m/s the zone is 0.25 + 0.25 = 0.5 m long: stops
    v = mon.check(wall_x(0.69), (1.0, 0.0, 0.0))
    assert v.state == "stopped" and v.cmd == (0.0, 0.0, 0.0)
    assert v.nearest_m == pytest.approx(0.49, abs=1e-3)
    assert v.zone_point[0] == pytest.approx(0.69)


def test_obstacle_behind_does_not_stop_a_robot_moving_away_and_stops_one_backing_into_it():
    mon = CollisionMonitor(MonitorOptions())
    behind = wall_x(-0.3)  # 0.1 m behind the disc
    assert mon.check(behind, (0.3, 0.0, 0.0)).state == "ok"
    assert mon.check(behind, (-0.1, 0.0, 0.0)).state == "stopped"
    beside = np.stack([np.linspace(-2, 2, 100), np.full(100, 0.26)], axis=1)  # a wall 0.06 m to the left
    assert mon.check(beside, (0.3, 0.0, 0.0)).state != "stopped"  # driving along it is fine
    assert mon.check(beside, (0.0, 0.2, 0.0)).state == "stopped"  # strafing into it is not


def test_slowdown_caps_speed_and_keeps_direction():
    o = MonitorOptions(slowdown_distance_m=0.6, slowdown_time_s=1.0, slow_speed_mps=0.12)
    mon = CollisionMonitor(o)
    v = mon.check(wall_x(0.8), (0.3, 0.3, 0.05))  # 0.6 m ahead of the footprint, moving 0.42 m/s diagonally
    assert v.state == "slowed"
    assert math.hypot(v.cmd[0], v.cmd[1]) == pytest.approx(0.12)
    assert v.cmd[0] == pytest.approx(v.cmd[1])
    assert v.cmd[2] == pytest.approx(0.05 * 0.12 / math.hypot(0.3, 0.3))
    assert mon.check(wall_x(1.2), (0.1, 0.0, 0.0)).state == "ok"  # already slow
    assert mon.check(wall_x(5.0), (0.4, 0.0, 0.0)).state == "ok"


def test_rotation_kept_for_a_disc_cut_for_a_polygon_that_would_hit():
    disc = CollisionMonitor(MonitorOptions())
    v = disc.check(wall_x(0.3), (0.2, 0.0, 0.5))
    assert v.state == "stopped" and v.cmd == (0.0, 0.0, 0.5)  # a disc can always turn in place
    assert disc.check(wall_x(0.3), (0.0, 0.0, 1.0)).state == "ok"
    rect = CollisionMonitor(MonitorOptions(polygon=RECT))
    corner = np.array([[0.32, 0.0]])  # 2 cm off the front edge, inside the corners' circle: turning sweeps it
    v = rect.check(corner, (0.0, 0.0, 1.0))
    assert v.state == "stopped" and v.cmd == (0.0, 0.0, 0.0)
    assert rect.check(np.array([[1.5, 0.0]]), (0.0, 0.0, 1.0)).state == "ok"


def test_polygon_footprint_stop_distance_measured_from_its_edge():
    rect = CollisionMonitor(MonitorOptions(polygon=RECT, stop_distance_m=0.25, stop_time_s=0.0))
    assert rect.check(wall_x(0.54), (0.2, 0.0, 0.0)).state == "stopped"  # front edge at 0.3: 0.24 m
    assert rect.check(wall_x(0.60), (0.2, 0.0, 0.0)).state != "stopped"
    side = np.array([[0.0, 0.35]])  # 0.15 m off the left edge
    assert rect.check(side, (0.2, 0.0, 0.0)).state != "stopped"


def test_no_points_and_zero_command():
    mon = CollisionMonitor()
    v = mon.check(np.zeros((0, 2)), (0.3, 0.0, 0.0))
    assert v.state == "ok" and math.isinf(v.nearest_m)
    assert mon.check(wall_x(0.25), (0.0, 0.0, 0.0)).cmd == (0.0, 0.0, 0.0)


def test_randomised_never_passes_a_command_that_would_enter_the_stop_zone():
    """50 seeded random scenes: a passed command's straight motion over the stop length never brings
    any point inside the footprint + margin (brute-force check, fine sampling)."""
    rng = np.random.default_rng(7)
    o = MonitorOptions(stop_distance_m=0.25, stop_time_s=0.25, stop_margin_m=0.03)
    mon = CollisionMonitor(o)
    for _ in range(50):
        pts = rng.uniform(-1.5, 1.5, size=(300, 2))
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > o.radius_m + 0.05]
        speed, heading = rng.uniform(0.05, 0.5), rng.uniform(-math.pi, math.pi)
        cmd = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
        v = mon.check(pts, cmd)
        length = o.stop_distance_m + speed * o.stop_time_s
        s = np.linspace(0, length, 400)
        centres = np.stack([s * math.cos(heading), s * math.sin(heading)], axis=1)
        d = np.hypot(pts[None, :, 0] - centres[:, None, 0], pts[None, :, 1] - centres[:, None, 1]).min(0)
        approaching = d < np.hypot(pts[:, 0], pts[:, 1]) - 1e-6
        would_hit = bool(((d - o.radius_m <= o.stop_margin_m - 1e-3) & approaching).any())
        if would_hit:
            assert v.state == "stopped", (cmd, v)
        if v.state == "stopped":
            assert bool(((d - o.radius_m <= o.stop_margin_m + 1e-3) & approaching).any())


def test_parse_polygon_and_options():
    assert parse_polygon("") == ()
    assert parse_polygon("0.3,0.2; -0.3,0.2; -0.3,-0.2") == ((0.3, 0.2), (-0.3, 0.2), (-0.3, -0.2))
    for bad in ("0.3,0.2;1", "a,b;c,d;e,f", "0,0;1,1"):
        with pytest.raises(ValueError):
            parse_polygon(bad)
    with pytest.raises(ValueError):
        MonitorOptions(polygon=((0, 0), (1, 1), (2, 2)))  # no area
    with pytest.raises(ValueError):
        MonitorOptions(radius_m=0.0)
    with pytest.raises(ValueError):
        MonitorOptions(stop_distance_m=-0.1)
