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

    # --- scan filtering ------------------------------------------------------------------
    range_min_m: float = 0.15             # returns closer than this are invalid [m]
    range_max_m: float = 8.0              # returns farther than this count as no return [m]
    min_valid_points: int = 20            # fewer valid returns: the scan is skipped
    ignore_human: bool = False            # drop the sector below (thesis "ignore human")
    ignore_human_center_rad: float = math.pi  # sector centre, robot frame CCW [rad] (pi = behind)
    ignore_human_width_rad: float = math.radians(60.0)  # full sector width [rad]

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
