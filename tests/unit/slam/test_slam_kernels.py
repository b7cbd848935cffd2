"""The compiled (numba) front-end kernels give the numpy path's results: bit for bit where the
numpy path is the reference (scores, voxel centroids, correlative search), to rounding for LM."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("numba")

from services.slam import correlative_matcher as cm  # noqa: E402
from services.slam import refine  # noqa: E402
from services.slam import slam as core  # noqa: E402
from services.slam.likelihood import build_likelihood  # noqa: E402
from tests.unit.slam.room_scans import clear_pose, scan_points as points  # noqa: E402
from tests.unit.slam.test_slam_matchers import mapped  # noqa: E402

refine.warm_up()
cm.warm_up()
core.warm_up_voxel()


def fresh(rng, pose):
    """A new grid + field (the lazily fitted wall lines start empty for each path)."""
    g, _ = mapped(pose, np.random.default_rng(rng))
    return lambda: build_likelihood(g, -1.0, -1.0, 11.0, 9.0, 0.06)


def test_voxel_filter_compiled_equals_numpy(monkeypatch):
    assert core._voxel_ready and cm._ready
    rng = np.random.default_rng(2)
    for _ in range(20):
        pts = rng.normal(0, 3, (rng.integers(1, 900), 2))
        pts[: len(pts) // 3] = np.round(pts[: len(pts) // 3], 1)     # points on voxel edges, negatives
        for v in (0.03, 0.1):
            got = core.voxel_filter(pts, v)
            with monkeypatch.context() as m:
                m.setattr(core, "_voxel_fn", lambda: None)
                ref = core.voxel_filter(pts, v)
            np.testing.assert_array_equal(got, ref)


def test_correlative_search_compiled_equals_numpy():
    rng = np.random.default_rng(3)
    for k in range(6):
        pose = clear_pose(rng)
        patch = fresh(k, pose)()
        pts = core.voxel_filter(points(pose, rng), 0.1)
        guess = (pose[0] + 0.12, pose[1] - 0.08, pose[2] + 0.1)
        kw = dict(linear_window_m=0.3, angular_window_rad=0.26, angle_step_rad=math.radians(1), levels=3, keep=8)
        for cost in ({}, dict(sigma_xy_m=0.1, sigma_theta_rad=0.1, translation_weight=0.5, rotation_weight=0.5)):
            a = cm.match_correlative(patch, pts, *guess, **kw, **cost)
            b = cm.match_correlative(patch, pts, *guess, **kw, **cost, kernel="numpy")
            assert a == b
            assert math.hypot(a.x - pose[0], a.y - pose[1]) < 0.1


def test_lm_loop_compiled_matches_the_python_loop():
    rng = np.random.default_rng(4)
    for k in range(5):
        pose = clear_pose(rng)
        make = fresh(k, pose)
        pts = core.voxel_filter(points(pose, rng), 0.03)
        start = (pose[0] + 0.04, pose[1] - 0.03, pose[2] + 0.02)
        prior = dict(prior=start, prior_weight=(5.0, 5.0, 50.0)) if k % 2 else {}
        a = refine.refine_lm(make(), pts, *start, **prior)
        patch = make()
        fn = refine._get_numba_kernel()
        ev = refine._CompiledEval(fn, patch, pts, 0.0)       # the same evaluations through the Python loop
        if prior:
            ev = refine._with_prior(ev, np.asarray(start), np.asarray(prior["prior_weight"]))
        b = refine._lm(ev, len(pts), *start, 12, 5e-4, 5e-5)
        assert a.iterations == b.iterations
        np.testing.assert_allclose([a.x, a.y, a.theta, a.score, a.cost], [b.x, b.y, b.theta, b.score, b.cost],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.hessian, b.hessian, rtol=1e-12)
        assert math.hypot(a.x - pose[0], a.y - pose[1]) < 0.02


def test_field_build_compiled_equals_numpy(monkeypatch):
    from services.slam import likelihood

    likelihood.warm_up()
    assert likelihood._ready
    rng = np.random.default_rng(5)
    for k in range(4):
        g, _ = mapped(clear_pose(rng), np.random.default_rng(k))
        box = (-1.0 + 0.3 * k, -1.0, 11.0, 9.0 - 0.5 * k)
        a = likelihood.build_likelihood(g, *box, 0.06)
        with monkeypatch.context() as m:
            m.setattr(likelihood, "_field_fn", lambda: None)
            b = likelihood.build_likelihood(g, *box, 0.06)
        np.testing.assert_array_equal(a.data, b.data)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert (a.r0, a.c0) == (b.r0, b.c0) and (a.labels >= 0).sum() > 100
        for x, y in zip(a._occ_ctx, b._occ_ctx):
            np.testing.assert_array_equal(x, y)
