"""Kinematics (omni and diff), clamps, deadman and collision against the map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.kinematics import integrate, wrap_angle
from services.maps.map_io import MapImage
from services.sim.world import SimOptions, StartPoseError, World

RES = 0.05


def open_map(size_px=200, wall_x_px=None, unknown_cols=None):
    """A 10 x 10 m map with no walls (the border still blocks), optionally a wall face at x."""
    occ = np.zeros((size_px, size_px), bool)
    unk = np.zeros_like(occ)
    if wall_x_px is not None:
        occ[:, wall_x_px:wall_x_px + 4] = True
    if unknown_cols is not None:
        unk[:, unknown_cols[0]:unknown_cols[1]] = True
    return MapImage(occupied=occ, unknown=unk, resolution=RES)


def drive(world, vx, vy, wz, seconds, period_s=0.1):
    """Re-send the command every ``period_s`` (like teleop at 10 Hz) for ``seconds`` of sim time."""
    for _ in range(int(round(seconds / period_s))):
        world.command(vx, vy, wz)
        world.step(period_s)


def test_omni_moves_in_the_robot_frame():
    w = World(open_map(), (5.0, 5.0, math.pi / 2))
    drive(w, 0.3, 0.1, 0.0, 2.0)
    x, y, th = w.pose
    # facing +y: forward is +y, left is -x
    assert (x, y) == pytest.approx((5.0 - 0.2, 5.0 + 0.6), abs=1e-9)
    assert th == pytest.approx(math.pi / 2)
    assert w.velocity == pytest.approx((0.3, 0.1, 0.0))
    assert w.time_s == pytest.approx(2.0)


def test_omni_arc_is_exact_and_rate_independent():
    a = World(open_map(), (5.0, 5.0, 0.0))
    b = World(open_map(), (5.0, 5.0, 0.0), SimOptions(physics_hz=400.0))
    for w in (a, b):
        drive(w, 0.4, 0.0, 0.8, 2.0)
    radius = 0.4 / 0.8
    expect = (5.0 + radius * math.sin(1.6), 5.0 + radius * (1 - math.cos(1.6)), 1.6)
    assert a.pose == pytest.approx(expect, abs=1e-9)
    assert b.pose == pytest.approx(expect, abs=1e-9)


def test_integrate_matches_fine_euler():
    x, y, th = 0.0, 0.0, 0.3
    for _ in range(10000):
        x, y, th = x + (0.2 * math.cos(th) - 0.1 * math.sin(th)) * 1e-4, y + (0.2 * math.sin(th) + 0.1 * math.cos(th)) * 1e-4, th + 0.5e-4
    assert integrate(0.0, 0.0, 0.3, 0.2, 0.1, 0.5, 1.0) == pytest.approx((x, y, th), abs=1e-4)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)


def test_diff_ignores_vy():
    w = World(open_map(), (5.0, 5.0, 0.0), SimOptions(kinematics="diff"))
    drive(w, 0.2, 0.4, 0.0, 1.0)
    assert w.pose == pytest.approx((5.2, 5.0, 0.0), abs=1e-9)
    assert w.velocity[1] == 0.0


def test_clamps_to_limits():
    opts = SimOptions(max_vx_mps=0.5, max_vy_mps=0.3, max_wz_radps=1.0)
    w = World(open_map(), (5.0, 5.0, 0.0), opts)
    w.command(9.0, -9.0, 9.0)
    assert w.commanded == (0.5, -0.3, 1.0)
    w.update_options(max_vx_mps=0.2)
    assert w.commanded[0] == 0.2


def test_non_finite_command_never_moves():
    w = World(open_map(), (5.0, 5.0, 0.0))
    for bad in ((math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf)):
        assert w.command(*bad) is False
    w.step(1.0)
    assert w.pose == (5.0, 5.0, 0.0)


def test_deadman_stops_after_half_a_second():
    w = World(open_map(), (5.0, 5.0, 0.0))
    w.command(0.4, 0.0, 0.0)
    w.step(3.0)
    assert w.pose[0] == pytest.approx(5.0 + 0.4 * 0.5, abs=1e-9)  # exactly 0.5 s of motion
    assert w.commanded == (0.0, 0.0, 0.0) and w.velocity == (0.0, 0.0, 0.0)


def test_wall_blocks_and_counts_one_collision_per_episode():
    w = World(open_map(wall_x_px=120), (4.0, 5.0, 0.0))  # wall face at x = 6.0
    drive(w, 0.5, 0.0, 0.0, 8.0)
    assert w.pose[0] == pytest.approx(6.0 - 0.2, abs=0.03)
    assert w.pose[0] <= 6.0 - 0.2 + 1e-9 + RES
    assert w.collisions == 1  # pushing for seconds is one blocked move
    drive(w, 0.0, 0.0, 1.0, 1.0)  # turning in place while touching the wall is fine
    assert w.pose[2] == pytest.approx(1.0, abs=1e-6) and w.collisions == 1
    drive(w, -0.3, 0.0, 0.0, 1.0)  # back off (robot frame, facing 1 rad)
    assert w.pose[0] < 5.8
    w.set_pose(w.pose[0], w.pose[1], 0.0)
    drive(w, 0.5, 0.0, 0.0, 3.0)
    assert w.collisions == 2


def test_blocked_rotation_still_happens():
    w = World(open_map(wall_x_px=120), (5.79, 5.0, 0.0))
    drive(w, 0.5, 0.0, 0.5, 1.0)
    assert w.pose[2] == pytest.approx(0.5, abs=0.02)


def test_map_border_is_a_wall():
    w = World(open_map(), (1.0, 5.0, math.pi))
    drive(w, 0.5, 0.0, 0.0, 5.0)
    assert w.pose[0] == pytest.approx(0.2, abs=0.03)
    assert w.collisions == 1


def test_unknown_is_obstacle_free():
    w = World(open_map(unknown_cols=(100, 140)), (4.0, 5.0, 0.0))
    drive(w, 0.5, 0.0, 0.0, 6.0)
    assert w.pose[0] == pytest.approx(7.0, abs=1e-6) and w.collisions == 0


def test_start_inside_obstacle_or_outside_is_rejected():
    m = open_map(wall_x_px=120)
    with pytest.raises(StartPoseError, match="obstacle"):
        World(m, (6.05, 5.0, 0.0))
    with pytest.raises(StartPoseError, match="obstacle"):
        World(m, (5.9, 5.0, 0.0))  # within the robot radius
    with pytest.raises(StartPoseError, match="outside the map"):
        World(m, (-1.0, 5.0, 0.0))


def test_non_finite_heading_is_rejected_and_keeps_the_pose():
    w = World(open_map(), (5.0, 5.0, 0.0))
    for bad in (math.nan, math.inf):
        with pytest.raises(StartPoseError, match="not finite"):
            w.set_pose(4.0, 4.0, bad)
        with pytest.raises(StartPoseError, match="not finite"):
            World(open_map(), (5.0, 5.0, bad))
    assert w.pose == (5.0, 5.0, 0.0)


def test_bad_options_rejected():
    with pytest.raises(ValueError):
        SimOptions(kinematics="tank")
    with pytest.raises(ValueError):
        SimOptions(physics_hz=10.0)
    with pytest.raises(ValueError):
        SimOptions(max_vx_mps=-1.0)


def test_world_scan_uses_pose():
    w = World(open_map(wall_x_px=120), (4.0, 5.0, 0.0))
    angles, ranges, _q = w.scan()
    front = (np.abs(angles) < 0.05) & (ranges > 0)
    assert np.all(np.abs(ranges[front] - 2.0) < 0.06)


def _brute_clearance_px(occupied, row, col):
    """Distance from (row, col) to the nearest occupied pixel square, the image border a wall."""
    h, w = occupied.shape
    occ = np.ones((h + 2, w + 2), bool)
    occ[1:-1, 1:-1] = occupied
    ii, jj = np.nonzero(occ)
    pr, pc = row + 1.0, col + 1.0
    dy = np.maximum(np.maximum(ii - pr, pr - (ii + 1)), 0.0)
    dx = np.maximum(np.maximum(jj - pc, pc - (jj + 1)), 0.0)
    return float(np.sqrt(np.min(dx * dx + dy * dy)))


def test_clearance_is_the_exact_distance_to_occupied_squares():
    """Against brute force over every occupied square, at random sub-pixel points: exact below
    the cap (radius + 0.5 m), never below the cap when the truth is above it."""
    rng = np.random.default_rng(3)
    occ = rng.random((40, 50)) < 0.03
    occ[10:13, 20:35] = True
    img = MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=RES)
    w = World(img, (0.3, 0.3, 0.0), SimOptions(robot_radius_m=0.02))
    cap_m = 0.02 + 0.5
    for _ in range(3000):
        row, col = rng.uniform(0, 40), rng.uniform(0, 50)
        truth = _brute_clearance_px(occ, row, col) * RES
        got = w.clearance_m(col * RES, row * RES)
        if truth < cap_m:
            assert got == pytest.approx(truth, abs=1e-9)
        else:
            assert got >= cap_m - 1e-9


def test_disc_collision_is_not_rounded_to_pixel_centres():
    """A wall face at x = 1.0 m (pixel column 20) and a disc of 0.21 m: it touches the face when
    its centre is past x = 0.79, wherever the centre sits inside its pixel (pixel 15 spans
    0.75..0.80 m; its centre, 0.775 m, keeps 0.225 m)."""
    img = open_map(wall_x_px=20)
    w = World(img, (0.5, 5.0, 0.0), SimOptions(robot_radius_m=0.21))
    for x in (0.751, 0.78, 0.789, 0.7901, 0.795, 0.7999, 0.81):
        assert w.collides(x, 5.0) == (1.0 - x < 0.21), x
    # a lone occupied pixel: the disc meets its corner, not a circle around its centre
    occ = np.zeros((60, 60), bool)
    occ[30, 30] = True  # the square [1.5, 1.55] x [1.5, 1.55] m
    img2 = MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=RES)
    w2 = World(img2, (0.5, 0.5, 0.0))
    d = 0.2 / math.sqrt(2)
    assert not w2.collides(1.5 - d - 0.001, 1.5 - d - 0.001)
    assert w2.collides(1.5 - d + 0.001, 1.5 - d + 0.001)
    assert w2.collides(1.525, 1.5 - 0.199) and not w2.collides(1.525, 1.5 - 0.201)  # below the face


def test_robot_drives_up_to_the_exact_wall_distance():
    """Driving at the wall face: the robot stops with its disc between 0 and one physics step
    (0.01 m at 0.5 m/s, 50 Hz) short of the face, not half a pixel early."""
    w = World(open_map(wall_x_px=20), (0.5, 5.0, 0.0))
    drive(w, 0.5, 0.0, 0.0, 2.0)
    gap = 1.0 - 0.2 - w.pose[0]
    assert 0.0 <= gap <= 0.5 * 0.02 + 1e-9


def test_vectorised_clearance_equals_the_scalar_one():
    from services.sim.world import disc_clearance_many, disc_clearance_px, wall_grid

    rng = np.random.default_rng(8)
    occ = rng.random((30, 45)) < 0.05
    occ_pad, centre = wall_grid(occ)
    rows, cols = rng.uniform(-1, 31, 800), rng.uniform(-1, 46, 800)
    many = disc_clearance_many(occ_pad, centre, rows, cols, 5.0)
    one = [disc_clearance_px(occ_pad, centre, r, c, 5.0) for r, c in zip(rows, cols)]
    np.testing.assert_allclose(many, one, atol=1e-12)
    assert (many < 5.0).any() and (many >= 5.0).any() and (many == 0.0).any()
