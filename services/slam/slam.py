"""Lidar-only SLAM: scan-to-map matching plus occupancy-grid mapping (pure, no zenoh).

Per scan (``Slam.update``):
1. filter: drop non-finite angles and the "ignore human" sector; returns outside
   [range_min_m, range_max_m] (0, nan, inf included) are "no return";
2. predict: the previous pose composed with ``motion_prior`` (robot-frame dx, dy, dtheta
   since the previous scan) or, without one, with the last motion scaled to the stamp
   interval (constant velocity);
3. match against a likelihood field of the current map: ``fast`` = multi-resolution
   correlative search + Levenberg-Marquardt; ``bruteforce`` = the thesis's exhaustive window;
4. sanity check: a score below ``min_score`` (or a refinement that ran away) rejects the
   match: the prediction is kept, the score reported, the map untouched (after
   ``max_rejects`` rejects in a row the match is accepted, so new areas still get mapped);
5. integrate the scan into the grid at the pose.
The first scan is integrated at the initial pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from schemas import OccupancyGrid, Pose

from .bruteforce_matcher import match_bruteforce
from .correlative_matcher import match_correlative
from .likelihood import build_likelihood
from .occupancy_grid import GridMap
from .options import SlamOptions
from .refine import refine_lm, score_at, warm_up


MAX_TRAJECTORY = 2_000_000      # poses kept in ``Slam.trajectory`` (~3 days at 7 Hz)


class SlamInputError(ValueError):
    """A scan was unusable (too few valid returns, bad shapes); it was skipped."""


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
    k = np.floor(points / voxel_m).astype(np.int64)
    key = (k[:, 0] << 32) + (k[:, 1] & 0xFFFFFFFF)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    return np.column_stack([np.bincount(inv, weights=points[:, 0]) / cnt,
                            np.bincount(inv, weights=points[:, 1]) / cnt])


class Slam:
    """The SLAM core. Poses in the map frame; scans in the robot frame (CCW radians)."""

    def __init__(self, options: SlamOptions | None = None) -> None:
        self.options = options or SlamOptions()
        # compile (first run, ~2 s) or load from numba's cache (~0.4 s) the LM kernel now, not on
        # the first matched scan; once per process
        self.kernel_warm_up_s = warm_up() if self.options.uses_refinement else 0.0
        self.reset()

    # --- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the map and go back to the initial pose."""
        o = self.options
        self.grid = GridMap(o.resolution_m, o.initial_x_m, o.initial_y_m, o.initial_size_m, mode=o.grid_update,
                            w=o.w, hit_prob=o.hit_prob, miss_prob=o.miss_prob, clamp=o.logodds_clamp,
                            grow=o.grow, grow_step_m=o.grow_step_m)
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
        self.lf_builds = 0
        self.frozen = False         # True: the map is fixed (localization); scans are matched, never integrated
        self.trajectory: list[tuple[float, float, float, float]] = []   # (stamp, x, y, theta) per scan

    # --- scan handling -------------------------------------------------------------------
    def _points(self, angles_rad: np.ndarray, ranges_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Valid returns (N, 2) and no-return beam directions (K,) [rad], robot frame."""
        o = self.options
        a = np.asarray(angles_rad, np.float64).ravel()
        r = np.asarray(ranges_m, np.float64).ravel()
        if a.shape != r.shape:
            raise SlamInputError(f"scan angles ({a.size}) and ranges ({r.size}) differ in length")
        keep = np.isfinite(a)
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
        pts = np.column_stack([rv * np.cos(av), rv * np.sin(av)])
        return pts, a[keep & ~valid]

    def _predict(self, stamp: float, motion_prior) -> tuple[float, float, float]:
        if motion_prior is not None:
            d = tuple(float(v) for v in motion_prior)
            if len(d) != 3 or not all(math.isfinite(v) for v in d):
                raise SlamInputError(f"motion_prior must be 3 finite numbers (dx, dy, dtheta), got {motion_prior!r}")
            return compose(self.pose, d)  # type: ignore[arg-type]
        scale = 1.0
        if self._last_stamp is not None and self._last_dt > 0:
            dt = stamp - self._last_stamp
            if 0 < dt < 5 * self._last_dt:
                scale = dt / self._last_dt
        d = self._last_delta
        return compose(self.pose, (d[0] * scale, d[1] * scale, d[2] * scale))

    def update(self, angles_rad: np.ndarray, ranges_m: np.ndarray, stamp: float,
               motion_prior: tuple[float, float, float] | None = None) -> Pose:
        """Process one scan; return the robot pose (map frame) at ``stamp``.

        angles_rad: robot frame, CCW [rad], any order/FOV; ranges_m [m], 0/nan/inf = no return.
        Raises SlamInputError (pose and map untouched) for an unusable scan.
        """
        t0 = time.perf_counter()
        o = self.options
        pts, no_ret = self._points(angles_rad, ranges_m)
        stamp = float(stamp)
        prev = self.pose
        if self.scans == 0 and not self.frozen:
            pose, score, accepted = self.pose, 1.0, True
        else:
            pred = self._predict(stamp, motion_prior)
            pose, score, accepted = self._match(pts, pred)
        if accepted and not self.frozen:
            self._integrate(pose, pts, no_ret)
        self.pose = pose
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
        return Pose(stamp=stamp, seq=self.seq, x=pose[0], y=pose[1], theta=pose[2], score=float(score), update_ms=ms)

    def _match(self, pts: np.ndarray, pred: tuple[float, float, float]) -> tuple[tuple[float, float, float], float, bool]:
        o = self.options
        res = o.resolution_m
        if o.matcher == "bruteforce":
            lin = max(o.range_x_cells, o.range_y_cells) / 2 * res + res
            search_pts = pts
        else:
            lin = o.search_linear_m + (1 << (o.search_levels - 1)) * res
            search_pts = voxel_filter(pts, o.search_voxel_m)
        reach = float(np.sqrt((pts * pts).sum(axis=1)).max()) + lin + 2 * res
        lf = self._likelihood(pred, reach)
        if o.matcher == "bruteforce":
            if lf.cache.get("u8") is None:
                lf.cache["u8"] = lf.quantized()
            m = match_bruteforce(lf.cache["u8"], search_pts, *pred, x_var_cells=o.x_var_cells,
                                 y_var_cells=o.y_var_cells, angle_var_deg=o.angle_var_deg,
                                 range_x_cells=o.range_x_cells, range_y_cells=o.range_y_cells,
                                 range_angle_deg=o.range_angle_deg)
        else:
            m = match_correlative(lf, search_pts, *pred, linear_window_m=o.search_linear_m,
                                  angular_window_rad=o.search_angular_rad, angle_step_rad=o.search_angle_step_rad,
                                  levels=o.search_levels, keep=o.search_keep)
        pose = (m.x, m.y, m.theta)
        ref_pts = voxel_filter(pts, o.refine_voxel_m)
        if o.uses_refinement:
            def noise_var(p: np.ndarray) -> np.ndarray:
                return (o.range_noise_std_m + o.range_noise_frac * np.sqrt((p * p).sum(axis=1))) ** 2

            var = noise_var(ref_pts)
            if o.refine_final_sigma_m > 0 and o.refine_coarse_on_search_points:
                r = refine_lm(lf, search_pts, *pose, iterations=o.refine_iterations,
                              extra_var_m2=noise_var(search_pts))
            else:
                r = refine_lm(lf, ref_pts, *pose, iterations=o.refine_iterations, extra_var_m2=var)
            if o.refine_final_sigma_m > 0:
                sharp = replace(lf, sigma_m=o.refine_final_sigma_m)   # shares data and cache
                r = refine_lm(sharp, ref_pts, r.x, r.y, r.theta, iterations=o.refine_iterations, extra_var_m2=var)
                r = replace(r, score=score_at(lf, ref_pts, r.x, r.y, r.theta))
            if math.hypot(r.x - m.x, r.y - m.y) <= o.max_correction_m:
                pose, score = (r.x, r.y, wrap(r.theta)), r.score
            else:
                score = score_at(lf, ref_pts, *pose)
        else:
            score = m.score        # the matcher's own (cell-centre) score: no wall-line fits needed
        if score < o.min_score and self._rejects_in_row < o.max_rejects:
            self._rejects_in_row += 1
            self.rejected += 1
            return pred, score, False
        self._rejects_in_row = 0
        return (pose[0], pose[1], wrap(pose[2])), score, True

    def _likelihood(self, pred: tuple[float, float, float], reach: float):
        """The likelihood field around ``pred`` covering ``reach`` metres: cached, rebuilt when the
        robot moved/turned enough, after some integrated scans, or when it would not cover."""
        o = self.options
        c = self._lf
        if c is not None:
            patch, (cx, cy, ct), creach, gen, scans_at = c
            moved = math.hypot(pred[0] - cx, pred[1] - cy)
            if (gen == self.grid.generation and moved + reach <= creach
                    and moved <= o.likelihood_refresh_m and abs(wrap(pred[2] - ct)) <= o.likelihood_refresh_rad
                    and self.grid.updates - scans_at < o.likelihood_refresh_scans):
                return patch
        creach = reach + o.likelihood_refresh_m
        x, y = pred[0], pred[1]
        self.grid.ensure_contains(x - creach, y - creach, x + creach, y + creach)
        patch = build_likelihood(self.grid, x - creach, y - creach, x + creach, y + creach, o.likelihood_sigma_m)
        self._lf = (patch, pred, creach, self.grid.generation, self.grid.updates)
        self.lf_builds += 1
        return patch

    def _integrate(self, pose: tuple[float, float, float], pts: np.ndarray, no_ret: np.ndarray) -> None:
        o = self.options
        x, y, t = pose
        c, s = math.cos(t), math.sin(t)
        hits = np.column_stack([c * pts[:, 0] - s * pts[:, 1] + x, s * pts[:, 0] + c * pts[:, 1] + y])
        free = None
        if o.no_return_free_m > 0 and len(no_ret):
            d = o.no_return_free_m
            free = np.column_stack([x + d * np.cos(no_ret + t), y + d * np.sin(no_ret + t)])
        reach = max(o.range_max_m, o.no_return_free_m) + 1.0
        self.grid.ensure_contains(x - reach, y - reach, x + reach, y + reach)
        self.grid.integrate(x, y, hits, free, o.free_stop_m)

    # --- state for save / resume (services/slam/persistence.py stores the dict) ----------------
    def export_state(self) -> dict:
        """Everything needed to continue in the same frame: options, the grid (cropped to the
        observed cells; arrays are copies), the pose and motion model, the trajectory.
        The pose graph (back end) adds its own entries to the same dict."""
        from .persistence import export_slam_state  # noqa: PLC0415 - the logic lives there

        return export_slam_state(self)

    def import_state(self, state: dict) -> None:
        """Restore a dict from export_state (raises persistence.StateError when it does not fit)."""
        from .persistence import import_slam_state  # noqa: PLC0415

        import_slam_state(self, state)

    # --- outputs -------------------------------------------------------------------------
    def occupancy_grid(self, stamp: float) -> OccupancyGrid:
        """The map: known bounding box + margin, -1 unknown, 0..100 (row 0 = lowest y)."""
        self._map_seq += 1
        return self.grid.to_message(stamp, self._map_seq, self.options.map_margin_cells)
