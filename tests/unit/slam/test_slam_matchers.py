"""Matchers on synthetic scans: brute force == naive exhaustive loop; fast recovers offsets; LM converges."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from services.slam.bruteforce_matcher import match_bruteforce, window_offsets
from services.slam.correlative_matcher import match_correlative
from services.slam.likelihood import build_likelihood
from services.slam.occupancy_grid import GridMap
from services.slam import refine
from services.slam.refine import refine_lm, sample
from services.slam.slam import voxel_filter
from tests.unit.slam.room_scans import clear_pose, scan_points


def mapped(pose, rng, scans=3):
    """A grid built from a few scans at the true pose, and its likelihood field around it."""
    g = GridMap(0.05, 5.0, 4.0, 16.0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    for _ in range(scans):
        p = scan_points(pose, rng)
        g.integrate(pose[0], pose[1], p @ np.array([[c, s], [-s, c]]) + pose[:2], free_stop_m=0.1)
    return g, build_likelihood(g, -1.0, -1.0, 11.0, 9.0, 0.06)


def naive_bruteforce(patch, pts, x, y, theta, xv, yv, av, rx, ry, ra):
    """Reference: a plain Python loop over every pose and every point (test only)."""
    data = patch.data
    h, w = data.shape
    best, arg = -1, None
    for dth in window_offsets(av, ra):
        t = theta + math.radians(dth)
        c, s = math.cos(t), math.sin(t)
        cells = []
        for px, py in pts:
            wx, wy = c * px - s * py + x, s * px + c * py + y
            fr, fc = patch.to_patch(np.array(wx), np.array(wy))
            cells.append((int(math.floor(fr)), int(math.floor(fc))))
        for dy in window_offsets(yv, ry):
            for dx in window_offsets(xv, rx):
                score = 0
                for r, cc in cells:
                    score += int(data[min(max(r + int(dy), 0), h - 1), min(max(cc + int(dx), 0), w - 1)])
                if score > best:
                    best, arg = score, (x + dx * patch.resolution, y + dy * patch.resolution, t)
    return arg, best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bruteforce_equals_the_naive_exhaustive_reference(seed):
    rng = np.random.default_rng(seed)
    pose = clear_pose(rng)
    _, lf = mapped(pose, rng, scans=1)
    q = lf.quantized()
    pts = voxel_filter(scan_points(pose, rng), 0.25)[:60]
    guess = (pose[0] + rng.uniform(-0.1, 0.1), pose[1] + rng.uniform(-0.1, 0.1), pose[2] + rng.uniform(-0.05, 0.05))
    params = dict(x_var_cells=2, y_var_cells=1, angle_var_deg=2.0, range_x_cells=8, range_y_cells=6,
                  range_angle_deg=8.0)
    m = match_bruteforce(q, pts, *guess, **params)
    (rx, ry, rt), best = naive_bruteforce(q, pts, *guess, 2, 1, 2.0, 8, 6, 8.0)
    assert (m.x, m.y, m.theta) == (pytest.approx(rx, abs=1e-12), pytest.approx(ry, abs=1e-12),
                                   pytest.approx(rt, abs=1e-12))
    assert m.score == pytest.approx(best / (255.0 * len(pts)))
    assert m.evaluated == 5 * 7 * 5


def test_bruteforce_finds_the_true_offset_on_the_thesis_grid():
    rng = np.random.default_rng(7)
    pose = clear_pose(rng)
    _, lf = mapped(pose, rng)
    pts = scan_points(pose, rng)
    guess = (pose[0] - 0.1, pose[1] + 0.05, pose[2] - math.radians(6.0))
    m = match_bruteforce(lf.quantized(), pts, *guess, x_var_cells=1, y_var_cells=1, angle_var_deg=2.0,
                         range_x_cells=10, range_y_cells=10, range_angle_deg=20.0)
    assert math.hypot(m.x - pose[0], m.y - pose[1]) <= 0.05
    assert abs(m.theta - pose[2]) <= math.radians(1.5)


def test_fast_matcher_recovers_50_random_offsets():
    rng = np.random.default_rng(42)
    ok = 0
    for trial in range(50):
        if trial % 10 == 0:
            pose = clear_pose(rng)
            _, lf = mapped(pose, rng)
        pts = scan_points(pose, rng)
        off = (rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(-math.radians(12), math.radians(12)))
        guess = (pose[0] + off[0], pose[1] + off[1], pose[2] + off[2])
        m = match_correlative(lf, voxel_filter(pts, 0.1), *guess, linear_window_m=0.25,
                              angular_window_rad=math.radians(15), angle_step_rad=math.radians(1.0))
        r = refine_lm(lf, voxel_filter(pts, 0.05), m.x, m.y, m.theta)
        err = math.hypot(r.x - pose[0], r.y - pose[1])
        dth = abs(math.atan2(math.sin(r.theta - pose[2]), math.cos(r.theta - pose[2])))
        ok += err <= 0.02 and dth <= math.radians(0.5)
        assert err <= 0.05 and dth <= math.radians(1.0), (trial, off, err, math.degrees(dth))
    assert ok >= 48


def test_refinement_converges_from_small_offsets():
    rng = np.random.default_rng(5)
    pose = clear_pose(rng)
    _, lf = mapped(pose, rng)
    pts = voxel_filter(scan_points(pose, rng), 0.05)
    for dx, dy, dth in [(0.04, 0.0, 0.0), (0.0, -0.04, 0.0), (0.0, 0.0, 0.02), (0.03, 0.03, -0.015)]:
        r = refine_lm(lf, pts, pose[0] + dx, pose[1] + dy, pose[2] + dth, iterations=30)
        assert math.hypot(r.x - pose[0], r.y - pose[1]) < 0.01
        assert abs(r.theta - pose[2]) < math.radians(0.3)
        assert r.score > 0.7


def _numpy_normal_equations(lf, pts, pose, var):
    """Reference evaluation with the numpy ``sample``: (cost, sum r, J^T J, -(J^T r))."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    wx = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    wy = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    val, gx, gy = sample(lf, wx, wy, var)
    r = 1.0 - val
    jt = gx * (pose[1] - wy) + gy * (wx - pose[0])
    J = np.stack([gx, gy, jt])
    return float(r @ r), float(r.sum()), J @ J.T, -(J @ r)


@pytest.mark.skipif(refine._get_numba_kernel() is None, reason="numba not installed")
def test_compiled_evaluation_matches_numpy_on_random_poses():
    rng = np.random.default_rng(11)
    pose = clear_pose(rng)
    _, lf = mapped(pose, rng)
    sharp = replace(lf, sigma_m=0.015)           # shares labels and the lazily fitted lines
    pts = voxel_filter(scan_points(pose, rng), 0.03)
    var = (0.005 + 0.001 * np.hypot(pts[:, 0], pts[:, 1])) ** 2
    for trial in range(60):
        patch = sharp if trial % 2 else lf
        v = var if trial % 3 else 0.0
        p = np.array([pose[0] + rng.uniform(-0.3, 0.3), pose[1] + rng.uniform(-0.3, 0.3),
                      pose[2] + rng.uniform(-0.3, 0.3)])
        if trial % 10 == 9:                       # partly outside the patch
            p[:2] += 4.0
        ev = refine._CompiledEval(refine._get_numba_kernel(), patch, pts, v)
        cost, sr, H, g = ev(p)                    # fits missing lines first, like ``sample``
        ref = _numpy_normal_equations(patch, pts, p, v)
        assert cost == pytest.approx(ref[0], rel=1e-9, abs=1e-9)
        assert sr == pytest.approx(ref[1], rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(H, ref[2], rtol=1e-9, atol=1e-9 * max(1.0, np.abs(ref[2]).max()))
        np.testing.assert_allclose(g, ref[3], rtol=1e-9, atol=1e-9 * max(1.0, np.abs(ref[3]).max()))


@pytest.mark.skipif(refine._get_numba_kernel() is None, reason="numba not installed")
def test_compiled_refinement_matches_numpy():
    rng = np.random.default_rng(8)
    pose = clear_pose(rng)
    _, lf_a = mapped(pose, np.random.default_rng(1))
    _, lf_b = mapped(pose, np.random.default_rng(1))   # same field, fitted independently
    pts = voxel_filter(scan_points(pose, rng), 0.03)
    for _ in range(10):
        guess = (pose[0] + rng.uniform(-0.05, 0.05), pose[1] + rng.uniform(-0.05, 0.05),
                 pose[2] + rng.uniform(-0.03, 0.03))
        a = refine_lm(lf_a, pts, *guess, kernel="numba")
        b = refine_lm(lf_b, pts, *guess, kernel="numpy")
        assert a.iterations == b.iterations
        assert abs(a.x - b.x) < 1e-9 and abs(a.y - b.y) < 1e-9 and abs(a.theta - b.theta) < 1e-9
        assert abs(a.score - b.score) < 1e-9


@pytest.mark.skipif(refine._get_numba_kernel() is None, reason="numba not installed")
def test_compiled_wall_line_fit_matches_numpy():
    from services.slam.likelihood import _wall_lines

    rng = np.random.default_rng(4)
    pose = clear_pose(rng)
    _, lf = mapped(pose, rng)
    pts = scan_points(pose, rng)
    ev = refine._CompiledEval(refine._get_numba_kernel(), lf, pts, 0.0)
    for dx in np.linspace(-0.3, 0.3, 7):         # touch many cells: the kernel fits their lines
        ev(np.array([pose[0] + dx, pose[1] - dx, pose[2] + dx]))
    fitted = np.flatnonzero(lf._done[:-1])
    assert len(fitted) > 50
    occ, z, zr, zc, oy, ox = lf._occ_ctx
    np.testing.assert_array_equal(lf._lines[fitted], _wall_lines(occ, z[fitted], zr[fitted], zc[fitted], oy, ox))
