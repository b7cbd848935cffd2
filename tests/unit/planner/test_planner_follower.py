"""Follower: omni and pure pursuit converge, slow down, stop inside the tolerance, respect segment_ok."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from services.planner.follower import FollowerOptions, follow, project_on_path, simulate

L_PATH = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [3.0, 3.0]])


def max_deviation(poses, path):
    return max(
        min(np.hypot(*(np.array([x, y]) - q)) for q in _dense(path)) for x, y, _ in poses
    )


def _dense(path, step=0.02):
    out = []
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(np.hypot(*(b - a)) / step))
        out.extend(a + (b - a) * t for t in np.linspace(0, 1, n))
    return out


@pytest.mark.parametrize("kinematics", ["omni", "diff"])
@pytest.mark.parametrize("start_theta", [0.0, 1.5, -2.5])
def test_converges_to_the_goal(kinematics, start_theta):
    opts = FollowerOptions(kinematics=kinematics, lookahead_m=0.4)
    poses, reached = simulate((0.0, 0.1, start_theta), L_PATH, opts)
    assert reached
    assert math.hypot(poses[-1, 0] - 3.0, poses[-1, 1] - 3.0) <= opts.goal_tolerance_m
    assert max_deviation(poses[::5], L_PATH) < 0.45  # corner cut bounded by the look-ahead


def test_omni_keeps_heading_and_respects_speed_limit():
    opts = FollowerOptions(kinematics="omni", max_speed_mps=0.3)
    cmd = follow((0.0, 0.0, 1.0), L_PATH, opts)
    assert cmd.wz == 0.0
    assert math.hypot(cmd.vx, cmd.vy) == pytest.approx(0.3)
    # direction in the map frame points along the path (+x)
    c, s = math.cos(1.0), math.sin(1.0)
    assert c * cmd.vx - s * cmd.vy == pytest.approx(0.3, abs=1e-6)


def test_diff_turns_in_place_when_facing_away():
    opts = FollowerOptions(kinematics="diff")
    cmd = follow((0.0, 0.0, math.pi), L_PATH, opts)
    assert cmd.vx == 0.0 and abs(cmd.wz) == pytest.approx(opts.max_wz_radps)
    cmd = follow((0.0, 0.0, 0.0), L_PATH, opts)
    assert cmd.vx > 0 and cmd.vy == 0.0


def test_slows_down_near_the_goal_and_stops_inside_tolerance():
    opts = FollowerOptions(max_speed_mps=0.4, slow_down_m=0.6, min_speed_mps=0.05, goal_tolerance_m=0.1)
    far = follow((0.0, 0.0, 0.0), L_PATH, opts)
    near = follow((2.9, 2.75, 0.0), L_PATH, opts)
    assert math.hypot(near.vx, near.vy) < math.hypot(far.vx, far.vy)
    assert math.hypot(near.vx, near.vy) >= 0.05 - 1e-9
    done = follow((2.95, 2.97, 0.0), L_PATH, opts)
    assert done.at_goal and (done.vx, done.vy, done.wz) == (0.0, 0.0, 0.0)


def test_segment_ok_shortens_the_lookahead():
    opts = FollowerOptions(lookahead_m=1.0)
    free = follow((1.5, 0.0, 0.0), L_PATH, opts)
    assert free.target[1] > 0.0  # cuts the corner
    guarded = follow((1.5, 0.0, 0.0), L_PATH, opts, segment_ok=lambda x0, y0, x1, y1: y1 < 1e-9)
    assert guarded.target[1] == pytest.approx(0.0)


def test_projection():
    s, cum = project_on_path(L_PATH, 1.0, 0.3)
    assert s == pytest.approx(1.0) and cum[-1] == pytest.approx(4.0 + math.sqrt(2))


def test_bad_options():
    with pytest.raises(ValueError):
        FollowerOptions(kinematics="ackermann")
    with pytest.raises(ValueError):
        FollowerOptions(max_speed_mps=0.0)


# a zig-zag of four right-angle corners (12 m of path), the kind of route a maze gives
ZIGZAG = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [4.0, 2.0], [4.0, -1.0], [1.0, -1.0]])


def _driven(poses):
    return float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())


def test_diff_drives_the_shortcut_nearly_as_short_as_omni():
    """Both bases chase the same look-ahead point; the diff robot steers onto the straight
    shortcut within its short steering look-ahead instead of a wide 1 m arc (which drove 10.5 %
    more than omni on this path: the old single look-ahead)."""
    omni, ok_o = simulate((0.0, 0.0, 0.0), ZIGZAG, FollowerOptions(kinematics="omni"), dt_s=1 / 15)
    diff, ok_d = simulate((0.0, 0.0, 0.0), ZIGZAG, FollowerOptions(kinematics="diff"), dt_s=1 / 15)
    assert ok_o and ok_d
    assert _driven(diff) <= 1.04 * _driven(omni)
    wide, ok_w = simulate((0.0, 0.0, 0.0), ZIGZAG, FollowerOptions(kinematics="diff", steer_lookahead_s=100.0),
                          dt_s=1 / 15)
    assert ok_w and _driven(wide) > 1.08 * _driven(omni)  # the single-look-ahead arcs: what the fix removed


def test_diff_no_turn_in_place_chatter_along_corners():
    """Rotation in place only when the point is far off the heading: on the zig-zag, started
    along its first leg, the robot never stops to turn (no rotate / drive alternation)."""
    opts = FollowerOptions(kinematics="diff")
    poses, ok = simulate((0.0, 0.0, 0.0), ZIGZAG, opts, dt_s=1 / 15)
    assert ok
    in_place = [c.vx == 0.0 and c.wz != 0.0 for c in (follow(tuple(p), ZIGZAG, opts) for p in poses)]
    assert not any(in_place)


@pytest.mark.parametrize("offset", [0.0, 0.15, -0.3])
def test_diff_driven_length_on_a_straight_corridor_within_two_percent(offset):
    """A 6 m straight path started beside it (offset m) and 0.5 rad off its direction: the
    driven length stays within 2 % of the straight distance to the goal."""
    path = np.array([[0.0, 0.0], [6.0, 0.0]])
    poses, ok = simulate((0.0, offset, 0.5), path, FollowerOptions(kinematics="diff"), dt_s=1 / 15)
    assert ok
    assert _driven(poses) <= 1.02 * math.hypot(6.0, offset)
    assert np.abs(poses[:, 1]).max() <= abs(offset) + 0.12  # joins the line, no wide swing out


def test_diff_steering_lookahead_scales_with_speed():
    """Curvature 2 sin(alpha) / l with l = speed x steer_lookahead_s (>= min_steer_lookahead_m)."""
    opts = FollowerOptions(kinematics="diff", max_speed_mps=0.4, steer_lookahead_s=0.5, min_steer_lookahead_m=0.15,
                           regulated_min_radius_m=0.0, max_wz_radps=5.0, slow_down_m=0.0)
    path = np.array([[0.0, 0.0], [3.0, 0.0]])
    theta = 0.3  # the look-ahead point 0.3 rad to the right
    cmd = follow((0.0, 0.0, theta), path, opts)
    alpha = -theta
    dist = 1.0  # lookahead_m along the path from the projection (0, 0)
    bearing = math.atan2(-math.sin(theta) * dist, math.cos(theta) * dist)
    assert bearing == pytest.approx(alpha)
    assert cmd.vx == pytest.approx(0.4)
    assert cmd.wz / cmd.vx == pytest.approx(2 * math.sin(alpha) / 0.2)
    slow = follow((0.0, 0.0, theta), path, replace(opts, max_speed_mps=0.1, min_speed_mps=0.05))
    assert slow.wz / slow.vx == pytest.approx(2 * math.sin(alpha) / 0.15)  # 0.05 m floored to the minimum


def test_bad_steering_options():
    with pytest.raises(ValueError):
        FollowerOptions(steer_lookahead_s=0.0)
    with pytest.raises(ValueError):
        FollowerOptions(min_steer_lookahead_m=float("nan"))
