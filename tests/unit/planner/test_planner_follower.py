"""Follower: omni and pure pursuit converge, slow down, stop inside the tolerance, respect segment_ok."""

from __future__ import annotations

import math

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
