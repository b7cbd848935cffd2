"""Typed options of the SLAM core (one frozen dataclass, every field with its unit).

Thesis parameters (table 4.1, notation "x_var / y_var / angle_var / range_x / range_y /
range_angle") keep their meaning: the brute-force matcher tries every pose offset from the
prediction in steps of ``x_var_cells`` / ``y_var_cells`` map cells and ``angle_var_deg``
degrees, over a window ``range_x_cells`` x ``range_y_cells`` cells and ``range_angle_deg``
degrees wide, centred on the prediction (offsets -range/2 .. +range/2). ``w`` is the weight
of a cell's previous value in the thesis's weighted occupancy update; ``ignore_human`` drops
an angular sector of the scan (the person carrying the lidar, behind it by default).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

MATCHERS = ("fast", "bruteforce")
REFINES = ("auto", "lm", "none")
GRID_UPDATES = ("logodds", "weighted")
ROBUST_KERNELS = ("gnc", "cauchy", "huber", "none")


class SlamOptionsError(ValueError):
    """An option value is out of range; the message names the field."""


@dataclass(frozen=True)
class SlamOptions:
    """Options of :class:`services.slam.slam.Slam`. Frames: map (poses), robot (scans)."""

    # --- map -----------------------------------------------------------------------------
    resolution_m: float = 0.05            # grid cell size [m]
    initial_size_m: float = 40.0          # side of the first allocation, centred on the initial pose [m]
    grow: bool = True                     # re-allocate when the robot nears an edge (else fixed size)
    grow_step_m: float = 10.0             # minimum growth per re-allocation and side [m]
    grid_update: str = "logodds"          # "logodds" or the thesis's "weighted" update
    w: float = 0.7                        # weighted: new = w * old + (1 - w) * measurement (0 free, 1 hit)
    hit_prob: float = 0.7                 # logodds: inverse sensor model at a ray end (0.5..1)
    miss_prob: float = 0.4                # logodds: inverse sensor model along a ray (0..0.5)
    logodds_clamp: float = 4.0            # logodds: |value| limit (keeps the map adaptable)
    free_stop_m: float = 0.1              # free space along a ray stops this short of its return [m]
    no_return_free_m: float = 0.0         # mark free up to this distance along no-return beams [m] (0 = off)
    map_margin_cells: int = 5             # margin around the known bounding box in occupancy_grid() [cells]
    max_grid_cells: int = 36_000_000      # the grid may not grow beyond this many cells (~13 B each;
                                          # 36 M = 300 m x 300 m at 5 cm): a diverging run stops there

    # --- scan filtering ------------------------------------------------------------------
    range_min_m: float = 0.15             # returns closer than this are invalid [m]
    range_max_m: float = 8.0              # returns farther than this count as no return [m]
    min_valid_points: int = 20            # fewer valid returns: the scan is skipped
    ignore_human: bool = False            # drop the sector below (thesis "ignore human")
    ignore_human_center_rad: float = math.pi  # sector centre, robot frame CCW [rad] (pi = behind)
    ignore_human_width_rad: float = math.radians(60.0)  # full sector width [rad]
    # lidar mount pose in the robot frame: scan angles/ranges are in the sensor frame; points are
    # moved to the robot frame and free-space rays start at the sensor, not the robot centre
    lidar_x_m: float = 0.0                # sensor position, robot frame [m] (+x forward)
    lidar_y_m: float = 0.0                # [m] (+y left)
    lidar_yaw_rad: float = 0.0            # sensor front vs robot +x, CCW [rad]
    fov_center_rad: float = 0.0           # usable field of view: centre, sensor frame CCW [rad]
    fov_width_rad: float = 2 * math.pi    # ... full width [rad] (2 pi = every beam); beams outside: dropped

    # --- matching ------------------------------------------------------------------------
    matcher: str = "fast"                 # "fast" (multi-resolution + LM) or "bruteforce" (thesis)
    refine: str = "auto"                  # "lm" | "none" | "auto" (lm for fast, none for bruteforce)
    # bruteforce window (thesis table 4.1): steps and full widths, in map cells and degrees
    x_var_cells: int = 2
    y_var_cells: int = 2
    angle_var_deg: float = 3.0
    range_x_cells: int = 20
    range_y_cells: int = 20
    range_angle_deg: float = 60.0
    # fast: half-widths of the search window around the prediction, coarse steps
    search_linear_m: float = 0.25         # +- translation window [m]
    search_angular_rad: float = math.radians(15.0)  # +- rotation window [rad]
    search_angle_step_rad: float = math.radians(1.0)  # angular step of the correlative search [rad]
    search_levels: int = 3                # pyramid levels (top block = 2**(levels-1) cells)
    search_keep: int = 8                  # candidates kept per pyramid level
    search_voxel_m: float = 0.10          # points thinned to voxel centroids for the search [m]
    refine_voxel_m: float = 0.03          # points thinned to voxel centroids for refinement [m]
    refine_iterations: int = 12           # Levenberg-Marquardt iterations (max)
    refine_kernel: str = "auto"           # LM evaluation: auto (numba when importable) | numba | numpy
                                          # (numpy: ~40 % slower per scan, ~110 MB less RSS: no LLVM)
    likelihood_sigma_m: float = 0.06      # std of the smoothed likelihood field [m]
    refine_final_sigma_m: float = 0.015   # second LM stage on a sharper field [m] (0 = single stage)
    refine_coarse_on_search_points: bool = False  # first LM stage on the (sparser) search points
    range_noise_std_m: float = 0.0        # return noise model: std = this + frac * range [m]
    range_noise_frac: float = 0.0         # (widens the likelihood of far returns in refinement)
    likelihood_refresh_m: float = 0.25    # rebuild the cached field after moving this far [m]
    likelihood_refresh_rad: float = math.radians(30.0)  # ... or turning this much [rad]
    likelihood_refresh_scans: int = 8     # ... or after this many integrated scans
    min_score: float = 0.25               # below: match rejected, prediction kept, map untouched
    max_rejects: int = 5                  # after this many rejects in a row the match is accepted
    max_correction_m: float = 0.5         # a refined pose farther than this from the search result: rejected [m]
    lost_after_rejects: int = 3           # this many rejects in a row: Pose.status "lost" (else "rejected")

    # --- the motion prior (Cartographer's real-time correlative matcher + Ceres costs) -----------
    # Uncertainty of a given motion prior (odometry / cmd_vel), per scan: std = base + frac * motion.
    prior_sigma_xy_m: float = 0.03        # translation std of a prior [m] ...
    prior_sigma_xy_frac: float = 0.10     # ... + this fraction of the distance moved
    prior_sigma_theta_rad: float = math.radians(1.5)  # rotation std of a prior [rad] ...
    prior_sigma_theta_frac: float = 0.10  # ... + this fraction of the angle turned
    prior_sigma_theta_per_m_rad: float = math.radians(2.0)  # ... + this per metre moved [rad/m]
    # without a prior (constant-velocity prediction) the prior is weak: these stds
    cv_sigma_xy_m: float = 0.25           # [m]
    cv_sigma_theta_rad: float = math.radians(15.0)  # [rad]
    # search scores are multiplied by exp(-(wt (d/sxy)^2 + wr (dth/sth)^2) / 2), d = offset from the prior
    translation_delta_cost_weight: float = 0.5    # [1] (0 = no cost: the thesis / round-one matcher)
    rotation_delta_cost_weight: float = 0.5       # [1]
    refine_prior_weight: float = 0.01     # LM: prior translation residual weight per point, in units of (d/sigma)^2 [1]
    refine_prior_rotation_weight: float = 0.01  # LM: the same for the rotation [1]
    refine_prior_degenerate_weight: float = 0.0  # LM: extra translation weight along wall-less directions [1] ...
    refine_prior_degenerate_info: float = 1.0   # ... fading as the walls' information there reaches this [1]
    prior_gate_sigma: float = 3.0         # a correction beyond this many prior stds (Mahalanobis) ...
    prior_override_margin: float = 0.08   # ... needs a score this much better than the prior pose's
    search_window_sigma: float = 3.0      # search window half-width >= this many prior stds ...
    search_linear_max_m: float = 1.5      # ... up to this [m]
    search_angular_max_rad: float = math.radians(30.0)  # ... and this [rad]

    # --- back end: key frames, pose graph, loop closure (services/slam/pose_graph.py) ------
    loop_closure: bool = True             # build the pose graph and close loops (needs gtsam)
    loop_background: bool = True          # search + optimise in a worker thread (False: inline, deterministic)
    keyframe_distance_m: float = 0.3      # a new key frame after moving this far [m] ...
    keyframe_angle_rad: float = math.radians(15.0)  # ... or turning this much [rad]
    loop_min_travel_m: float = 8.0        # candidates: key frames at least this far back along the path [m]
    loop_search_radius_m: float = 1.0     # base search radius around the current estimate [m] ...
    loop_search_growth: float = 0.03      # ... + this fraction of the path travelled since the candidate
    loop_search_max_m: float = 4.0        # ... capped [m]
    loop_candidate_distance_m: float = 0.0  # candidates up to this far away too (their submap may see where
                                          # n is; Cartographer: max_constraint_distance 15 m) [m] (0: the radius)
    loop_search_angular_rad: float = math.radians(20.0)  # +- rotation window of the loop search [rad]
    loop_matcher: str = "bnb"             # loop search: bnb (exact branch and bound) | correlative (beam)
    loop_ambiguity_ratio: float = 0.9     # bnb: refused when a pose 0.5 m+ away reaches this share of the best score
    loop_min_score: float = 0.55          # a closure candidate needs at least this score on the submap's observed cells ...
    loop_min_overlap: float = 0.4         # ... with at least this share of its points on them [1] ...
    loop_max_far_side: float = 0.45       # ... at most this share of those on surfaces the submap saw only
                                          # from the far side (a wall's other face) [1] (1: off)
    loop_chi2_gate: float = 16.3          # ... and a correction inside the chain's uncertainty (chi^2, 3 dof, 99.9 %)
    loop_submap_keyframes: int = 10       # key frames either side of the candidate in its submap
    loop_every_keyframes: int = 2         # search from every n-th key frame
    loop_max_candidates: int = 3          # nearest candidate submaps tried per search
    edge_sigma_xy_m: float = 0.01         # std of a scan-matching edge between consecutive key frames [m] ...
    edge_sigma_xy_frac: float = 0.01      # ... + this fraction of its length
    edge_sigma_theta_rad: float = math.radians(0.1)  # [rad]
    loop_sigma_xy_m: float = 0.05         # std of a loop-closure edge [m]
    loop_sigma_theta_rad: float = math.radians(1.0)  # [rad]
    match_sigma_m: float = 0.01           # a match's translation std along well-seen wall normals [m]
    match_sigma_rad: float = math.radians(0.1)  # a match's rotation std [rad]
    match_points_ref: float = 20.0        # search points (10 cm voxels) that count as one independent normal [1]
    loop_robust_kernel: str = "gnc"       # loop edges: gnc (graduated non-convexity, TLS) | cauchy | huber | none

    # --- initial pose (map frame) --------------------------------------------------------
    initial_x_m: float = 0.0
    initial_y_m: float = 0.0
    initial_theta_rad: float = 0.0

    def __post_init__(self) -> None:
        def check(ok: bool, name: str, why: str) -> None:
            if not ok:
                raise SlamOptionsError(f"slam option {name}={getattr(self, name)!r}: {why}")

        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise SlamOptionsError(f"slam option {f.name}={v!r}: must be finite")
        check(self.resolution_m > 0, "resolution_m", "must be > 0")
        check(self.initial_size_m >= 20 * self.resolution_m, "initial_size_m", "must be >= 20 cells")
        check(self.grow_step_m > 0, "grow_step_m", "must be > 0")
        check(self.grid_update in GRID_UPDATES, "grid_update", f"must be one of {GRID_UPDATES}")
        check(0.0 <= self.w < 1.0, "w", "must be in [0, 1)")
        check(0.5 < self.hit_prob < 1.0, "hit_prob", "must be in (0.5, 1)")
        check(0.0 < self.miss_prob < 0.5, "miss_prob", "must be in (0, 0.5)")
        check(self.logodds_clamp > 0, "logodds_clamp", "must be > 0")
        check(self.free_stop_m >= 0, "free_stop_m", "must be >= 0")
        check(self.no_return_free_m >= 0, "no_return_free_m", "must be >= 0")
        check(self.map_margin_cells >= 0, "map_margin_cells", "must be >= 0")
        check(self.range_min_m >= 0, "range_min_m", "must be >= 0")
        check(self.range_max_m > self.range_min_m, "range_max_m", "must be > range_min_m")
        check(self.min_valid_points >= 3, "min_valid_points", "must be >= 3")
        check(0 < self.ignore_human_width_rad < 2 * math.pi, "ignore_human_width_rad", "must be in (0, 2 pi)")
        check(self.matcher in MATCHERS, "matcher", f"must be one of {MATCHERS}")
        check(self.refine in REFINES, "refine", f"must be one of {REFINES}")
        check(self.refine_kernel in ("auto", "numba", "numpy"), "refine_kernel", "must be auto, numba or numpy")
        for name in ("x_var_cells", "y_var_cells"):
            check(getattr(self, name) >= 1, name, "must be >= 1 cell")
        for name in ("range_x_cells", "range_y_cells"):
            check(getattr(self, name) >= 0, name, "must be >= 0 cells")
        check(self.angle_var_deg > 0, "angle_var_deg", "must be > 0")
        check(0 <= self.range_angle_deg <= 360, "range_angle_deg", "must be in [0, 360]")
        check(self.search_linear_m >= 0, "search_linear_m", "must be >= 0")
        check(0 <= self.search_angular_rad <= math.pi, "search_angular_rad", "must be in [0, pi]")
        check(self.search_angle_step_rad > 0, "search_angle_step_rad", "must be > 0")
        check(1 <= self.search_levels <= 6, "search_levels", "must be 1..6")
        check(self.search_keep >= 1, "search_keep", "must be >= 1")
        check(self.search_voxel_m >= 0, "search_voxel_m", "must be >= 0")
        check(self.refine_voxel_m >= 0, "refine_voxel_m", "must be >= 0")
        check(self.refine_iterations >= 1, "refine_iterations", "must be >= 1")
        check(self.likelihood_sigma_m > 0, "likelihood_sigma_m", "must be > 0")
        check(0 <= self.refine_final_sigma_m <= self.likelihood_sigma_m, "refine_final_sigma_m",
              "must be in [0, likelihood_sigma_m]")
        check(self.range_noise_std_m >= 0, "range_noise_std_m", "must be >= 0")
        check(self.range_noise_frac >= 0, "range_noise_frac", "must be >= 0")
        check(self.likelihood_refresh_m >= 0, "likelihood_refresh_m", "must be >= 0")
        check(self.likelihood_refresh_rad >= 0, "likelihood_refresh_rad", "must be >= 0")
        check(self.likelihood_refresh_scans >= 1, "likelihood_refresh_scans", "must be >= 1")
        check(0 <= self.min_score <= 1, "min_score", "must be in [0, 1]")
        check(self.max_rejects >= 0, "max_rejects", "must be >= 0")
        check(self.max_correction_m > 0, "max_correction_m", "must be > 0")
        check(self.max_grid_cells >= 10_000, "max_grid_cells", "must be >= 10000")
        check(0 < self.fov_width_rad <= 2 * math.pi, "fov_width_rad", "must be in (0, 2 pi]")
        check(self.lost_after_rejects >= 1, "lost_after_rejects", "must be >= 1")
        for name in ("prior_sigma_xy_m", "prior_sigma_theta_rad", "cv_sigma_xy_m", "cv_sigma_theta_rad",
                     "edge_sigma_xy_m", "edge_sigma_theta_rad", "loop_sigma_xy_m", "loop_sigma_theta_rad",
                     "keyframe_distance_m", "keyframe_angle_rad", "loop_search_radius_m", "loop_search_max_m",
                     "prior_gate_sigma", "search_window_sigma", "search_linear_max_m", "search_angular_max_rad",
                     "loop_search_angular_rad", "loop_chi2_gate", "refine_prior_degenerate_info", "match_sigma_m",
                     "match_sigma_rad", "match_points_ref"):
            check(getattr(self, name) > 0, name, "must be > 0")
        for name in ("prior_sigma_xy_frac", "prior_sigma_theta_frac", "prior_sigma_theta_per_m_rad",
                     "translation_delta_cost_weight", "rotation_delta_cost_weight", "refine_prior_weight",
                     "refine_prior_rotation_weight", "refine_prior_degenerate_weight",
                     "prior_override_margin", "loop_min_travel_m", "loop_search_growth", "edge_sigma_xy_frac",
                     "loop_candidate_distance_m"):
            check(getattr(self, name) >= 0, name, "must be >= 0")
        check(0 <= self.loop_min_score <= 1, "loop_min_score", "must be in [0, 1]")
        check(0 <= self.loop_min_overlap <= 1, "loop_min_overlap", "must be in [0, 1]")
        check(0 <= self.loop_max_far_side <= 1, "loop_max_far_side", "must be in [0, 1]")
        check(self.loop_matcher in ("bnb", "correlative"), "loop_matcher", "must be bnb or correlative")
        check(0 < self.loop_ambiguity_ratio <= 1, "loop_ambiguity_ratio", "must be in (0, 1]")
        for name in ("loop_submap_keyframes", "loop_every_keyframes", "loop_max_candidates"):
            check(getattr(self, name) >= 1, name, "must be >= 1")
        check(self.loop_robust_kernel in ROBUST_KERNELS, "loop_robust_kernel", f"must be one of {ROBUST_KERNELS}")

    @property
    def uses_refinement(self) -> bool:
        """True when the matcher result is refined by Levenberg-Marquardt."""
        if self.refine == "auto":
            return self.matcher == "fast"
        return self.refine == "lm"

    def with_changes(self, **changes: Any) -> "SlamOptions":
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def thesis_parameters(text: str) -> dict[str, float]:
    """Parse the thesis notation "x_var / y_var / angle_var / range_x / range_y / range_angle".

    Returns the matching SlamOptions fields, e.g. ``"2/2/3/20/20/60"``.
    """
    parts = [p.strip() for p in text.split("/")]
    if len(parts) != 6:
        raise SlamOptionsError(f"thesis parameters {text!r}: need 6 values 'x_var/y_var/angle_var/range_x/range_y/range_angle'")
    try:
        xv, yv, av, rx, ry, ra = (float(p) for p in parts)
    except ValueError as exc:
        raise SlamOptionsError(f"thesis parameters {text!r}: values must be numbers") from exc
    return {"x_var_cells": int(xv), "y_var_cells": int(yv), "angle_var_deg": av, "range_x_cells": int(rx),
            "range_y_cells": int(ry), "range_angle_deg": ra}
