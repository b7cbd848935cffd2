"""Lidar-only SLAM: scan-to-map matching plus occupancy-grid mapping (pure, no zenoh).

Per scan (``Slam.update``):
1. filter: drop non-finite angles and the "ignore human" sector; returns outside
   [range_min_m, range_max_m] (0, nan, inf included) are "no return";
   beams outside the field of view (``fov_*``, sensor frame) are dropped; the lidar mount
   pose (``lidar_x_m, lidar_y_m, lidar_yaw_rad``) moves the points to the robot frame;
2. predict: the previous pose composed with ``motion_prior`` (robot-frame dx, dy, dtheta
   since the previous scan; priors of skipped scans are composed into the next one) or,
   without one, with the last motion scaled to the stamp interval (constant velocity); the
   prior's std grows with the motion (``prior_sigma_*``; weak ``cv_sigma_*`` without a prior);
3. match against a likelihood field of the current map: ``fast`` = multi-resolution
   correlative search (scores weighted by the deviation from the prior, window >= 3 prior stds)
   + Levenberg-Marquardt (with prior residuals); ``bruteforce`` = the thesis's exhaustive window;
4. sanity check: a score below ``min_score`` (or a refinement that ran away), or a correction
   beyond ``prior_gate_sigma`` prior stds whose score is not ``prior_override_margin`` better
   than the prior pose's, rejects the match: the prediction is kept, the map untouched (after
   ``max_rejects`` rejects in a row the match is accepted, so new areas still get mapped);
   ``Pose.status`` says matched / rejected / lost (``lost_after_rejects`` in a row);
5. integrate the scan into the grid at the pose (rays start at the sensor);
6. back end (``loop_closure``): every ``keyframe_*`` of motion the scan becomes a key frame of
   the pose graph (services/slam/backend.py); loop closures found off the scan thread
   correct the pose and replace the grid with one re-rendered from the optimised key frames.
The first scan is integrated at the initial pose.
"""

from __future__ import annotations

import math
import os
import time
from _thread import allocate_lock as _allocate_lock
from dataclasses import replace

import numpy as np

from schemas import OccupancyGrid, Pose
from services.jit import compile_kernel, lazy, lazy_kernel

from .bruteforce_matcher import match_bruteforce
from .correlative_matcher import match_correlative
from .correlative_matcher import warm_up as warm_up_matcher
from .likelihood import build_likelihood
from .likelihood import warm_up as warm_up_field
from .occupancy_grid import GridMap
from .occupancy_grid import GridCapError
from .occupancy_grid import warm_up as warm_up_grid
from .options import SlamOptions
from .refine import RefineResult, refine_lm, refine_two_stage, score_at, warm_up


MAX_TRAJECTORY = 2_000_000      # poses kept in ``Slam.trajectory`` (~3 days at 7 Hz)


class SlamInputError(ValueError):
    """A scan was unusable (too few valid returns, bad shapes); it was skipped."""


class SlamMapFullError(SlamInputError):
    """The scan would grow the grid beyond ``max_grid_cells``; it was skipped (pose: predicted)."""


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def compose(pose: tuple[float, float, float], delta: tuple[float, float, float]) -> tuple[float, float, float]:
    """pose (map frame) composed with a robot-frame relative motion."""
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    return x + c * delta[0] - s * delta[1], y + s * delta[0] + c * delta[1], wrap(t + delta[2])


def relative(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Robot-frame motion from pose a to pose b (inverse of compose)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2])


def voxel_filter(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """The centroid of the points in each voxel of side voxel_m (unbiased thinning; picking
    one point per voxel would favour one end of it and bias the heading). 0: unchanged."""
    if voxel_m <= 0 or len(points) == 0:
        return points
    fn = _voxel_fn() if _voxel_ready and points.dtype == np.float64 and points.ndim == 2 else None
    if fn is not None:          # the same centroids, in the same (key) order, from one compiled loop
        out = np.empty((len(points), 2))
        m = fn(np.ascontiguousarray(points), float(voxel_m), out)
        return out[:m]
    k = np.floor(points / voxel_m).astype(np.int64)
    key = (k[:, 0] << 32) + (k[:, 1] & 0xFFFFFFFF)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    return np.column_stack([np.bincount(inv, weights=points[:, 0]) / cnt,
                            np.bincount(inv, weights=points[:, 1]) / cnt])


def _voxel_kernel(points, voxel_m, out):
    """``voxel_filter`` compiled: keys as there, grouped by occupancy_grid's ``_group_sums``
    (ascending key, as ``np.unique``; each voxel's sums in point order, as ``np.bincount``);
    returns the count."""
    n = points.shape[0]
    key = np.empty(n, np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    for i in range(n):
        kx = np.int64(math.floor(points[i, 0] / voxel_m))
        ky = np.int64(math.floor(points[i, 1] / voxel_m))
        key[i] = (kx << 32) + (ky & 0xFFFFFFFF)
        xs[i] = points[i, 0]
        ys[i] = points[i, 1]
    voxel = np.empty(n, np.int64)
    sums_x = np.empty(n)
    sums_y = np.empty(n)
    counts = np.empty(n, np.int64)
    m = _group_sums_nb(key, xs, ys, voxel, sums_x, sums_y, counts)
    for j in range(m):
        out[j, 0] = sums_x[j] / counts[j]
        out[j, 1] = sums_y[j] / counts[j]
    return m


def _walls_kernel(pts, sums):
    """``Slam._wall_information``'s sums (numba): points by bearing, each one's tangent from its
    neighbours (cyclic), the unit normals of tangents 1e-6..0.3 m long summed as n n^T into
    sums (xx, xy, yy); returns how many."""
    n = pts.shape[0]
    if n < 3:
        return 0
    ang = np.empty(n)
    for i in range(n):
        ang[i] = math.atan2(pts[i, 1], pts[i, 0])
    order = np.argsort(ang)
    cnt = 0
    for i in range(n):
        a = order[i - 1] if i > 0 else order[n - 1]
        b = order[i + 1] if i < n - 1 else order[0]
        tx = pts[b, 0] - pts[a, 0]
        ty = pts[b, 1] - pts[a, 1]
        ln = math.sqrt(tx * tx + ty * ty)
        if ln > 1e-6 and ln < 0.3:
            nx = -ty / ln
            ny = tx / ln
            sums[0] += nx * nx
            sums[1] += nx * ny
            sums[2] += ny * ny
            cnt += 1
    return cnt


_walls_fn = lazy_kernel(_walls_kernel)


def _prep_kernel(pts, search_voxel_m, refine_voxel_m, noise_std_m, noise_frac, search_out, ref_out, var, sums,
                 counts):
    """``Slam._match``'s scan preparation in one call (numba; each part the same operations as the
    call it replaces): ``voxel_filter`` at search_voxel_m (search points) and refine_voxel_m
    (refinement points) into search_out / ref_out, the refinement points' range-noise variances
    ``(noise_std_m + noise_frac |p|)^2`` into var, ``_walls_kernel``'s sums of the search points;
    counts <- [search points, refinement points, wall normals]; returns max |p| of pts."""
    n = pts.shape[0]
    rmax = -math.inf
    for i in range(n):
        r = math.sqrt(pts[i, 0] * pts[i, 0] + pts[i, 1] * pts[i, 1])
        if r > rmax:
            rmax = r
    if search_voxel_m > 0:
        counts[0] = _voxel_nb(pts, search_voxel_m, search_out)
    else:
        search_out[:n] = pts
        counts[0] = n
    if refine_voxel_m > 0:
        m = _voxel_nb(pts, refine_voxel_m, ref_out)
    else:
        ref_out[:n] = pts
        m = n
    counts[1] = m
    for i in range(m):
        t = noise_std_m + noise_frac * math.sqrt(ref_out[i, 0] * ref_out[i, 0] + ref_out[i, 1] * ref_out[i, 1])
        var[i] = t * t
    counts[2] = _walls_nb(search_out[:counts[0]], sums)
    return rmax


def _split_kernel(a, r, yaw, range_min, range_max, av, rv, no_ret, counts):
    """``Slam._points``' filter for a full field of view without the ignored sector (numba): the
    finite angles (+ yaw) of the valid returns (finite, range_min..range_max, > 0) into av / rv and
    of the others into no_ret, in scan order; counts <- [valid, no return]."""
    nv = 0
    nn = 0
    for i in range(a.shape[0]):
        ai = a[i]
        if not math.isfinite(ai):
            continue
        ay = ai + yaw
        ri = r[i]
        if math.isfinite(ri) and ri >= range_min and ri <= range_max and ri > 0:
            av[nv] = ay
            rv[nv] = ri
            nv += 1
        else:
            no_ret[nn] = ay
            nn += 1
    counts[0] = nv
    counts[1] = nn


def _polar_kernel(rv, c, s, x0, y0, pts):
    """pts <- (rv c + x0, rv s + y0) (numba; ``Slam._points``' column_stack)."""
    for i in range(rv.shape[0]):
        pts[i, 0] = rv[i] * c[i] + x0
        pts[i, 1] = rv[i] * s[i] + y0


_split_fn = lazy_kernel(_split_kernel)
_polar_fn = lazy_kernel(_polar_kernel)


_voxel_nb = None              # the compiled _voxel_kernel and _walls_kernel, bound by _prep_fn
_walls_nb = None


def _compile_prep():
    """The compiled ``_prep_kernel`` (its voxel and wall kernels bound first), or None without numba."""
    global _voxel_nb, _walls_nb
    voxel, walls = _voxel_fn(), _walls_fn()
    if voxel is None or walls is None:
        return None
    _voxel_nb, _walls_nb = voxel, walls
    return compile_kernel(_prep_kernel)


_prep_fn = lazy(_compile_prep)


_voxel_ready = False          # set by warm_up_voxel (bit-identical: numpy before)


def warm_up_voxel() -> None:
    """Compile / load the voxel kernel; from then on voxel_filter uses it."""
    global _voxel_ready
    fn = _voxel_fn()
    if fn is not None:
        fn(np.zeros((2, 2)), 0.1, np.zeros((2, 2)))
        walls = _walls_fn()
        if walls is not None:
            walls(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.zeros(3))
        split, polar = _split_fn(), _polar_fn()
        if split is not None and polar is not None:
            z = np.zeros(3)
            split(np.array([0.0, 1.0, np.nan]), np.array([1.0, 0.0, 2.0]), 0.0, 0.1, 12.0, z.copy(), z.copy(),
                  z.copy(), np.zeros(2, np.int64))
            polar(z, z, z, 0.0, 0.0, np.empty((3, 2)))
        prep = _prep_fn()
        if prep is not None:
            pts = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
            prep(pts, 0.1, 0.03, 0.01, 0.01, np.empty((4, 2)), np.empty((4, 2)), np.empty(4), np.zeros(3),
                 np.zeros(3, np.int64))
        _voxel_ready = True


def warm_up_front_end() -> None:
    """The bit-identical front-end kernels (search, grid, field, voxels), in the background."""
    warm_up_matcher()
    warm_up_grid()
    warm_up_voxel()
    warm_up_field()


_group_sums_nb = None         # occupancy_grid's compiled _group_sums, bound by _voxel_fn


def _compile_voxel():
    """The compiled ``_voxel_kernel``, or None without numba."""
    global _group_sums_nb
    from . import occupancy_grid  # noqa: PLC0415

    occupancy_grid._apply_fn()       # compiles the shared grouping
    _group_sums_nb = occupancy_grid._group_sums_nb
    if _group_sums_nb is occupancy_grid._group_sums:
        return None
    return compile_kernel(_voxel_kernel)


_voxel_fn = lazy(_compile_voxel)


class _GridWorker:
    """One shared daemon thread that integrates scans into grids off the scan thread.

    ``Slam.update`` hands the grid update of scan k here and returns; the match of scan k+1
    (whose likelihood field is usually cached: it reads no grid cell) runs meanwhile on the
    other core, as the grid kernels (numba nogil, OpenCV) release the GIL. Every read of
    ``Slam.grid`` waits for the pending update first, so results are those of the serial order."""

    def __init__(self) -> None:
        import queue  # noqa: PLC0415
        import threading  # noqa: PLC0415

        self.pid = os.getpid()      # a forked child has no such thread: it starts its own
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="slam-grid-update", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:         # stop(): every job queued before has run
                return
            try:
                job.result = job.fn(*job.args)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the scan thread by wait()
                job.error = exc
            job.finish()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Run the queued jobs, then end the thread (at exit: a daemon thread still inside OpenCV
        or a numba kernel at interpreter finalisation dies in C++ and aborts the process)."""
        if self.pid == os.getpid() and self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout_s)

    def submit(self, fn, *args) -> "_GridJob":
        job = _GridJob(fn, args)
        self._jobs.put(job)
        return job


class _GridJob:
    __slots__ = ("fn", "args", "done", "error", "result")

    def __init__(self, fn, args) -> None:
        self.fn, self.args, self.error, self.result = fn, args, None, None
        self.done = _allocate_lock()    # held until the job ran (a bare lock: an Event's Condition costs more)
        self.done.acquire()

    def finish(self) -> None:
        """Mark the job done (the worker, after setting result / error)."""
        self.done.release()

    def wait(self):
        """Wait for the job; its return value (re-raises its exception)."""
        self.done.acquire()
        self.done.release()             # later waits return at once
        if self.error is not None:
            raise self.error
        return self.result


_grid_worker: _GridWorker | None = None


def _worker() -> _GridWorker:
    global _grid_worker
    if _grid_worker is None or _grid_worker.pid != os.getpid():
        import atexit  # noqa: PLC0415

        _grid_worker = _GridWorker()
        atexit.register(_grid_worker.stop)
    return _grid_worker


def _integrate_scan(grid: GridMap, o: SlamOptions, pose: tuple[float, float, float], pts: np.ndarray,
                    no_ret: np.ndarray) -> None:
    """Integrate robot-frame returns ``pts`` and no-return directions at ``pose`` (the grid
    already contains the scan's reach: ``Slam._integrate``)."""
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    hits = np.column_stack([c * pts[:, 0] - s * pts[:, 1] + x, s * pts[:, 0] + c * pts[:, 1] + y])
    sx = x + c * o.lidar_x_m - s * o.lidar_y_m       # rays start at the sensor
    sy = y + s * o.lidar_x_m + c * o.lidar_y_m
    free = None
    if o.no_return_free_m > 0 and len(no_ret):
        d = o.no_return_free_m
        free = np.column_stack([sx + d * np.cos(no_ret + t), sy + d * np.sin(no_ret + t)])
    grid.integrate(sx, sy, hits, free, o.free_stop_m)


class Slam:
    """The SLAM core. Poses in the map frame; scans in the robot frame (CCW radians)."""

    def __init__(self, options: SlamOptions | None = None) -> None:
        self.options = options or SlamOptions()
        self._pending_grid: _GridJob | None = None   # the last scan's grid update, running off-thread
        self._updates_before = 0                     # grid.updates when it was handed over
        # numba (~60 MB with llvmlite) and the LM kernel (~50 MB more once loaded: numba's target
        # context and runtime) are not touched here: the kernel is compiled (first run, ~3 s) or
        # loaded from numba's cache (~0.4 s) by warm_up() or else on the first matched scan
        self.kernel_warm_up_s = 0.0
        self.reset()

    def warm_up(self) -> float:
        """Compile / load the refinement kernel now rather than on the first matched scan (a
        service calls this before it subscribes). Seconds it took (~0 once loaded in this process;
        0 when the options use no kernel)."""
        if self.options.uses_refinement and self.options.refine_kernel != "numpy":
            self.kernel_warm_up_s = warm_up()
        if self.options.refine_kernel != "numpy":
            # bit-identical to their numpy paths, so used once ready: a cold cache (a first run,
            # seconds of compiling) does not delay the start; replay/benches wait (services.jit.wait_warm)
            from services.jit import warm_in_background  # noqa: PLC0415

            warm_in_background("slam-front-end", warm_up_front_end)
            import sys  # noqa: PLC0415

            # a grid made before numba was loaded (Slam() does not load it) takes its kernels now
            self._grid.compiled = "numba" in sys.modules
        return self.kernel_warm_up_s

    # --- the grid (its update runs in the background: every read waits for it) --------------
    @property
    def grid(self) -> GridMap:
        """The occupancy grid, with every integrated scan in it (waits for a pending update)."""
        if self._pending_grid is not None:
            self._sync_grid()
        return self._grid

    @grid.setter
    def grid(self, grid: GridMap) -> None:
        if self._pending_grid is not None:
            self._sync_grid()
        self._grid = grid

    def _sync_grid(self) -> None:
        job, self._pending_grid = self._pending_grid, None
        if job is not None:
            job.wait()

    # --- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the map and go back to the initial pose."""
        o = self.options
        self.grid = GridMap(o.resolution_m, o.initial_x_m, o.initial_y_m, o.initial_size_m, mode=o.grid_update,
                            w=o.w, hit_prob=o.hit_prob, miss_prob=o.miss_prob, clamp=o.logodds_clamp,
                            grow=o.grow, grow_step_m=o.grow_step_m, max_cells=o.max_grid_cells)
        self.grid.compiled = o.refine_kernel != "numpy" and self.grid.compiled
        self.pose = (o.initial_x_m, o.initial_y_m, wrap(o.initial_theta_rad))
        self.seq = 0
        self.scans = 0              # scans integrated or matched
        self.rejected = 0           # matches rejected by the sanity check (total)
        self._rejects_in_row = 0
        self._last_delta = (0.0, 0.0, 0.0)
        self._last_dt = 0.0
        self._last_stamp: float | None = None
        self._map_seq = 0
        self.last_score = 1.0
        self._lf = None             # cached likelihood field: (patch, pose, reach, generation, scans)
        self._sharp = None          # (field, its refine_final_sigma_m copy)
        self.lf_builds = 0
        self.frozen = False         # True: the map is fixed (localization); scans are matched, never integrated
        self.trajectory: list[tuple[float, float, float, float]] = []   # (stamp, x, y, theta) per scan
        self.last_prior_gate = False  # the last match was refused by the prior gate
        self.status = "matched"     # of the last update (Pose.status)
        self.skipped = 0            # scans skipped (SlamInputError)
        self._pending = None        # motion prior accumulated over skipped scans: (dx, dy, dth, var_xy, var_th)
        self._last_kf = None        # pose of the last key frame
        self._kf_cov = np.zeros((3, 3))   # front-end covariance accumulated since the last key frame
        self.last_cov = np.zeros((3, 3))  # covariance of the last match (3x3, map-frame axes)
        old = getattr(self, "backend", None)
        if old is not None:
            old.close()
        self.backend = None
        if o.loop_closure:
            from .backend import Backend, backend_unavailable

            why = backend_unavailable()
            if why is None:
                self.backend = Backend(o)
            else:
                import logging
                logging.getLogger("lasernav.slam").warning("loop closure off: %s", why)

    def close(self) -> None:
        """Stop the back end's worker thread (if any)."""
        if self.backend is not None:
            self.backend.close()

    @property
    def loop_closures(self) -> int:
        """Loop-closure edges accepted so far."""
        return 0 if self.backend is None else self.backend.closures

    # --- scan handling -------------------------------------------------------------------
    def _points(self, angles_rad: np.ndarray, ranges_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Valid returns (N, 2) and no-return beam directions (K,) [rad], robot frame."""
        o = self.options
        a = np.asarray(angles_rad, np.float64).ravel()
        r = np.asarray(ranges_m, np.float64).ravel()
        if a.shape != r.shape:
            raise SlamInputError(f"scan angles ({a.size}) and ranges ({r.size}) differ in length")
        split = _split_fn() if _voxel_ready and o.fov_width_rad >= 2 * math.pi and not o.ignore_human else None
        if split is not None:   # the lines below in two compiled passes around numpy's cos / sin (same values)
            n = len(a)
            av, rv, no_ret = np.empty(n), np.empty(n), np.empty(n)
            counts = np.zeros(2, np.int64)
            split(a, r, float(o.lidar_yaw_rad), float(o.range_min_m), float(o.range_max_m), av, rv, no_ret, counts)
            n_valid = int(counts[0])
            if n_valid < o.min_valid_points:
                raise SlamInputError(f"scan has {n_valid} valid returns of {a.size} samples "
                                     f"(< min_valid_points {o.min_valid_points}); skipped")
            av, rv = av[:n_valid], rv[:n_valid]
            pts = np.empty((n_valid, 2))
            _polar_fn()(rv, np.cos(av), np.sin(av), float(o.lidar_x_m), float(o.lidar_y_m), pts)
            return pts, no_ret[:counts[1]]
        keep = np.isfinite(a)
        if o.fov_width_rad < 2 * math.pi:
            d = np.abs((a - o.fov_center_rad + math.pi) % (2 * math.pi) - math.pi)
            keep &= d <= o.fov_width_rad / 2
        a = a + o.lidar_yaw_rad                          # sensor frame -> robot-frame directions
        if o.ignore_human:
            d = np.abs((a - o.ignore_human_center_rad + math.pi) % (2 * math.pi) - math.pi)
            keep &= d > o.ignore_human_width_rad / 2
        with np.errstate(invalid="ignore"):
            valid = keep & np.isfinite(r) & (r >= o.range_min_m) & (r <= o.range_max_m) & (r > 0)
        n_valid = int(valid.sum())
        if n_valid < o.min_valid_points:
            raise SlamInputError(f"scan has {n_valid} valid returns of {a.size} samples "
                                 f"(< min_valid_points {o.min_valid_points}); skipped")
        av, rv = a[valid], r[valid]
        pts = np.column_stack([rv * np.cos(av) + o.lidar_x_m, rv * np.sin(av) + o.lidar_y_m])
        return pts, a[keep & ~valid]

    def _accumulate_prior(self, motion_prior, prior_sigma) -> None:
        """Compose ``motion_prior`` (and its variance) into the pending prior."""
        try:
            d = tuple(float(v) for v in motion_prior)
        except (TypeError, ValueError):
            d = ()
        if len(d) != 3 or not all(math.isfinite(v) for v in d):
            raise SlamInputError(f"motion_prior must be 3 finite numbers (dx, dy, dtheta), got {motion_prior!r}")
        o = self.options
        dist = math.hypot(d[0], d[1])
        if prior_sigma is not None:
            sxy, sth = (float(v) for v in prior_sigma)
        else:
            sxy = o.prior_sigma_xy_m + o.prior_sigma_xy_frac * dist
            sth = o.prior_sigma_theta_rad + o.prior_sigma_theta_frac * abs(d[2]) + o.prior_sigma_theta_per_m_rad * dist
        p = self._pending
        if p is None:
            self._pending = (*d, sxy * sxy, sth * sth)
        else:
            c = compose((p[0], p[1], p[2]), d)       # type: ignore[arg-type]
            self._pending = (*c, p[3] + sxy * sxy, p[4] + sth * sth)

    def predicted_pose(self, stamp: float) -> Pose:
        """The prediction (pose + pending prior, else constant velocity) as a Pose with status
        "predicted": what the service publishes for a skipped scan."""
        pred, _, _ = self._prediction(float(stamp))
        return Pose(stamp=float(stamp), seq=self.seq, x=pred[0], y=pred[1], theta=pred[2], score=0.0,
                    update_ms=0.0, status="predicted")

    def _prediction(self, stamp: float) -> tuple[tuple[float, float, float], float, float]:
        """(predicted pose, translation std [m], rotation std [rad]), and whether a prior was given."""
        o = self.options
        if self._pending is not None:
            p = self._pending
            return compose(self.pose, (p[0], p[1], p[2])), math.sqrt(p[3]), math.sqrt(p[4])
        return self._predict(stamp, None), o.cv_sigma_xy_m, o.cv_sigma_theta_rad

    def _predict(self, stamp: float, motion_prior) -> tuple[float, float, float]:
        if motion_prior is not None:
            return compose(self.pose, tuple(float(v) for v in motion_prior))  # type: ignore[arg-type]
        scale = 1.0
        if self._last_stamp is not None and self._last_dt > 0:
            dt = stamp - self._last_stamp
            if 0 < dt < 5 * self._last_dt:
                scale = dt / self._last_dt
        d = self._last_delta
        return compose(self.pose, (d[0] * scale, d[1] * scale, d[2] * scale))

    def update(self, angles_rad: np.ndarray, ranges_m: np.ndarray, stamp: float,
               motion_prior: tuple[float, float, float] | None = None,
               prior_sigma: tuple[float, float] | None = None) -> Pose:
        """Process one scan; return the robot pose (map frame) at ``stamp``.

        angles_rad: sensor frame (= robot frame for the default mount), CCW [rad], any order/FOV;
        ranges_m [m], 0/nan/inf = no return. motion_prior: robot-frame (dx, dy, dtheta) since the
        previous scan given to update (skipped ones included: their priors are kept and composed);
        prior_sigma: its (translation [m], rotation [rad]) std (default: the ``prior_sigma_*`` model).
        Raises SlamInputError (pose and map untouched, the prior kept) for an unusable scan.
        """
        t0 = time.perf_counter()
        o = self.options
        if self.backend is not None:
            self._apply_backend()
        if motion_prior is not None:
            self._accumulate_prior(motion_prior, prior_sigma)
        try:
            pts, no_ret = self._points(angles_rad, ranges_m)
        except SlamInputError:
            self.skipped += 1
            self.status = "predicted"
            raise
        stamp = float(stamp)
        prev = self.pose
        status = "matched"
        try:
            if self.scans == 0 and not self.frozen:
                pose, score, accepted = self.pose, 1.0, True
            else:
                pred, sxy, sth = self._prediction(stamp)
                self.last_cov = cov = np.zeros((3, 3))     # np.diag's values, without its list
                cov[0, 0] = cov[1, 1] = sxy * sxy
                cov[2, 2] = sth * sth
                pose, score, accepted = self._match(pts, pred, sxy, sth)
                if not accepted:
                    status = "lost" if self._rejects_in_row >= o.lost_after_rejects else "rejected"
            if accepted and not self.frozen:
                self._integrate(pose, pts, no_ret)
        except GridCapError as exc:
            self.skipped += 1
            self.status = "lost"
            raise SlamMapFullError(str(exc)) from exc
        self._pending = None
        self.status = status
        self.pose = pose
        if self.backend is not None and self.scans > 0:
            self._accumulate_cov(pose)
        if accepted and self.backend is not None and not self.frozen:
            self._maybe_keyframe(pose, stamp, pts, no_ret)
        if self.scans > 0:
            if self._last_stamp is not None:
                self._last_dt = stamp - self._last_stamp
            self._last_delta = relative(prev, pose)
        self._last_stamp = stamp
        self.scans += 1
        self.seq += 1
        self.last_score = score
        self.last_accepted = accepted
        if len(self.trajectory) < MAX_TRAJECTORY:
            self.trajectory.append((stamp, pose[0], pose[1], pose[2]))
        ms = (time.perf_counter() - t0) * 1e3
        return Pose(stamp=stamp, seq=self.seq, x=pose[0], y=pose[1], theta=pose[2], score=float(score), update_ms=ms,
                    status=status)

    # --- back end ------------------------------------------------------------------------
    def _accumulate_cov(self, pose) -> None:
        """Add the last match's covariance, rotated into the last key frame's axes."""
        k = self._last_kf
        if k is None:
            return
        c, s = math.cos(k[2]), math.sin(k[2])
        r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        self._kf_cov += r @ self.last_cov @ r.T

    def _maybe_keyframe(self, pose, stamp: float, pts: np.ndarray, no_ret: np.ndarray) -> None:
        o = self.options
        k = self._last_kf
        if k is not None:
            d = relative(k, pose)
            if math.hypot(d[0], d[1]) < o.keyframe_distance_m and abs(d[2]) < o.keyframe_angle_rad:
                return
        self._last_kf = pose
        cov, self._kf_cov = self._kf_cov, np.zeros((3, 3))
        self.backend.add_keyframe(pose, stamp, pts, no_ret, (o.lidar_x_m, o.lidar_y_m), cov if k is not None else None)

    def _apply_backend(self) -> None:
        """Take a finished optimisation: correct the pose and swap in the re-rendered grid."""
        if not self.backend.result_ready:
            return
        out = self.backend.take_result(self.grid)
        if out is None:
            return
        grid, correct = out
        self.pose = correct(self.pose)
        if self._last_kf is not None:
            self._last_kf = correct(self._last_kf)
        self.grid = grid
        self._lf = None

    def _match(self, pts: np.ndarray, pred: tuple[float, float, float], sxy: float = 1.0,
               sth: float = 1.0) -> tuple[tuple[float, float, float], float, bool]:
        o = self.options
        res = o.resolution_m
        given = self._pending is not None
        lin_w = o.search_linear_m
        ang_w = o.search_angular_rad
        if given:       # a given prior: the window covers search_window_sigma of its stds (capped)
            lin_w = max(lin_w, min(o.search_window_sigma * sxy, o.search_linear_max_m))
            ang_w = max(ang_w, min(o.search_window_sigma * sth, o.search_angular_max_rad))
        def noise_var(p: np.ndarray) -> np.ndarray:
            return (o.range_noise_std_m + o.range_noise_frac * np.sqrt((p * p).sum(axis=1))) ** 2

        prep = _prep_fn() if (_voxel_ready and o.matcher != "bruteforce" and o.uses_refinement
                              and o.refine_prior_degenerate_weight <= 0 and pts.dtype == np.float64) else None
        # what needs no field first: a field rebuild waits for the previous scan's grid update
        if prep is not None:    # the lines below in one compiled call (same values)
            lin = lin_w + (1 << (o.search_levels - 1)) * res
            n = len(pts)
            search_buf, ref_buf, var, sums = np.empty((n, 2)), np.empty((n, 2)), np.empty(n), np.zeros(3)
            counts = np.zeros(3, np.int64)
            rmax = prep(np.ascontiguousarray(pts), float(o.search_voxel_m), float(o.refine_voxel_m),
                        float(o.range_noise_std_m), float(o.range_noise_frac), search_buf, ref_buf, var, sums, counts)
            reach = float(rmax) + lin + 2 * res
            search_pts, ref_pts, var = search_buf[:counts[0]], ref_buf[:counts[1]], var[:counts[1]]
            walls = self._wall_matrix(sums) if counts[2] >= 3 else np.zeros((2, 2))
        else:
            if o.matcher == "bruteforce":
                lin = max(o.range_x_cells, o.range_y_cells) / 2 * res + res
                search_pts = pts
            else:
                lin = lin_w + (1 << (o.search_levels - 1)) * res
                search_pts = voxel_filter(pts, o.search_voxel_m)
            reach = float(np.sqrt((pts * pts).sum(axis=1)).max()) + lin + 2 * res
            ref_pts = voxel_filter(pts, o.refine_voxel_m)
            if o.uses_refinement:
                var = noise_var(ref_pts)
                walls = self._wall_information(search_pts)
        lf = self._likelihood(pred, reach)
        if o.matcher == "bruteforce":
            if lf.cache.get("u8") is None:
                lf.cache["u8"] = lf.quantized()
            m = match_bruteforce(lf.cache["u8"], search_pts, *pred, x_var_cells=o.x_var_cells,
                                 y_var_cells=o.y_var_cells, angle_var_deg=o.angle_var_deg,
                                 range_x_cells=o.range_x_cells, range_y_cells=o.range_y_cells,
                                 range_angle_deg=o.range_angle_deg)
        else:
            m = match_correlative(lf, search_pts, *pred, linear_window_m=lin_w,
                                  angular_window_rad=ang_w, angle_step_rad=o.search_angle_step_rad,
                                  levels=o.search_levels, keep=o.search_keep, sigma_xy_m=sxy, sigma_theta_rad=sth,
                                  translation_weight=o.translation_delta_cost_weight,
                                  rotation_weight=o.rotation_delta_cost_weight, kernel=o.refine_kernel)
        pose = (m.x, m.y, m.theta)
        if o.uses_refinement:
            kw = {"kernel": o.refine_kernel}
            if o.refine_prior_weight > 0 or o.refine_prior_rotation_weight > 0 or o.refine_prior_degenerate_weight > 0:
                kw |= {"prior": pred, "prior_weight": self._prior_weights(walls, pred[2], len(ref_pts), sxy, sth)}
            two = None
            if (o.refine_final_sigma_m > 0 and not o.refine_coarse_on_search_points and "prior" in kw
                    and o.refine_kernel != "numpy"):
                # both stages and the final score in one compiled call (None: not applicable / not loaded)
                two = refine_two_stage(lf, o.refine_final_sigma_m, ref_pts, *pose, iterations=o.refine_iterations,
                                       extra_var_m2=var, prior=kw["prior"], prior_weight=kw["prior_weight"])
            if two is not None:
                r = RefineResult(two[0], two[1], two[2], two[3], 0)
            elif o.refine_final_sigma_m > 0 and o.refine_coarse_on_search_points:
                r = refine_lm(lf, search_pts, *pose, iterations=o.refine_iterations,
                              extra_var_m2=noise_var(search_pts), **kw)
            else:
                r = refine_lm(lf, ref_pts, *pose, iterations=o.refine_iterations, extra_var_m2=var, **kw)
            if o.refine_final_sigma_m > 0 and two is None:
                sharp = self._sharp[1] if self._sharp is not None and self._sharp[0] is lf else None
                if sharp is None:       # shares data, wall lines and cache; one per field (not in lf.cache:
                    sharp = replace(lf, sigma_m=o.refine_final_sigma_m)   # a cycle would keep old fields alive)
                    self._sharp = (lf, sharp)
                r = refine_lm(sharp, ref_pts, r.x, r.y, r.theta, iterations=o.refine_iterations, extra_var_m2=var,
                              **kw)
                r = replace(r, score=score_at(lf, ref_pts, r.x, r.y, r.theta))
            self.last_cov = self._match_covariance(walls, r.theta, sxy, sth)
            if math.hypot(r.x - m.x, r.y - m.y) <= o.max_correction_m:
                pose, score = (r.x, r.y, wrap(r.theta)), r.score
            else:
                score = score_at(lf, ref_pts, *pose)
        else:
            score = m.score        # the matcher's own (cell-centre) score: no wall-line fits needed
        bad = score < o.min_score
        if not bad and o.prior_gate_sigma > 0:
            dx, dy, dth = pose[0] - pred[0], pose[1] - pred[1], wrap(pose[2] - pred[2])
            maha = math.sqrt((dx * dx + dy * dy) / (sxy * sxy) + (dth / sth) ** 2)
            if maha > o.prior_gate_sigma:   # a correction beyond the prior's uncertainty: clearly better?
                prior_score = score_at(lf, ref_pts, *pred) if o.uses_refinement else m.score
                bad = score < prior_score + o.prior_override_margin
        self.last_prior_gate = bad and score >= o.min_score
        if bad and self._rejects_in_row < o.max_rejects:
            self._rejects_in_row += 1
            self.rejected += 1
            return pred, score, False
        self._rejects_in_row = 0
        return (pose[0], pose[1], wrap(pose[2])), score, True

    def _wall_information(self, pts: np.ndarray) -> np.ndarray:
        """The scan's wall normals as translation information, robot frame (2x2): ``M =
        sum(n n^T) / match_points_ref`` (correlated points count as fewer); its eigenvalue along
        a featureless corridor's axis is ~0."""
        fn = _walls_fn() if _voxel_ready and self.options.refine_prior_degenerate_weight <= 0 else None
        if fn is not None and pts.dtype == np.float64 and pts.ndim == 2:
            # compiled (the covariance's only input while the degenerate prior is off: sums in
            # point order rather than BLAS's, so the last bits may differ; poses do not depend on it)
            sums = np.zeros(3)
            if fn(np.ascontiguousarray(pts), sums) < 3:
                return np.zeros((2, 2))
            return self._wall_matrix(sums)
        ang = np.arctan2(pts[:, 1], pts[:, 0])
        p = pts[np.argsort(ang)]
        if len(p) >= 3:     # t[i] = p[i + 1] - p[i - 1], cyclic (np.roll's values, without its copies)
            t = np.empty_like(p)
            np.subtract(p[2:], p[:-2], out=t[1:-1])
            t[0] = p[1] - p[-1]
            t[-1] = p[0] - p[-2]
        else:
            t = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
        ln = np.sqrt(t[:, 0] * t[:, 0] + t[:, 1] * t[:, 1])
        ok = (ln > 1e-6) & (ln < 0.3)
        m = np.zeros((2, 2))
        if ok.sum() >= 3:
            n = np.column_stack([-t[ok, 1], t[ok, 0]]) / ln[ok, None]
            m = n.T @ n / self.options.match_points_ref
        return m

    def _wall_matrix(self, sums: np.ndarray) -> np.ndarray:
        """``_wall_information`` from the compiled sums (xx, xy, yy) of its normals."""
        return np.array([[sums[0], sums[1]], [sums[1], sums[2]]]) / self.options.match_points_ref

    def _prior_weights(self, m: np.ndarray, theta: float, n: int, sxy: float, sth: float) -> np.ndarray:
        """LM prior weights (map-frame axes; the diagonal (3,) when the degenerate term is off, else
        the 3x3 matrix): ``refine_prior_weight * n / sxy^2`` on
        translation, ``refine_prior_rotation_weight * n / sth^2`` on rotation, plus
        ``refine_prior_degenerate_weight * n / sxy^2`` along the directions the walls leave
        unconstrained (eigen-directions of ``m`` weighted by ``1 / (1 + (lambda /
        refine_prior_degenerate_info)^2)``): the prior holds a corridor's axis, not its width."""
        o = self.options
        wxy, wth = o.refine_prior_weight * n / (sxy * sxy), o.refine_prior_rotation_weight * n / (sth * sth)
        if o.refine_prior_degenerate_weight <= 0:  # diagonal: refine_lm runs its whole loop compiled
            return np.array([wxy, wxy, wth])
        c, s = math.cos(theta), math.sin(theta)
        r = np.array([[c, -s], [s, c]])
        w = np.zeros((3, 3))
        w[:2, :2] = np.eye(2) * wxy
        if o.refine_prior_degenerate_weight > 0:
            lam, vec = np.linalg.eigh(r @ m @ r.T)
            g = 1.0 / (1.0 + (np.maximum(lam, 0.0) / o.refine_prior_degenerate_info) ** 2)
            w[:2, :2] += (vec * g) @ vec.T * (o.refine_prior_degenerate_weight * n / (sxy * sxy))
        w[2, 2] = wth
        return w

    def _match_covariance(self, m: np.ndarray, theta: float, sxy: float, sth: float) -> np.ndarray:
        """Covariance (3x3, map-frame axes) of a match: the scan's wall information ``m``
        (``_wall_information``, robot frame) over ``match_sigma_m^2`` on top of the prior's;
        rotation: the prior's with ``match_sigma_rad``."""
        o = self.options
        c, s = math.cos(theta), math.sin(theta)
        a, b, d = float(m[0, 0]), float(m[0, 1]), float(m[1, 1])     # R m R^T / sigma^2 + I / sxy^2, in floats
        k, f = 1.0 / o.match_sigma_m ** 2, 1.0 / sxy ** 2
        i00 = (c * c * a - 2.0 * c * s * b + s * s * d) * k + f
        i01 = (c * s * (a - d) + (c * c - s * s) * b) * k
        i11 = (s * s * a + 2.0 * c * s * b + c * c * d) * k + f
        det = i00 * i11 - i01 * i01
        out = np.zeros((3, 3))
        out[0, 0], out[0, 1], out[1, 0], out[1, 1] = i11 / det, -i01 / det, -i01 / det, i00 / det
        out[2, 2] = 1.0 / (1.0 / o.match_sigma_rad ** 2 + 1.0 / sth ** 2)
        return out

    def _likelihood(self, pred: tuple[float, float, float], reach: float):
        """The likelihood field around ``pred`` covering ``reach`` metres: cached, rebuilt when the
        robot moved/turned enough, after some integrated scans, or when it would not cover."""
        o = self.options
        c = self._lf
        if c is not None:
            patch, (cx, cy, ct), creach, gen, scans_at = c
            moved = math.hypot(pred[0] - cx, pred[1] - cy)
            g = self._grid      # generation changes in this thread only; updates: see _integrate
            if (gen == g.generation and moved + reach <= creach
                    and moved <= o.likelihood_refresh_m and abs(wrap(pred[2] - ct)) <= o.likelihood_refresh_rad):
                if self._pending_grid is None:
                    if g.updates - scans_at < o.likelihood_refresh_scans:
                        return patch
                elif self._updates_before + 1 - scans_at < o.likelihood_refresh_scans:
                    return patch        # fresh enough whether or not the pending update counts
                elif self._updates_before - scans_at < o.likelihood_refresh_scans:
                    self._sync_grid()   # it depends on whether the pending update counted
                    if g.updates - scans_at < o.likelihood_refresh_scans:
                        return patch
        creach = reach + o.likelihood_refresh_m
        x, y = pred[0], pred[1]
        self.grid.ensure_contains(x - creach, y - creach, x + creach, y + creach)
        g = self.grid
        submit = _worker().submit if g.compiled and o.refine_kernel != "numpy" else None   # half on the worker
        patch = build_likelihood(g, x - creach, y - creach, x + creach, y + creach, o.likelihood_sigma_m, submit)
        self._lf = (patch, pred, creach, self.grid.generation, self.grid.updates)
        self.lf_builds += 1
        return patch

    def _integrate(self, pose: tuple[float, float, float], pts: np.ndarray, no_ret: np.ndarray) -> None:
        o = self.options
        x, y = pose[0], pose[1]
        reach = max(o.range_max_m, o.no_return_free_m) + 1.0
        g = self.grid                                   # waits for the previous scan's update
        g.ensure_contains(x - reach, y - reach, x + reach, y + reach)
        if g.compiled and o.refine_kernel != "numpy":   # nogil kernels: overlap with the next match
            self._updates_before = g.updates
            self._pending_grid = _worker().submit(_integrate_scan, g, o, pose, pts, no_ret)
        else:
            _integrate_scan(g, o, pose, pts, no_ret)

    # --- pose graph state (for Slam.export_state / import_state) ------------------------------
    def graph_state(self) -> dict | None:
        """The back end's pose graph and key frames (nodes with poses, stamps and scan points;
        edges with stds) as a msgpack-able dict, or None without a back end."""
        return None if self.backend is None else self.backend.to_dict()

    def load_graph_state(self, state: dict | None) -> None:
        """Restore ``graph_state()`` output; the front end continues from the last key frame."""
        if not state or self.backend is None:
            return
        self.backend.load_dict(state)
        if len(self.backend.graph):
            self._last_kf = tuple(float(v) for v in self.backend.graph.poses[-1])

    # --- state for save / resume (services/slam/persistence.py stores the dict) ----------------
    def export_state(self) -> dict:
        """Everything needed to continue in the same frame: options, the grid (cropped to the
        observed cells; arrays are copies), the pose and motion model, the trajectory.
        The pose graph (back end) adds its own entries to the same dict."""
        from .persistence import export_slam_state  # noqa: PLC0415 - the logic lives there

        state = export_slam_state(self)
        graph = self.graph_state()
        if graph is not None:
            state["graph"] = graph          # pose graph + key frames (services/slam/backend.py)
        return state

    def import_state(self, state: dict) -> None:
        """Restore a dict from export_state (raises persistence.StateError when it does not fit)."""
        from .persistence import StateError, import_slam_state  # noqa: PLC0415

        import_slam_state(self, state)
        try:
            self.load_graph_state(state.get("graph"))
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"slam state: pose graph unreadable ({exc})") from exc

    # --- outputs -------------------------------------------------------------------------
    def occupancy_grid(self, stamp: float) -> OccupancyGrid:
        """The map: known bounding box + margin, -1 unknown, 0..100 (row 0 = lowest y)."""
        self._map_seq += 1
        return self.grid.to_message(stamp, self._map_seq, self.options.map_margin_cells)
