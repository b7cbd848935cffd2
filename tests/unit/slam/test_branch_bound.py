"""Branch-and-bound matcher: equals an exhaustive search on the same discretisation (both
kernels), finds a known pose over a whole synthetic map, returns None below min_score."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam import branch_bound as bb
from services.slam.branch_bound import (BranchAndBoundMatcher, angular_step_rad, precomputation_grids,
                                        window_angles)
from services.slam import synthetic as syn
from tests.unit.slam.room_scans import ANGLES, ROOM, clear_pose, scan_points

RES = 0.05

def rasterize(segments: np.ndarray, width_m: float, height_m: float, res: float = RES,
              margin_m: float = 0.5) -> tuple[np.ndarray, float, float]:
    """Occupancy probability (1 on wall cells, 0 elsewhere) of a segment world; origin (-margin)."""
    ox = oy = -margin_m
    w = int(round((width_m + 2 * margin_m) / res))
    h = int(round((height_m + 2 * margin_m) / res))
    prob = np.zeros((h, w), np.float32)
    for x0, y0, x1, y1 in segments:
        n = int(math.hypot(x1 - x0, y1 - y0) / (res / 4)) + 2
        t = np.linspace(0.0, 1.0, n)
        c = np.floor((x0 + t * (x1 - x0) - ox) / res).astype(int)
        r = np.floor((y0 + t * (y1 - y0) - oy) / res).astype(int)
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        prob[r[ok], c[ok]] = 1.0
    return prob, ox, oy


PROB, OX, OY = rasterize(ROOM, 10.0, 8.0)


def exhaustive(m: BranchAndBoundMatcher, pts, x, y, theta, window_xy_m, window_theta_rad, step, exclude=None):
    """Reference: a plain loop over every rotation and cell offset, every point looked up by hand
    on the quantised map (zero outside). Ties: lowest (rotation, dy, dx)."""
    res = m.resolution_m
    q = m.quantized.astype(np.int64)
    h, w = q.shape
    thetas = window_angles(theta, window_theta_rad, step)
    wc = int(math.floor(window_xy_m / m.resolution_m + 1e-9))
    best, arg = -1, None
    for a, t in enumerate(thetas):
        c, s = math.cos(t), math.sin(t)
        rows = [math.floor((s * px + c * py + y - m.origin_y_m) / m.resolution_m) for px, py in pts]
        cols = [math.floor((c * px - s * py + x - m.origin_x_m) / m.resolution_m) for px, py in pts]
        for dy in range(-wc, wc + 1):
            for dx in range(-wc, wc + 1):
                if exclude is not None and any(math.hypot(x + dx * res - e[0], y + dy * res - e[1]) <= e[2] + 1e-9
                                               for e in exclude):
                    continue
                total = 0
                for r, cc in zip(rows, cols):
                    r2, c2 = r + dy, cc + dx
                    if 0 <= r2 < h and 0 <= c2 < w:
                        total += q[r2, c2]
                if total > best:
                    best, arg = total, (a, dx, dy)
    a, dx, dy = arg
    return x + dx * m.resolution_m, y + dy * m.resolution_m, float(thetas[a]), best / (255.0 * len(pts))


def test_precomputation_grids_are_block_maxima():
    rng = np.random.default_rng(0)
    q = rng.integers(0, 256, (13, 9)).astype(np.uint8)
    g = precomputation_grids(q, 4)
    pad = 8
    big = np.zeros((13 + 2 * pad + 8, 9 + 2 * pad + 8), np.int64)
    big[pad:pad + 13, pad:pad + 9] = q
    for h in range(4):
        b = 1 << h
        for r in range(g.shape[1]):
            for c in range(g.shape[2]):
                assert g[h, r, c] == big[r:r + b, c:c + b].max()


@pytest.fixture
def kernel_path(request, monkeypatch):
    """"numpy", "numba" (the kernels on the flattened, widely padded grids) or "numba-clipped" (the
    kernels clipping on the grids, used when the padded grids would be too large) -> the matcher's kernel."""
    if request.param == "numba-clipped":
        monkeypatch.setattr(bb, "FLAT_MAX_CELLS", 0)
        return "numba"
    return request.param


@pytest.mark.parametrize("kernel_path", ["numpy", "numba", "numba-clipped"], indirect=True)
@pytest.mark.parametrize("case", range(6))
def test_equals_exhaustive_search(kernel_path, case):
    kernel = kernel_path
    rng = np.random.default_rng(100 + case)
    if case % 2 == 0:      # the room's smooth likelihood field
        m = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, sigma_m=0.08, depth=3 + case % 3, kernel=kernel)
        pose = clear_pose(rng)
        pts = scan_points(pose, rng)[::25]
        guess = (pose[0] + rng.uniform(-0.2, 0.2), pose[1] + rng.uniform(-0.2, 0.2), pose[2] + rng.uniform(-0.1, 0.1))
    else:                  # random texture: many near-ties, every bound is exercised
        lik = rng.random((60, 50)).astype(np.float32) ** 3
        m = BranchAndBoundMatcher(lik, RES, -0.3, 0.2, depth=2 + case % 4, kernel=kernel)
        pts = rng.uniform(-1.0, 1.0, (12, 2))
        guess = (1.2, 1.6, rng.uniform(-math.pi, math.pi))
    window_xy, window_t, step = 0.3 + 0.05 * case, 0.1, 0.025
    got = m.match(pts, *guess, window_xy, window_t, 0.0, angle_step_rad=step)
    want = exhaustive(m, pts, *guess, window_xy, window_t, step)
    assert got is not None
    assert (got.x, got.y, got.theta) == pytest.approx(want[:3], abs=1e-12)
    # the best pose outside a disc around the best one (the ambiguity test's second search)
    first = got
    ex = [(got.x, got.y, 0.12)]
    for _ in range(2):         # the best outside one disc, then outside two
        got = m.match(pts, *guess, window_xy, window_t, 0.0, angle_step_rad=step, exclude=ex)
        want = exhaustive(m, pts, *guess, window_xy, window_t, step, exclude=ex)
        assert (got.x, got.y, got.theta) == pytest.approx(want[:3], abs=1e-12)
        assert got.score == pytest.approx(want[3], abs=1e-12)
        assert all(math.hypot(got.x - e[0], got.y - e[1]) > e[2] for e in ex)
        ex.append((got.x, got.y, 0.08))
    assert got is not None
    assert (got.x, got.y, got.theta) == pytest.approx(want[:3], abs=1e-12)
    assert got.score == pytest.approx(want[3], abs=1e-12)
    assert got.score == pytest.approx(m.score(pts, got.x, got.y, got.theta), abs=1e-12)
    # pruning: far fewer candidates than the exhaustive window on the smooth field
    if case % 2 == 0:
        full = len(window_angles(guess[2], window_t, step)) * (2 * int(window_xy / RES + 1e-9) + 1) ** 2
        assert first.evaluated < full


@pytest.mark.parametrize("kernel_path", ["numpy", "numba", "numba-clipped"], indirect=True)
def test_kernels_agree_on_a_whole_map_search(kernel_path):
    kernel = kernel_path
    rng = np.random.default_rng(7)
    pose = clear_pose(rng)
    pts = scan_points(pose, rng)[::6]
    ref = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, kernel="numpy").match(
        pts, 5.0, 4.0, 0.0, 5.5, math.pi, 0.3)
    m = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, kernel=kernel)
    got = m.match(pts, 5.0, 4.0, 0.0, 5.5, math.pi, 0.3)
    assert ref is not None and got is not None
    assert (got.x, got.y, got.theta, got.score) == (ref.x, ref.y, ref.theta, ref.score)
    # the next-best searches reuse the coarsest scores of the same points and window: still exact
    ex = [(got.x, got.y, 1.0)]
    ref2 = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, kernel="numpy").match(
        pts, 5.0, 4.0, 0.0, 5.5, math.pi, 0.0, exclude=ex)
    got2 = m.match(pts, 5.0, 4.0, 0.0, 5.5, math.pi, 0.0, exclude=ex)
    assert m._top_cache is not None
    assert (got2.x, got2.y, got2.theta, got2.score) == (ref2.x, ref2.y, ref2.theta, ref2.score)
    # other points in the same window: not the cached scores
    got3 = m.match(pts[::2], 5.0, 4.0, 0.0, 5.5, math.pi, 0.0)
    ref3 = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, kernel="numpy").match(
        pts[::2], 5.0, 4.0, 0.0, 5.5, math.pi, 0.0)
    assert (got3.x, got3.y, got3.theta, got3.score) == (ref3.x, ref3.y, ref3.theta, ref3.score)


def test_finds_known_poses_over_the_whole_map():
    rng = np.random.default_rng(1)
    m = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY, sigma_m=0.05)
    for _ in range(10):
        pose = clear_pose(rng)
        pts = scan_points(pose, rng)
        r = m.match(pts, 5.0, 4.0, 0.0, 5.5, math.pi, 0.5)
        assert r is not None
        assert math.hypot(r.x - pose[0], r.y - pose[1]) < 0.08
        assert abs(math.remainder(r.theta - pose[2], 2 * math.pi)) < 0.03
        assert r.score > 0.7


def test_none_below_min_score():
    rng = np.random.default_rng(2)
    m = BranchAndBoundMatcher.from_probability(PROB, RES, OX, OY)
    pose = clear_pose(rng)
    pts = scan_points(pose, rng)
    best = m.match(pts, pose[0], pose[1], pose[2], 0.3, 0.1, 0.0)
    assert best is not None
    assert m.match(pts, pose[0], pose[1], pose[2], 0.3, 0.1, best.score + 1e-3) is None
    assert m.match(pts, pose[0], pose[1], pose[2], 0.3, 0.1, best.score) is not None
    # a scan of another world finds nothing good enough on this map
    other = syn.room(4.0, 3.0, seed=9, boxes=0)
    r = syn.cast(other, 2.0, 1.5, 0.3, ANGLES)
    v = np.isfinite(r)
    alien = np.column_stack([r[v] * np.cos(ANGLES[v]), r[v] * np.sin(ANGLES[v])])
    assert m.match(alien, 5.0, 4.0, 0.0, 5.5, math.pi, 0.9) is None
    # an empty map, no points
    assert BranchAndBoundMatcher(np.zeros((40, 40), np.float32), RES, 0, 0).match(pts, 1, 1, 0, 0.5, 0.5, 0.1) is None
    assert m.match(np.zeros((0, 2)), 1.0, 1.0, 0.0, 0.5, 0.5, 0.0) is None


def test_angular_step_and_full_circle():
    pts = np.array([[8.0, 0.0], [1.0, 1.0]])
    step = angular_step_rad(pts, 0.05)
    assert 8.0 * step == pytest.approx(0.05, rel=1e-3)
    t = window_angles(0.3, math.pi, step)
    assert len(t) == math.ceil(2 * math.pi / step)
    d = np.diff(np.sort(np.mod(t, 2 * math.pi)))
    assert d.min() > 0.99 * step - 1e-12        # no rotation twice
    with pytest.raises(ValueError):
        BranchAndBoundMatcher(np.zeros((4, 4)), 0.0, 0, 0)
