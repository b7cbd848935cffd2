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


def test_search_score_kernel_equals_numpy_inside_and_beyond_the_level():
    """The compiled candidate sums (runs of one angle, the clamping skipped where every cell is
    inside) equal numpy's ``_score`` with its clipping, for any order of candidates."""
    rng = np.random.default_rng(12)
    score = cm._kernels()[0]
    level = rng.random((60, 70)).astype(np.float32)
    # cells inside; beyond one side only (rows below, above; cols left, right); beyond every side
    spans = [((2, 58), (2, 68)), ((-8, 50), (2, 68)), ((5, 66), (2, 68)), ((2, 58), (-8, 60)), ((2, 58), (5, 76)),
             ((-8, 66), (-8, 76))]
    for k in range(2 * len(spans)):
        n = int(rng.integers(1, 300))
        (r0, r1), (c0, c1) = spans[k % len(spans)]
        rows, cols = rng.integers(r0, r1, (5, n)), rng.integers(c0, c1, (5, n))
        m = int(rng.integers(1, 60))
        ai = np.sort(rng.integers(0, 5, m)) if k < len(spans) else rng.integers(0, 5, m)    # runs, or any order
        sx, sy = rng.integers(-2, 3, m), rng.integers(-2, 3, m)
        out = np.empty(m)
        score(level, rows, cols, ai, sx, sy, out)
        np.testing.assert_array_equal(out, cm._score(level, rows, cols, ai, sx, sy))
        for run in (9, 4):      # the search's runs (a top-level angle's 9 blocks, 4 children): own loops
            ai = np.repeat(np.arange(5), run)
            sx, sy = rng.integers(-2, 3, len(ai)), rng.integers(-2, 3, len(ai))
            out = np.empty(len(ai))
            score(level, rows, cols, ai, sx, sy, out)
            np.testing.assert_array_equal(out, cm._score(level, rows, cols, ai, sx, sy))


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


def test_field_window_and_halves_compiled_equal_numpy(monkeypatch):
    """The compiled window pass and the field built in two halves (one on the grid worker) give
    the numpy / OpenCV path's arrays exactly."""
    from services.slam import likelihood

    likelihood.warm_up()
    rng = np.random.default_rng(6)
    for k in range(4):
        g, _ = mapped(clear_pose(rng), np.random.default_rng(10 + k))
        box = (-1.0 + 0.2 * k, -1.5, 11.5, 9.0 - 0.4 * k)
        a = likelihood.build_likelihood(g, *box, 0.06, core._worker().submit)
        assert a.data.shape[0] >= 4 * (math.ceil(3 * 0.06 / 0.05 + 1.5) + 4)     # big enough to be split
        with monkeypatch.context() as m:
            for name in ("_field_fn", "_window_fn", "_rows_fn"):
                m.setattr(likelihood, name, lambda: None)
            b = likelihood.build_likelihood(g, *box, 0.06, core._worker().submit)
        np.testing.assert_array_equal(a.data, b.data)
        np.testing.assert_array_equal(a.labels, b.labels)
        for x, y in zip(a._occ_ctx, b._occ_ctx):
            np.testing.assert_array_equal(x, y)


def test_field_on_the_observed_crop_equals_the_whole_patch(monkeypatch):
    """The compiled field computes the distance transform on the grid's observed cells plus a
    margin only: the same arrays as over the whole patch, split in halves or not."""
    from services.slam import likelihood

    likelihood.warm_up()
    rng = np.random.default_rng(8)
    crops = []
    real = likelihood._observed_crop
    monkeypatch.setattr(likelihood, "_observed_crop", lambda *a: crops.append(real(*a)) or crops[-1])
    for k in range(4):
        g, _ = mapped(clear_pose(rng), np.random.default_rng(20 + k))
        box = (-7.0 + 0.3 * k, -6.0, 17.0, 15.0 - 0.5 * k)      # the patch reaches far beyond the room
        for submit in (None, core._worker().submit):
            a = likelihood.build_likelihood(g, *box, 0.06, submit)
            a0, a1, b0, b1 = crops[-1]
            h, w = a.data.shape
            assert (a1 - a0) * (b1 - b0) < 0.7 * h * w and (a.labels >= 0).sum() > 100
            with monkeypatch.context() as m:
                m.setattr(likelihood, "_observed_crop", lambda grid, r0, c0, h, w, pad: (0, h, 0, w))
                b = likelihood.build_likelihood(g, *box, 0.06, submit)
            np.testing.assert_array_equal(a.data, b.data)
            np.testing.assert_array_equal(a.labels, b.labels)
            for x, y in zip(a._occ_ctx, b._occ_ctx):
                np.testing.assert_array_equal(x, y)


def test_score_and_cells_compiled_equal_numpy(monkeypatch):
    rng = np.random.default_rng(7)
    for k in range(5):
        pose = clear_pose(rng)
        pts = core.voxel_filter(points(pose, rng), 0.03)
        at = (pose[0] + 0.01 * k, pose[1] - 0.02, pose[2] + 0.01)
        a = refine.score_at(fresh(k, pose)(), pts, *at)
        with monkeypatch.context() as m:
            m.setattr(refine, "_numba_score", None)
            b = refine.score_at(fresh(k, pose)(), pts, *at)
        assert a == b and a > 0.3
        patch = fresh(k, pose)()
        thetas = pose[2] + np.linspace(-0.2, 0.2, 21)
        rows, cols = cm.rotated_cells(patch, pts, *at[:2], thetas)
        with monkeypatch.context() as m:
            m.setattr(cm, "_ready", False)
            rr, cc = cm.rotated_cells(patch, pts, *at[:2], thetas)
        np.testing.assert_array_equal(rows, rr)
        np.testing.assert_array_equal(cols, cc)


def test_wall_sums_compiled_match_numpy(monkeypatch):
    slam = core.Slam(core.SlamOptions(loop_closure=False))
    rng = np.random.default_rng(8)
    for _ in range(4):
        pts = points(clear_pose(rng), rng)
        a = slam._wall_information(pts)
        with monkeypatch.context() as m:
            m.setattr(core, "_voxel_ready", False)
            b = slam._wall_information(pts)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
        c = slam._match_covariance(a, 0.7, 0.05, 0.02)
        r = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
        ref = np.linalg.inv(r @ b @ r.T / slam.options.match_sigma_m ** 2 + np.eye(2) / 0.05 ** 2)
        np.testing.assert_allclose(c[:2, :2], ref, rtol=1e-12)


class _Inline:
    """A grid worker that runs each job at once, in the calling thread (the serial order)."""

    def submit(self, fn, *args):
        job = core._GridJob(fn, args)
        job.result = fn(*args)
        job.finish()
        return job


def _room_run(seed: int, scans: int, step: tuple[float, float, float]):
    """A Slam (closures off) fed noisy scans of the test room along a straight drive: the
    (x, y, theta, score, status) of each update, and the Slam."""
    from services.slam import synthetic as syn
    from tests.unit.slam.room_scans import ANGLES, ROOM

    slam = core.Slam(core.SlamOptions(loop_closure=False, initial_x_m=2.0, initial_y_m=2.0))
    slam.warm_up()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(scans):
        truth = (2.0 + step[0] * i, 2.0 + step[1] * i, step[2] * i)
        r = syn.noisy_scan(ROOM, truth, ANGLES, rng, noise_std_m=0.01)
        p = slam.update(ANGLES, r, 0.1 * i)
        out.append((p.x, p.y, p.theta, p.score, p.status))
    return out, slam


def test_grid_update_off_the_scan_thread_gives_the_serial_results(monkeypatch):
    """Slam.update hands the grid update to the worker thread; poses, scores and the grid are those
    of the serial order (every read of Slam.grid waits for the pending update)."""

    def run():
        return _room_run(9, 40, (0.06, 0.02, 0.01))

    from services.jit import wait_warm

    run()
    wait_warm()
    real = core._worker()
    jobs = []

    class Counting:
        def submit(self, fn, *args):
            jobs.append(fn)
            return real.submit(fn, *args)

    with monkeypatch.context() as m:
        m.setattr(core, "_worker", lambda: Counting())
        a, sa = run()
    assert core._integrate_scan in jobs          # the updates did run on the worker thread
    with monkeypatch.context() as m:
        m.setattr(core, "_worker", lambda: _Inline())
        b, sb = run()
    assert a == b
    for name in ("value", "known", "hit_x", "hit_y", "hit_n"):
        np.testing.assert_array_equal(getattr(sa.grid, name), getattr(sb.grid, name))
    assert sa.grid.updates == sb.grid.updates >= 35 and sa.lf_builds == sb.lf_builds


def _child_updates(q):
    from services.slam import synthetic as syn
    from tests.unit.slam.room_scans import ANGLES, ROOM

    slam = core.Slam(core.SlamOptions(loop_closure=False, initial_x_m=2.0, initial_y_m=2.0))
    slam.warm_up()
    rng = np.random.default_rng(1)
    for i in range(4):
        slam.update(ANGLES, syn.noisy_scan(ROOM, (2.0 + 0.05 * i, 2.0, 0.0), ANGLES, rng), 0.1 * i)
    q.put(slam.grid.updates)


def test_grid_worker_is_restarted_in_a_forked_child():
    """A child forked after the parent started the worker thread has no such thread: it must start
    its own rather than wait forever on the inherited queue."""
    import multiprocessing

    core._worker()
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_updates, args=(q,))
    p.start()
    p.join(120)
    if p.is_alive():
        p.kill()
    assert p.exitcode == 0 and q.get(timeout=10) == 4


def test_exit_while_the_grid_worker_is_inside_opencv_does_not_abort():
    """A process that ends while the grid worker runs an OpenCV call must exit cleanly: a daemon
    thread still inside C++ at interpreter finalisation aborts the process (status 134,
    ``terminate called without an active exception``), so the worker is stopped at exit."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    code = ("import numpy as np, cv2, threading; from services.slam import slam as core\n"
            "img = np.full((600, 600), 255, np.uint8); img[::97, ::89] = 0\n"
            "junk = [{'k': i} for i in range(2_000_000)]   # slow finalisation: a window for the worker\n"
            "started = threading.Event()\n"
            "def work():\n"
            "    started.set()\n"
            "    for _ in range(400): cv2.distanceTransform(img, cv2.DIST_L2, 5)\n"
            "job = core._worker().submit(work)\n"
            "started.wait(30)\n"
            "print('exiting')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": root})
    assert out.returncode == 0 and "terminate called" not in out.stderr, (out.returncode, out.stderr[-500:])
    assert out.stdout.strip() == "exiting"


def test_no_kernel_is_compiled_or_loaded_inside_the_scan_loop(monkeypatch):
    """After ``Slam.warm_up`` (and the background warm-up it starts) every front-end kernel has
    the signatures the scans use: none is compiled or loaded from numba's cache by a scan (one
    such load, of a read-only array variant, cost 20-45 ms inside the first matched scan)."""
    import numba.core.dispatcher as dispatcher

    from services.jit import wait_warm
    from services.slam import synthetic as syn
    from services.slam.options import SlamOptions

    room = syn.room(10.0, 8.0, seed=3)
    slam = core.Slam(SlamOptions(initial_x_m=1.5, initial_y_m=4.0, loop_closure=False))
    slam.warm_up()
    wait_warm()
    loaded = []
    real = dispatcher.Dispatcher._compile_for_args
    monkeypatch.setattr(dispatcher.Dispatcher, "_compile_for_args",
                        lambda self, *a, **k: loaded.append(self.py_func.__name__) or real(self, *a, **k))
    rng = np.random.default_rng(9)
    x, th = 1.5, 0.0
    for k in range(30):
        angles = syn.a1m8_angles(int(rng.integers(530, 631)), seed=k)
        slam.update(angles, syn.noisy_scan(room, (x, 4.0, th), angles, rng), k / 7.0)
        x += 0.3 / 7.0
        th += 0.02
    assert slam.lf_builds >= 2 and slam.grid.updates == 30
    assert loaded == []


def test_two_stage_refinement_kernel_equals_its_three_calls():
    """``refine_two_stage`` (one compiled call) gives bit for bit what ``Slam._match`` computed with
    refine_lm on the field, refine_lm on its sharper copy and score_at (fresh fields for each path:
    the wall lines are fitted lazily on the way)."""
    from dataclasses import replace

    assert refine._numba_two_stage is not None
    rng = np.random.default_rng(14)
    for k in range(6):
        pose = clear_pose(rng)
        make = fresh(k, pose)
        pts = core.voxel_filter(points(pose, rng), 0.03)
        var = (0.01 + 0.01 * np.sqrt((pts * pts).sum(axis=1))) ** 2
        start = (pose[0] + 0.03, pose[1] - 0.02, pose[2] + 0.015)
        pw = np.array([0.0, 0.0, 0.0]) if k == 0 else np.array([4.0, 4.0, 40.0 * k])
        kw = dict(iterations=12, extra_var_m2=var, prior=start, prior_weight=pw)
        got = refine.refine_two_stage(make(), 0.015, pts, *start, **kw)
        lf = make()
        r = refine.refine_lm(lf, pts, *start, **kw)
        r = refine.refine_lm(replace(lf, sigma_m=0.015), pts, r.x, r.y, r.theta, **kw)
        assert got == (r.x, r.y, r.theta, refine.score_at(lf, pts, r.x, r.y, r.theta))
        assert math.hypot(got[0] - pose[0], got[1] - pose[1]) < 0.02
    assert refine.refine_two_stage(make(), 0.015, pts, *start, **(kw | {"prior_weight": np.eye(3)})) is None


def test_scan_preparation_kernels_equal_numpy(monkeypatch):
    """``Slam._points``' compiled filter and ``_match``'s preparation kernel (voxels, noise
    variances, wall sums, reach) equal the numpy lines they replace."""
    slam = core.Slam(core.SlamOptions(loop_closure=False))
    o = slam.options
    rng = np.random.default_rng(15)
    for k in range(6):
        r = np.where(rng.random(600) < 0.1, 0.0, rng.uniform(0.05, 14.0, 600))     # no returns, out of range
        r[rng.integers(0, 600, 5)] = np.nan
        r[rng.integers(0, 600, 5)] = np.inf
        a = np.sort(rng.uniform(-math.pi, math.pi, 600))
        a[rng.integers(0, 600, 3)] = np.nan
        pts, no_ret = slam._points(a, r)
        with monkeypatch.context() as m:
            m.setattr(core, "_voxel_ready", False)
            ref_pts, ref_no = slam._points(a, r)
        np.testing.assert_array_equal(pts, ref_pts)
        np.testing.assert_array_equal(no_ret, ref_no)
        n = len(pts)
        bufs = np.empty((n, 2)), np.empty((n, 2)), np.empty(n), np.zeros(3), np.zeros(3, np.int64)
        rmax = core._prep_fn()(pts, 0.1, 0.03, 0.01, 0.01, *bufs)
        s, q, var, sums, counts = bufs
        assert rmax == np.sqrt((pts * pts).sum(axis=1)).max()
        np.testing.assert_array_equal(s[:counts[0]], core.voxel_filter(pts, 0.1))
        ref = core.voxel_filter(pts, 0.03)
        np.testing.assert_array_equal(q[:counts[1]], ref)
        np.testing.assert_array_equal(var[:counts[1]], (0.01 + 0.01 * np.sqrt((ref * ref).sum(axis=1))) ** 2)
        np.testing.assert_array_equal(slam._wall_matrix(sums), slam._wall_information(core.voxel_filter(pts, 0.1)))
    assert o.fov_width_rad >= 2 * math.pi and not o.ignore_human      # the compiled filter's case


def test_slam_with_the_fused_kernels_gives_the_unfused_poses(monkeypatch):
    """A run of Slam.update with the fused kernels (scan filter, preparation, two-stage refinement)
    gives the poses and scores of the same run through the calls they replace, bit for bit."""

    def run():
        return _room_run(16, 30, (0.05, 0.03, 0.02))[0]

    a = run()
    with monkeypatch.context() as m:
        m.setattr(core, "_split_fn", lambda: None)
        m.setattr(core, "_prep_fn", lambda: None)
        m.setattr(refine, "_numba_two_stage", None)
        b = run()
    assert a == b and sum(p[4] == "matched" for p in a) >= 25
