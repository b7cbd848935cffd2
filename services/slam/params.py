"""Ranges and units of every SLAM option: the one place they are declared.

``FIELDS``: one spec per :class:`services.slam.options.SlamOptions` field (the names of the
``slam/config`` queryable, SI units). ``OPTIONS``: the ``lasernav slam`` flags, derived from
``FIELDS`` (flags in degrees are the radian specs scaled). The CLI checks flags, ``--config``
entries and ``LASERNAV_*`` variables against ``OPTIONS``; bus patches are validated with
``FIELDS``; SlamOptions itself still checks cross-field rules (range_max_m > range_min_m).
Bounds keep one scan's work and the map's memory bounded: resolution >= 2 cm, a first map
<= 100 m wide, range_max_m <= 40 m, and search windows whose worst case was measured on the
shared 2-core machine (sim + slam, maze): fast at search_linear_m 1 m, +-30 deg, 0.5 deg
steps took 0.6-1.2 s per scan (2 m, +-180 deg, 0.2 deg: > 50 s, and a config patch waited
that long); bruteforce 1/1/40/40/1/120 took 2 s per scan, hence <= 30 cells and 90 deg.
Slower scans are dropped (newest wins), config patches are still answered within a scan.
"""

from __future__ import annotations

import math
from dataclasses import replace

from services.config import Param
from services.slam.options import GRID_UPDATES, MATCHERS, REFINES, ROBUST_KERNELS, SlamOptions

_PI = math.pi
_DEFAULTS = SlamOptions()


def _spec(kind: type, **spec) -> Param:
    """A SlamOptions field's spec; its default is filled in from SlamOptions (below)."""
    return Param(None, kind, **spec)


def _deg(spec: Param) -> Param:
    """A radian spec as a degree flag's spec."""
    scale = 180.0 / _PI
    return replace(spec, default=spec.default * scale, unit="deg",
                   min=None if spec.min is None else spec.min * scale,
                   max=None if spec.max is None else spec.max * scale)


_SPECS: dict[str, Param] = {
    "resolution_m": _spec(float, min=0.02, max=0.5, unit="m", help="grid cell size"),
    "initial_size_m": _spec(float, min=2.0, max=100.0, unit="m", help="side of the first map allocation"),
    "grow": _spec(bool, help="grow the map when the robot nears an edge"),
    "grow_step_m": _spec(float, min=1.0, max=50.0, unit="m", help="minimum growth per re-allocation"),
    "grid_update": _spec(str, choices=GRID_UPDATES, help="occupancy update model"),
    "w": _spec(float, min=0.0, max=0.99, unit="1", help="weighted update: weight of the previous value"),
    "hit_prob": _spec(float, min=0.51, max=0.99, unit="1", help="logodds: inverse sensor model at a return"),
    "miss_prob": _spec(float, min=0.01, max=0.49, unit="1", help="logodds: inverse sensor model along a ray"),
    "logodds_clamp": _spec(float, min=0.5, max=20.0, unit="logodds", help="|cell value| limit"),
    "free_stop_m": _spec(float, min=0.0, max=1.0, unit="m", help="free space stops this short of a return"),
    "no_return_free_m": _spec(float, min=0.0, max=12.0, unit="m", help="free along no-return beams (0 = off)"),
    "map_margin_cells": _spec(int, min=0, max=100, unit="cells", help="margin around the published map"),
    "range_min_m": _spec(float, min=0.0, max=2.0, unit="m", help="closer returns are invalid"),
    "range_max_m": _spec(float, min=0.5, max=40.0, unit="m", help="farther returns count as no return"),
    "min_valid_points": _spec(int, min=3, max=8192, unit="points", help="fewer valid returns: scan skipped"),
    "ignore_human": _spec(bool, help="drop an angular sector (the person carrying the lidar)"),
    "ignore_human_center_rad": _spec(float, min=-2 * _PI, max=2 * _PI, unit="rad",
                                     help="ignored sector centre, robot frame CCW"),
    "ignore_human_width_rad": _spec(float, min=0.01, max=2 * _PI - 0.01, unit="rad",
                                    help="ignored sector full width"),
    "matcher": _spec(str, choices=MATCHERS, help="fast (multi-resolution + LM) or bruteforce (thesis)"),
    "refine": _spec(str, choices=REFINES, help="Levenberg-Marquardt refinement"),
    "x_var_cells": _spec(int, min=1, max=50, unit="cells", help="bruteforce x step"),
    "y_var_cells": _spec(int, min=1, max=50, unit="cells", help="bruteforce y step"),
    "angle_var_deg": _spec(float, min=1.0, max=45.0, unit="deg", help="bruteforce angle step"),
    "range_x_cells": _spec(int, min=0, max=30, unit="cells", help="bruteforce x window width"),
    "range_y_cells": _spec(int, min=0, max=30, unit="cells", help="bruteforce y window width"),
    "range_angle_deg": _spec(float, min=0.0, max=90.0, unit="deg", help="bruteforce angle window width"),
    "search_linear_m": _spec(float, min=0.0, max=1.0, unit="m", help="fast: +- translation window"),
    "search_angular_rad": _spec(float, min=0.0, max=math.radians(45.0), unit="rad",
                                help="fast: +- rotation window"),
    "search_angle_step_rad": _spec(float, min=math.radians(0.5), max=math.radians(10.0),
                                   unit="rad", help="fast: angular step of the search"),
    "search_levels": _spec(int, min=1, max=6, unit="levels", help="fast: pyramid levels"),
    "search_keep": _spec(int, min=1, max=64, unit="candidates", help="fast: candidates kept per level"),
    "search_voxel_m": _spec(float, min=0.0, max=0.5, unit="m", help="search points voxel size"),
    "refine_voxel_m": _spec(float, min=0.0, max=0.2, unit="m", help="refinement points voxel size"),
    "refine_iterations": _spec(int, min=1, max=100, unit="iterations", help="LM iterations (max)"),
    "likelihood_sigma_m": _spec(float, min=0.005, max=0.5, unit="m", help="likelihood field std"),
    "refine_final_sigma_m": _spec(float, min=0.0, max=0.5, unit="m", help="second LM stage std (0 = off)"),
    "refine_coarse_on_search_points": _spec(bool, help="first LM stage on the search points"),
    "range_noise_std_m": _spec(float, min=0.0, max=0.5, unit="m", help="return noise model, constant part"),
    "range_noise_frac": _spec(float, min=0.0, max=0.2, unit="1", help="return noise model, fraction of range"),
    "likelihood_refresh_m": _spec(float, min=0.0, max=10.0, unit="m", help="rebuild the field after moving"),
    "likelihood_refresh_rad": _spec(float, min=0.0, max=2 * _PI, unit="rad",
                                    help="... or turning"),
    "likelihood_refresh_scans": _spec(int, min=1, max=1000, unit="scans", help="... or after this many scans"),
    "min_score": _spec(float, min=0.0, max=1.0, unit="1", help="below: match rejected"),
    "max_rejects": _spec(int, min=0, max=1000, unit="scans", help="rejects in a row before accepting"),
    "max_correction_m": _spec(float, min=0.01, max=5.0, unit="m", help="refined pose this far off: rejected"),
    "initial_x_m": _spec(float, min=-10000.0, max=10000.0, unit="m", help="initial pose x, map frame"),
    "initial_y_m": _spec(float, min=-10000.0, max=10000.0, unit="m", help="initial pose y, map frame"),
    "initial_theta_rad": _spec(float, min=-2 * _PI, max=2 * _PI, unit="rad", help="initial pose theta"),
    # --- sensor, memory (issue 10) ---------------------------------------------------------
    "max_grid_cells": _spec(int, min=10_000, max=400_000_000, unit="cells",
                            help="the grid may not grow beyond this (about 13 B per cell)"),
    "lidar_x_m": _spec(float, min=-2.0, max=2.0, unit="m", help="lidar position ahead of the robot centre"),
    "lidar_y_m": _spec(float, min=-2.0, max=2.0, unit="m", help="lidar position left of the robot centre"),
    "lidar_yaw_rad": _spec(float, min=-_PI, max=_PI, unit="rad", help="lidar front vs robot +x, CCW"),
    "fov_center_rad": _spec(float, min=-_PI, max=_PI, unit="rad", help="usable field of view: centre"),
    "fov_width_rad": _spec(float, min=0.1, max=2 * _PI, unit="rad", help="usable field of view: width"),
    "refine_kernel": _spec(str, choices=("auto", "numba", "numpy"), help="LM evaluation kernel"),
    "lost_after_rejects": _spec(int, min=1, max=1000, unit="scans", help="rejects in a row: pose status lost"),
    # --- the motion prior and its weight ----------------------------------------------------
    "prior_sigma_xy_m": _spec(float, min=0.001, max=5.0, unit="m", help="prior translation std"),
    "prior_sigma_xy_frac": _spec(float, min=0.0, max=2.0, unit="1", help="... + fraction of the distance moved"),
    "prior_sigma_theta_rad": _spec(float, min=0.0001, max=_PI, unit="rad",
                                   help="prior rotation std"),
    "prior_sigma_theta_frac": _spec(float, min=0.0, max=2.0, unit="1", help="... + fraction of the angle turned"),
    "prior_sigma_theta_per_m_rad": _spec(float, min=0.0, max=1.0, unit="rad/m",
                                         help="... + this per metre moved"),
    "cv_sigma_xy_m": _spec(float, min=0.001, max=5.0, unit="m", help="constant-velocity prior: translation std"),
    "cv_sigma_theta_rad": _spec(float, min=0.0001, max=_PI, unit="rad",
                                help="constant-velocity prior: rotation std"),
    "translation_delta_cost_weight": _spec(float, min=0.0, max=100.0, unit="1",
                                           help="search cost of moving away from the prior (0 = none)"),
    "rotation_delta_cost_weight": _spec(float, min=0.0, max=100.0, unit="1",
                                        help="search cost of turning away from the prior (0 = none)"),
    "refine_prior_weight": _spec(float, min=0.0, max=10.0, unit="1",
                                 help="LM prior translation residual weight per point"),
    "refine_prior_rotation_weight": _spec(float, min=0.0, max=10.0, unit="1",
                                          help="LM prior rotation residual weight per point"),
    "refine_prior_degenerate_weight": _spec(float, min=0.0, max=10.0, unit="1",
                                            help="LM extra prior weight along directions without walls"),
    "refine_prior_degenerate_info": _spec(float, min=0.01, max=1000.0, unit="1",
                                          help="wall information at which that extra weight has halved"),
    "prior_gate_sigma": _spec(float, min=0.5, max=100.0, unit="std", help="corrections beyond need a margin"),
    "prior_override_margin": _spec(float, min=0.0, max=1.0, unit="1",
                                   help="score margin a large correction needs"),
    "search_window_sigma": _spec(float, min=0.0, max=20.0, unit="std", help="search half-width in prior stds"),
    "search_linear_max_m": _spec(float, min=0.0, max=3.0, unit="m", help="... at most"),
    "search_angular_max_rad": _spec(float, min=0.0, max=math.radians(45.0), unit="rad",
                                    help="... and at most"),
    # --- pose graph and loop closure --------------------------------------------------------
    "loop_closure": _spec(bool, help="build the pose graph and close loops (gtsam)"),
    "loop_background": _spec(bool, help="loop search + optimisation in a worker thread"),
    "keyframe_distance_m": _spec(float, min=0.01, max=20.0, unit="m", help="a new key frame after moving"),
    "keyframe_angle_rad": _spec(float, min=0.001, max=_PI, unit="rad", help="... or turning"),
    "loop_min_travel_m": _spec(float, min=0.0, max=10000.0, unit="m", help="candidates this far back the path"),
    "loop_search_radius_m": _spec(float, min=0.0, max=20.0, unit="m", help="loop search radius, base"),
    "loop_search_growth": _spec(float, min=0.0, max=1.0, unit="1", help="... + fraction of the path since"),
    "loop_search_max_m": _spec(float, min=0.0, max=50.0, unit="m", help="... capped"),
    "loop_candidate_distance_m": _spec(float, min=0.0, max=100.0, unit="m",
                                       help="loop candidates up to this far away too (0 = the search radius)"),
    "loop_search_angular_rad": _spec(float, min=0.0, max=_PI, unit="rad",
                                     help="loop search +- rotation"),
    "loop_matcher": _spec(str, choices=("bnb", "correlative"), help="loop search matcher"),
    "loop_ambiguity_ratio": _spec(float, min=0.0, max=1.0, unit="1", help="refuse ambiguous closures"),
    "loop_min_score": _spec(float, min=0.0, max=1.0, unit="1",
                            help="closure candidate minimum score on the submap's observed cells"),
    "loop_min_overlap": _spec(float, min=0.0, max=1.0, unit="1",
                              help="closure candidate: share of its points on the submap's observed cells"),
    "loop_max_far_side": _spec(float, min=0.0, max=1.0, unit="1",
                               help="closure candidate: most of those on surfaces seen only from the far side (1 = off)"),
    "loop_chi2_gate": _spec(float, min=0.0, max=10000.0, unit="chi2", help="closure vs chain uncertainty"),
    "loop_submap_keyframes": _spec(int, min=1, max=1000, unit="key frames", help="either side in a submap"),
    "loop_every_keyframes": _spec(int, min=1, max=1000, unit="key frames", help="search from every n-th"),
    "loop_max_candidates": _spec(int, min=1, max=100, unit="submaps", help="candidates tried per search"),
    "edge_sigma_xy_m": _spec(float, min=0.0001, max=5.0, unit="m", help="odometry edge translation std"),
    "edge_sigma_xy_frac": _spec(float, min=0.0, max=2.0, unit="1", help="... + fraction of its length"),
    "edge_sigma_theta_rad": _spec(float, min=0.00001, max=_PI, unit="rad",
                                  help="odometry edge rotation std"),
    "loop_sigma_xy_m": _spec(float, min=0.0001, max=5.0, unit="m", help="loop edge translation std"),
    "loop_sigma_theta_rad": _spec(float, min=0.00001, max=_PI, unit="rad",
                                  help="loop edge rotation std"),
    "match_sigma_m": _spec(float, min=0.0001, max=5.0, unit="m", help="match std along wall normals"),
    "match_sigma_rad": _spec(float, min=0.00001, max=_PI, unit="rad", help="match rotation std"),
    "match_points_ref": _spec(float, min=1.0, max=10000.0, unit="points", help="points per independent normal"),
    "loop_robust_kernel": _spec(str, choices=ROBUST_KERNELS, help="loop edges' robust kernel"),
}
FIELDS: dict[str, Param] = {name: spec.with_default(getattr(_DEFAULTS, name)) for name, spec in _SPECS.items()}
"""The specs with SlamOptions' own defaults (declared once, there)."""


OPTIONS: dict[str, Param] = {
    **{name: FIELDS[name] for name in (
        "resolution_m", "matcher", "refine", "x_var_cells", "y_var_cells", "angle_var_deg", "range_x_cells",
        "range_y_cells", "range_angle_deg", "search_linear_m", "grid_update", "w", "no_return_free_m",
        "range_min_m", "range_max_m")},
    "search_angular_deg": _deg(FIELDS["search_angular_rad"]),
    "ignore_human_center_deg": _deg(FIELDS["ignore_human_center_rad"]),
    "ignore_human_width_deg": _deg(FIELDS["ignore_human_width_rad"]),
    "map_size_m": FIELDS["initial_size_m"],
    "map_rate_hz": Param(2.0, float, min=0.01, max=2.0, unit="Hz", help="map publishing rate"),
    "motion_prior": Param("none", str, choices=("none", "cmd_vel"), help="prior for the match"),
    "lidar_yaw_rad": FIELDS["lidar_yaw_rad"],
    "lidar_x_m": FIELDS["lidar_x_m"],
    "lidar_y_m": FIELDS["lidar_y_m"],
    "fov_center_deg": _deg(FIELDS["fov_center_rad"]),
    "fov_width_deg": _deg(FIELDS["fov_width_rad"]),
    "max_grid_cells": FIELDS["max_grid_cells"],
    "autosave_s": Param(3.0, float, min=0.0, max=86400.0, unit="s", help="autosave period while mapping (0 = off)"),
    # slam --replay (services/logs/replay.py)
    "replay_prior": Param("auto", str, choices=("auto", "none", "odom", "cmd_vel"), help="--replay motion prior"),
    "replay_max_scans": Param(0, int, min=0, max=10_000_000, unit="scans", help="--replay: only the first N (0 = all)"),
}


def field_param(name: str, value) -> Param:
    """The spec of SlamOptions field ``name`` with default ``value``; a field not (yet) declared
    here gets a type-only spec (tests/unit/test_param_ranges.py lists such fields)."""
    spec = FIELDS.get(name)
    if spec is not None:
        return spec.with_default(value)
    kind = bool if isinstance(value, bool) else int if isinstance(value, int) else float \
        if isinstance(value, float) else str
    return Param(value, kind, help=f"SlamOptions.{name}")
