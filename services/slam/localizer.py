"""Localization on a fixed map, global relocalization, and the tracking state (pure, no zenoh).

:class:`Localizer` wraps one :class:`services.slam.slam.Slam` and decides, per scan, whether the
pose is known:

- ``tracking``: the Slam matches the scan as usual (fast correlative search + Levenberg-Marquardt
  around the prediction). In ``localizing`` mode the Slam is frozen (``Slam.frozen``: no map
  growth, no integration); a scan whose refined score is below ``track_min_score`` is a miss,
  and ``lost_after`` misses in a row mean the robot is lost (kidnapped, or the map is wrong);
- ``relocalizing`` / ``lost``: no valid pose. Every scan runs a search on the whole known map with
  the exact branch-and-bound matcher (:mod:`services.slam.branch_bound`; first around a hint -
  ``{ns}/initialpose`` or the autosave's pose - when there is one). ``relocalizing`` until the
  first search fails, ``lost`` after. Consumers must treat anything but ``tracking`` as "no pose".

A fix is accepted only when it passes verification (so a wrong fix is not accepted):
1. the branch-and-bound score (mean likelihood of the thinned scan, sigma ``sigma_m``) is at
   least ``global_min_score``;
2. ambiguity: the best pose *elsewhere* (a second exact search excluding a disc of
   ``ambiguity_radius_m`` around the first) scores below ``ambiguity_ratio`` x the best;
3. the Slam's own match + refinement from that pose scores at least ``verify_min_score`` and does
   not move it by more than ``verify_max_shift_m``.

When one view fits several places (a symmetric building, look-alike corridors), the search does
not guess: the candidates that agree well enough become *hypotheses*, tracked as the robot moves
(multi-hypothesis global localization, as AMCL's particle clusters do with motion):

- the motion between scans comes from scan-to-scan matching on a small scratch map of its own (or
  the odometry prior); after a gap (scans missed during a long search) an exact branch-and-bound
  search over the motion possible in that time (``max_speed_m_s``, ``max_turn_rad_s``);
- one scan per ``hyp_period_s``: each hypothesis is moved by that motion, matched to the map in a
  small window (the Slam's matcher) and the scan ray-cast there; the share of its valid beams
  that contradict mapped space is added up (``Hypothesis.disagreement``, ~0 at the right place on
  an exact map; beams into unknown space count neither way); ``hyp_kill_after`` contradicted
  scans in a row (agreement < ``hyp_min_agreement``, beams through walls, a low refined score
  where the map knows the place) drop it, and so does falling ``hyp_drop_margin`` behind the best;
  the best is judged at its worst case (its beams into unknown space added as disagreeing at
  ``unmapped_weight``), the others at their best (without them): a look-alike judged on few mapped
  beams neither beats nor drops a place judged on many;
- a fix: the robot moved at least ``hyp_min_travel_m`` since the search (a 360 deg lidar turning
  on the spot sees nothing new), the best hypothesis passes the single-view checks over its
  scans, every other one disagrees at least ``hyp_margin`` scans' worth and ``hyp_margin_ratio``
  times as much as the best's worst case, and - in case the right place was never
  among the candidates - the best places elsewhere in the search window for the path's key scans
  together (branch and bound on a field where unknown space is neutral, ``elsewhere_searches``)
  all agree at least ``path_margin`` less along the path and contradict more mapped space (each,
  and the fix, also checked with ``replay_scans`` older key scans of the path, chained back from
  it: a place that fits only the last metres is contradicted by the scans from before; a lone fix with
  less than ``path_min_counted`` of its beams on mapped space needs that much for its own older key
  scans: the truth may be a place the map barely saw, never a candidate, that looks like it), and would
  trail the fix by the hypotheses' margin had they been tracked since the search; one that does
  not becomes a hypothesis too, and nothing is accepted yet.
A robot that stands still, or a perfect look-alike, stays refused ("ambiguous") however long.

In ``mapping`` mode the Localizer only matters after a resume (``--load``, autosave) or an
initial pose: the first scan must be placed on the existing map before mapping continues.
If no fix comes within ``give_up_scans`` scans, ``mapping`` mode starts a new map at the hint
(the old one is kept on disk), because a SLAM that never maps is worse than a fresh map.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from schemas import Pose

from .branch_bound import BranchAndBoundMatcher
from .likelihood import build_likelihood
from .slam import Slam, SlamInputError, compose, relative, voxel_filter, wrap

MODES = ("mapping", "localizing")


@dataclass(frozen=True)
class LocalizerOptions:
    """Options of :class:`Localizer` (frames: map; units in the names)."""

    sigma_m: float = 0.05               # likelihood field of the global search [m]
    depth: int = 7                      # branch-and-bound precomputation grids (top block 2^(depth-1) cells)
    voxel_m: float = 0.10               # scan thinned to voxel centroids for the search [m]
    global_min_score: float = 0.3       # branch-and-bound score needed for a candidate (0..1)
    ambiguity_ratio: float = 0.85       # candidates elsewhere scoring >= ratio x best are compared too
    ambiguity_radius_m: float = 1.0     # "elsewhere": farther than this from every candidate [m]
    max_candidates: int = 8             # distinct candidates compared at most
    min_agreement: float = 0.9          # share of beams agreeing with the map at the fix (ray casting)
    max_see_through: float = 0.05       # share of beams seeing past a mapped obstacle at the fix (ray casting)
    beam_occupied_logodds: float = 1.5  # ray casting: a cell stops a ray above this log-odds (~2 net hits)
    wall_slack_m: float = 0.15          # ray casting: a return inside the wall it entered, up to this deep across
    #                                     its surface, agrees (a SLAM map's walls lie a cell or two inwards), and
    #                                     so does one short of it on faint occupied evidence (> 0) [m]; 0: strict
    agreement_margin: float = 0.15      # the fix must agree by this much more than any other candidate
    max_next_agreement: float = 0.75    # ... and no other candidate may agree more than this
    close_next_agreement: float = 0.6   # when another candidate agrees at least this much, the fix
    close_min_agreement: float = 0.95   # ... needs this agreement
    degenerate_shift_m: float = 0.15    # a fix whose score barely changes when shifted this far in x or y
    degenerate_ratio: float = 0.97      # (>= ratio x its score) is under-constrained (a corridor): refused
    hint_window_m: float = 1.0          # search around a hint first: +- translation [m]
    hint_window_rad: float = math.pi    # ... and +- rotation [rad]
    hint_scans: int = 3                 # scans a hint is tried before the search goes global
    verify_min_score: float = 0.3       # refined score (Slam's field, all points) needed to accept a fix (0..1)
    min_counted: float = 0.5            # share of the beams that must meet mapped space at a fix (ray casting)
    verify_max_shift_m: float = 0.3     # refinement may move the fix at most this far [m]
    track_min_score: float = 0.35       # localizing: a tracked scan below this is a miss (0..1)
    lost_after: int = 3                 # misses in a row -> lost, global search
    give_up_scans: int = 30             # mapping: scans without a fix before starting a new map
    history_scans: int = 8              # while lost, key scans of the path (placed by scan-to-scan tracking) are
    #                                     matched together: a robot that moves disambiguates look-alike places
    keyscan_m: float = 0.3              # ... one key scan per this much motion [m]
    keyscan_rad: float = 0.35           # ... or this much rotation [rad]
    hyp_seed_agreement: float = 0.7     # an ambiguous search's candidates agreeing this much are tracked
    max_hypotheses: int = 12            # hypotheses tracked at most
    hyp_min_agreement: float = 0.75     # a tracked scan agreeing less is a miss for that hypothesis
    hyp_max_see_through: float = 0.1    # ... and one with more beams seeing through walls
    hyp_margin: float = 1.0             # a tracked fix: every other hypothesis disagrees more by this many
    #                                     scans' worth of beams (summed shares of disagreeing beams)
    hyp_margin_ratio: float = 2.0       # ... and at least this many times as much as the fix
    unmapped_weight: float = 0.05       # ... the fix's disagreement taken at its worst case there: plus this share of
    #                                     its beams into unknown space (no evidence either way, so they may be wrong:
    #                                     a look-alike judged on few mapped beams must not beat a place judged on
    #                                     many; the others' best case, without them); 0: unknown space is neutral
    hyp_min_travel_m: float = 1.0       # a tracked fix needs the robot to have moved this far since the search [m]
    hyp_drop_margin: float = 2.0        # a hypothesis disagreeing this many scans' worth more than the best is dropped
    hyp_kill_after: int = 2             # misses in a row drop a hypothesis
    hyp_beams: int = 180                # beams ray-cast per hypothesis and tracked scan
    hyp_window_m: float = 0.1           # hypothesis tracking: +- translation window of the match [m]
    hyp_window_rad: float = math.radians(6.0)  # ... and rotation [rad]
    hyp_merge_m: float = 0.25           # hypotheses closer than this (and hyp_merge_rad) are one [m]
    hyp_merge_rad: float = 0.2          # [rad]
    elsewhere_searches: int = 5         # before a tracked fix: places elsewhere compared (the best first) ...
    replay_scans: int = 8               # ... each also checked with this many older key scans of the path since the
    #                                     robot was lost (spread along it, chained back from the place; 0: none)
    path_scans: int = 64                # key scans of the path kept for that (the newest)
    path_margin: float = 0.02           # ... each must agree this much less than the fix over the path's key scans
    path_min_counted: float = 0.75      # a lone fix (no other hypothesis) with less than this share of its beams on
    #                                     mapped space (its scans since the search) needs it for its older key scans,
    #                                     chained back from it: a look-alike of a place the map barely saw (the
    #                                     truth, never a candidate) is judged on few mapped beams, and the path that
    #                                     led to it runs through unmapped space too (a fix 74 % mapped: turned 90 deg)
    elsewhere_ratio: float = 0.6        # ... places scoring >= this x the fix (unknown space neutral) are compared
    unknown_likelihood: float = 0.5     # ... the score of a point in unknown space there (0..1)
    rival_min_counted: float = 0.08     # ... one contradicting no more than the fix is a rival if this share is mapped
    rival_contradiction_margin: float = 0.05  # ... "no more": up to this share of the valid beams more
    hyp_period_s: float = 0.6           # hypotheses are tracked with one scan per this period [s]
    odometry_gap_s: float = 0.9         # scans further apart than this (missed during a long search) ...
    max_speed_m_s: float = 0.5          # ... are matched scan-to-scan within the motion possible at this speed
    max_turn_rad_s: float = 1.0         # ... and turn rate

    def __post_init__(self) -> None:
        for name in ("sigma_m", "voxel_m", "ambiguity_radius_m", "hint_window_m", "verify_max_shift_m", "keyscan_m",
                     "keyscan_rad", "hyp_merge_m", "hyp_window_m", "hyp_window_rad", "hyp_merge_rad", "odometry_gap_s",
                     "hyp_period_s", "max_speed_m_s", "max_turn_rad_s", "hyp_margin", "hyp_drop_margin",
                     "hyp_margin_ratio", "hyp_min_travel_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"localizer option {name}={v!r}: must be > 0")
        for name in ("global_min_score", "ambiguity_ratio", "verify_min_score", "track_min_score", "min_agreement",
                     "agreement_margin", "min_counted", "max_see_through", "max_next_agreement",
                     "close_next_agreement", "close_min_agreement", "hyp_seed_agreement", "hyp_min_agreement",
                     "path_margin", "elsewhere_ratio", "unknown_likelihood", "rival_min_counted",
                     "rival_contradiction_margin", "unmapped_weight", "path_min_counted",
                     "hyp_max_see_through"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"localizer option {name}={v!r}: must be in [0, 1]")
        if not 0 <= self.hint_window_rad <= math.pi:
            raise ValueError(f"localizer option hint_window_rad={self.hint_window_rad!r}: must be in [0, pi]")
        for name in ("depth", "hint_scans", "lost_after", "give_up_scans", "max_candidates", "history_scans",
                     "max_hypotheses", "hyp_kill_after", "hyp_beams", "elsewhere_searches", "path_scans"):
            if getattr(self, name) < 1:
                raise ValueError(f"localizer option {name}={getattr(self, name)!r}: must be >= 1")
        if self.replay_scans < 0:
            raise ValueError(f"localizer option replay_scans={self.replay_scans!r}: must be >= 0")
        if not (math.isfinite(self.wall_slack_m) and self.wall_slack_m >= 0):
            raise ValueError(f"localizer option wall_slack_m={self.wall_slack_m!r}: must be >= 0")


class BeamModel:
    """Ray casting on the fixed map: the share of a scan's beams whose measured range agrees with
    the range expected at a pose (the free-space evidence the endpoint likelihood ignores: a
    wrong pose whose points happen to land on walls still sees through walls somewhere).

    occupied / known: bool[H, W], row 0 = lowest y; cell (0, 0)'s corner at (origin_x, origin_y).
    """

    def __init__(self, occupied: np.ndarray, known: np.ndarray, resolution_m: float, origin_x_m: float,
                 origin_y_m: float, range_max_m: float = 8.0, hit_x: np.ndarray | None = None,
                 hit_y: np.ndarray | None = None, wall_slack_m: float = 0.0, clear: np.ndarray | None = None) -> None:
        # codes: 0 free, 1 occupied, 2 unknown; outside the map = unknown
        code = np.where(occupied, 1, np.where(known, 0, 2)).astype(np.uint8)
        self.code = np.pad(code, 1, constant_values=2)
        # cells seen free (not merely not occupied enough to stop a ray): a wall ends there
        self.clear = (np.pad(np.asarray(clear, bool) & np.asarray(known, bool), 1, constant_values=False)
                      if clear is not None else self.code == 0)
        # known cells neither seen free nor occupied enough to stop a ray (faint occupied evidence)
        self.weak = ((self.code == 0) & ~self.clear) if clear is not None else np.zeros_like(self.clear)
        # where in its cell the wall surface is (mean return position, 0..1 cells; centre without)
        self.hit_x = np.pad(np.asarray(hit_x, np.float32), 1, constant_values=0.5) if hit_x is not None else None
        self.hit_y = np.pad(np.asarray(hit_y, np.float32), 1, constant_values=0.5) if hit_y is not None else None
        self.res = float(resolution_m)
        self.ox = float(origin_x_m) - self.res
        self.oy = float(origin_y_m) - self.res
        self.range_max_m = float(range_max_m)
        self.last_valid = 0
        self.max_unknown_m = 0.2   # unknown space a short return may follow before it is not evidence [m]
        self.wall_slack_m = wall_slack_m
        self.last_through = 0.0

    def _march(self, angles_map_rad: np.ndarray, x: float, y: float):
        """Cell codes along each beam (B, S) at sample distances s (S,) [m], and the cells (r, c)."""
        step = self.res * 0.5
        s = np.arange(1, int(self.range_max_m / step) + 2) * step          # (S,)
        cx = np.cos(angles_map_rad)[:, None] * s[None, :] + (x - self.ox)
        cy = np.sin(angles_map_rad)[:, None] * s[None, :] + (y - self.oy)
        h, w = self.code.shape
        c = np.clip((cx / self.res).astype(np.int64), 0, w - 1)
        r = np.clip((cy / self.res).astype(np.int64), 0, h - 1)
        self._cells = (r, c)
        return self.code[r, c], s, step

    def _surface_range(self, first: np.ndarray, angles_map_rad: np.ndarray, x: float, y: float,
                       fallback: np.ndarray) -> np.ndarray:
        """Range along each beam to the hit cell's wall surface (its mean return position projected
        on the beam), not to where the ray entered the cell [m]."""
        if self.hit_x is None:
            return fallback
        r, c = self._cells
        k = np.arange(len(first))
        rr, cc = r[k, first], c[k, first]
        px = self.ox + (cc + self.hit_x[rr, cc]) * self.res - x
        py = self.oy + (rr + self.hit_y[rr, cc]) * self.res - y
        return px * np.cos(angles_map_rad) + py * np.sin(angles_map_rad)

    def expected(self, angles_map_rad: np.ndarray, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """(range [m] to the first occupied cell along each beam, True where no wall lies within
        range_max_m)."""
        code, s, _step = self._march(angles_map_rad, x, y)
        occ = code == 1
        hit = occ.any(axis=1)
        first = np.where(hit, occ.argmax(axis=1), len(s) - 1)
        return s[first], ~hit

    def agreement(self, angles_rad: np.ndarray, ranges_m: np.ndarray, pose: tuple[float, float, float],
                  max_beams: int = 360) -> tuple[float, float]:
        """(share of the counted returns whose range matches the expected one within 0.05 m + 2 %,
        share of the valid returns counted). Robot-frame angles [rad].

        A beam counts when a mapped wall lies along it within range, except when it returned
        short of that wall after crossing unknown space (something the map never saw may be
        there). A return past a mapped wall (see-through) always counts, against the pose; its
        share is :meth:`see_through`. With ``wall_slack_m`` > 0 (the Localizer's default: a SLAM
        map's walls lie a cell or two inwards, some edges are seen only faintly) a return inside
        the wall the ray entered (no cell seen free between, <= ``wall_slack_m`` deep across the
        surface) and a return short of it on cells with faint occupied evidence agree."""
        valid = np.isfinite(ranges_m) & (ranges_m > 0) & (ranges_m < self.range_max_m) & np.isfinite(angles_rad)
        a, r = angles_rad[valid], ranges_m[valid]
        order = np.argsort(a)
        a, r = a[order], r[order]
        # incidence: a beam grazing a wall meets it far from where the map's cell edge is along the
        # beam, so the range tolerance grows with 1 / sin(angle between beam and surface), the
        # surface direction taken from the neighbouring returns
        px, py = r * np.cos(a), r * np.sin(a)
        if len(a) >= 3:
            cx = np.roll(px, -1) - np.roll(px, 1)
            cy = np.roll(py, -1) - np.roll(py, 1)
            chord = np.hypot(cx, cy)
            sin_raw = np.abs(np.cos(a) * cy - np.sin(a) * cx) / np.maximum(chord, 1e-9)
            sin_inc = np.where(chord > 0.5, 1.0, sin_raw)        # a depth jump: no surface there
        else:
            sin_raw = sin_inc = np.ones(len(a))
        if len(a) > max_beams:
            k = np.linspace(0, len(a) - 1, max_beams).astype(np.int64)
            a, r, sin_inc, sin_raw = a[k], r[k], sin_inc[k], sin_raw[k]
        self.last_through = 0.0
        self.last_valid = len(a)
        if len(a) == 0:
            return 0.0, 0.0
        code, s, step = self._march(a + pose[2], pose[0], pose[1])
        occ = code == 1
        hit = occ.any(axis=1)
        first = np.where(hit, occ.argmax(axis=1), len(s) - 1)
        exp = self._surface_range(first, a + pose[2], pose[0], pose[1], s[first])
        tol = (0.05 + 0.02 * r) / np.maximum(sin_inc, 0.25)
        good = hit & (np.abs(r - exp) <= tol)
        past = hit & (r > exp + tol)
        if self.wall_slack_m > 0 and past.any():
            # a return inside the wall the ray entered (no cell seen free from its first occupied
            # cell to the return) and at most wall_slack_m deep into it across the surface: the
            # surface is there, mapped a cell or two inwards (a SLAM map's walls, thickened by
            # grazing returns); grazing beams cross such a wall over a long range. Only a return
            # past the wall (free space between) sees through it.
            k = np.nonzero(past)[0]
            kr = np.clip((r[k] / step).astype(np.int64) - 1, 0, len(s) - 1)
            cols = np.arange(len(s))[None, :]
            inside = (cols >= first[k, None]) & (cols <= kr[:, None])
            rr, cc = self._cells
            solid = ~(inside & self.clear[rr[k], cc[k]]).any(axis=1)
            deep = (r[k] - exp[k]) * np.maximum(sin_raw[k], 0.1) <= self.wall_slack_m
            wall = np.zeros(len(a), bool)
            wall[k] = solid & deep
            good = good | wall
            past = past & ~wall
        through = past
        short = hit & (r < exp - tol)
        if self.wall_slack_m > 0 and short.any() and self.weak.any():
            # a return short of the wall the ray stops at, where the map holds some occupied evidence
            # too little to stop a ray (a SLAM map's weakly seen edge): that surface is mapped, only
            # faintly - no contradiction (a cell around the return, within the range tolerance)
            k = np.nonzero(short)[0]
            rr, cc = self._cells
            span = np.arange(-2, 3)[None, :]
            js = np.clip((r[k] / step).astype(np.int64)[:, None] - 1 + span, 0, len(s) - 1)
            kk = k[:, None]
            faint = (self.weak[rr[kk, js], cc[kk, js]] | (code[kk, js] == 1)).any(axis=1)
            ok = np.zeros(len(a), bool)
            ok[k] = faint
            good = good | ok
            short = short & ~ok
        unk = np.cumsum(code == 2, axis=1)
        km = np.clip((r / step).astype(np.int64) - 1, 0, len(s) - 1)
        unknown_before_return = unk[np.arange(len(km)), km] * step > self.max_unknown_m
        counted = good | through | (short & ~unknown_before_return)
        n = int(counted.sum())
        self.last_through = float(through.sum()) / n if n else 0.0
        return (float(good.sum()) / n if n else 0.0), n / len(a)

    def see_through(self) -> float:
        """Share of the counted beams of the last ``agreement`` call that saw past a mapped obstacle."""
        return self.last_through


@dataclass(frozen=True)
class _Start:
    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class Fix:
    """An accepted relocalization: pose [m, m, rad, map frame], scores, time spent [s CPU]."""

    x: float
    y: float
    theta: float
    score: float            # branch-and-bound score
    refined_score: float    # Slam's refined score
    agreement: float        # share of beams whose range agrees with the map (ray casting)
    next_agreement: float   # the same for the runner-up candidate (0 = none)
    candidates: int         # distinct candidates (or hypotheses) compared
    cpu_s: float            # CPU of the scan that gave the fix [s]
    evaluated: int
    tracked: int = 0        # scans the hypotheses were tracked before the fix (0: one view sufficed)
    see_through: float = 0.0     # share of the counted beams seeing past mapped obstacles (over its scans)
    counted_share: float = 0.0   # share of the valid beams meeting mapped space (over its scans)


@dataclass
class Hypothesis:
    """A pose the robot may be at while relocalizing [m, m, rad, map frame], with the ray-casting
    beam counts summed over the scans it was checked with (the search's, then each tracked one)."""

    x: float
    y: float
    theta: float
    score: float = 0.0          # last refined score (Slam's field)
    bnb_score: float = 0.0      # branch-and-bound score at the search
    good: float = 0.0           # beams agreeing with the map
    counted: float = 0.0        # beams meeting mapped space
    total: float = 0.0          # valid beams
    through: float = 0.0        # beams seeing past a mapped obstacle
    scans: int = 0              # scans tracked since the search
    misses: int = 0             # tracked scans in a row that disagreed
    disagreement: float = 0.0   # sum over the scans (the search's, then each tracked one) of the share of
    #                             valid beams that contradict mapped space (counted and disagreeing): ~0 at
    #                             the right place on an exact map; beams into unknown space are no evidence
    #                             either way, so a place the map barely saw is not behind for it (per counted
    #                             beam it was, and a well-mapped look-alike won against the truth there)
    unmapped: float = 0.0       # the same sum of the share of valid beams into unknown space (not counted): what
    #                             the map cannot check there, so not ahead for it either (Localizer._worst)

    @property
    def agreement(self) -> float:
        return self.good / self.counted if self.counted else 0.0

    @property
    def counted_share(self) -> float:
        return self.counted / self.total if self.total else 0.0

    @property
    def see_through(self) -> float:
        return self.through / self.counted if self.counted else 0.0


class Localizer:
    """Tracking state around one Slam. ``update`` replaces ``Slam.update`` for the service."""

    def __init__(self, slam: Slam, mode: str = "mapping", options: LocalizerOptions | None = None, *,
                 need_fix: bool = False, hint: tuple[float, float, float] | None = None,
                 hint_scans: int | None = None, hint_window_m: float | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.slam = slam
        self.mode = mode
        self.options = options or LocalizerOptions()
        slam.frozen = mode == "localizing"
        self.state = "relocalizing" if need_fix else "tracking"
        self.hint = hint
        self._hint_left = (self.options.hint_scans if hint_scans is None else hint_scans) if hint is not None else 0
        self._hint_window_m = self.options.hint_window_m if hint_window_m is None else float(hint_window_m)
        self.misses = 0
        self.attempts = 0               # relocalization searches since the last fix
        self.fixes = 0
        self.last_fix: Fix | None = None
        self.message = "waiting for the first scan" if need_fix else ""
        self._matcher: BranchAndBoundMatcher | None = None
        self._matcher_key = None
        self._open: BranchAndBoundMatcher | None = None
        self._open_key = None
        self._beam: BeamModel | None = None
        self._field = None                   # likelihood field of the whole map (field())
        self._field_key = None
        self._beam_key = None
        self._scratch: Slam | None = None    # while lost: a small map of its own, to place the recent scans
        self._history: list = []             # (angles, ranges, points, scratch pose) of the key scans
        self._path: list = []                # the same, the last path_scans key scans since the robot was lost
        self._scratch_pose = None            # the last scan's pose on the scratch map
        self._hyps: list[Hypothesis] = []    # while lost: the places the robot may be, tracked as it moves
        self._hyp_window = None              # the search window they came from
        self.seeds: list[Hypothesis] = []    # the last search's candidates worth tracking
        self._travel = 0.0                   # distance moved since the search that seeded the hypotheses [m]
        self._hyp_stamp = -math.inf          # stamp of the last scan the hypotheses were tracked with
        self._track_options = None           # (Slam options, their small-window copy for hypotheses)
        self.gave_up = False

    # --- inputs -------------------------------------------------------------------------------
    def set_pose(self, x: float, y: float, theta: float) -> None:
        """A pose by hand (initialpose): verified around it on the next scans, then tracked."""
        for v in (x, y, theta):
            if not math.isfinite(v):
                raise ValueError("initial pose must be finite")
        if self.mode == "mapping" and self.slam.scans == 0:
            # nothing mapped yet: the pose simply is the start of the map
            self.slam.pose = (float(x), float(y), wrap(float(theta)))
            self.state = "tracking"
            self.message = "initial pose set"
            return
        self.hint = (float(x), float(y), wrap(float(theta)))
        self._hint_left = self.options.hint_scans
        self._hint_window_m = self.options.hint_window_m
        self.state = "relocalizing"
        self.attempts = 0
        self._forget_history()
        self.message = f"verifying the initial pose ({x:.2f}, {y:.2f}, {theta:.2f})"

    def update(self, angles_rad: np.ndarray, ranges_m: np.ndarray, stamp: float,
               motion_prior: tuple[float, float, float] | None = None,
               prior_sigma: tuple[float, float] | None = None) -> Pose:
        """One scan -> Pose (map frame) with ``status`` matched / rejected / lost.
        Raises SlamInputError (nothing changed) for an unusable scan."""
        if self.state == "tracking":
            return self._track(angles_rad, ranges_m, stamp, motion_prior, prior_sigma)
        return self._relocalize_scan(angles_rad, ranges_m, stamp, motion_prior)

    # --- tracking -------------------------------------------------------------------------------
    def _track(self, angles_rad, ranges_m, stamp, motion_prior, prior_sigma=None) -> Pose:
        pose = self.slam.update(angles_rad, ranges_m, stamp, motion_prior, prior_sigma)
        if self.mode != "localizing":
            if not getattr(self.slam, "last_accepted", True) and pose.status == "matched":
                pose.status = "rejected"
            return pose
        if pose.score >= self.options.track_min_score and getattr(self.slam, "last_accepted", True):
            self.misses = 0
            return pose
        self.misses += 1
        pose.status = "rejected"
        if self.misses >= self.options.lost_after:
            self.state = "lost"
            self.attempts = 0
            self.hint = None
            self._hint_left = 0
            self._forget_history()
            self.message = (f"lost: {self.misses} scans in a row scored below {self.options.track_min_score:g} "
                            f"(last {pose.score:.2f}); searching the whole map")
            pose.status = "lost"
        return pose

    # --- relocalization ---------------------------------------------------------------------------
    def matcher(self) -> BranchAndBoundMatcher | None:
        """The branch-and-bound matcher of the Slam's known map (rebuilt when the map changed)."""
        g = self.slam.grid
        key = (id(g), g.generation, g.updates)
        if self._matcher is not None and key == self._matcher_key:
            return self._matcher
        bbox = g.known_bbox()
        if bbox is None:
            return None
        r0, r1, c0, c1 = bbox
        prob = g.probability(r0, r1, c0, c1)
        prob[g.known[r0:r1, c0:c1] == 0] = np.nan
        threshold = 0.5 + 1e-6
        self._matcher = BranchAndBoundMatcher.from_probability(
            prob, g.resolution, g.origin_x + c0 * g.resolution, g.origin_y + r0 * g.resolution,
            occupied_threshold=threshold, sigma_m=self.options.sigma_m, depth=self.options.depth)
        self._matcher_key = key
        return self._matcher

    def open_matcher(self) -> BranchAndBoundMatcher | None:
        """Branch and bound on a field where unknown space scores ``unknown_likelihood``: a place the
        map saw only partly (a corner a SLAM tour never visited) still scores for the points that
        fall where the map knows nothing - the completeness check of a tracked fix uses it."""
        g = self.slam.grid
        key = (id(g), g.generation, g.updates)
        if self._open is not None and key == self._open_key:
            return self._open
        m = self.matcher()
        if m is None:
            return None
        bbox = g.known_bbox()
        r0, r1, c0, c1 = bbox
        known = g.known[r0:r1, c0:c1] > 0
        lik = m.quantized.astype(np.float32) / 255.0
        lik = np.where(known, lik, np.maximum(lik, self.options.unknown_likelihood))
        self._open = BranchAndBoundMatcher(lik, m.resolution_m, m.origin_x_m, m.origin_y_m, depth=self.options.depth)
        self._open_key = key
        return self._open

    def field(self):
        """The Slam's likelihood field over the whole known map plus the lidar's range (built once
        per map version): the candidates' and hypotheses' matches all read it, where each used to
        build a field of its own around it (~7 ms each, the same values: a cell's field depends
        only on the walls within 3 sigma)."""
        s = self.slam
        g = s.grid
        key = (id(g), g.generation, g.updates)
        if self._field is not None and key == self._field_key:
            return self._field
        bbox = g.known_bbox()
        r0, r1, c0, c1 = bbox if bbox is not None else (0, 1, 0, 1)
        res = g.resolution
        m = s.options.range_max_m + 1.0 + s.options.search_linear_m
        self._field = build_likelihood(g, g.origin_x + c0 * res - m, g.origin_y + r0 * res - m,
                                       g.origin_x + c1 * res + m, g.origin_y + r1 * res + m,
                                       s.options.likelihood_sigma_m)
        self._field_key = key
        return self._field

    def beam_model(self) -> BeamModel:
        """Ray caster of the Slam's map (rebuilt when the map changed)."""
        g = self.slam.grid
        key = (id(g), g.generation, g.updates)
        if self._beam is None or self._beam_key != key:
            # only cells seen occupied repeatedly stop a ray: a SLAM map's stray single hits (grazing
            # beams, noise at long range) would otherwise "block" beams the lidar really saw pass
            thr = self.options.beam_occupied_logodds if g.mode == "logodds" else 0.5 + self.options.beam_occupied_logodds / 10
            occ = g.value > thr
            self._beam = BeamModel(occ, g.known > 0, g.resolution, g.origin_x, g.origin_y,
                                   self.slam.options.range_max_m, hit_x=g.hit_x, hit_y=g.hit_y,
                                   wall_slack_m=self.options.wall_slack_m,
                                   clear=g.value < (0.0 if g.mode == "logodds" else 0.5))
            self._beam_key = key
        return self._beam

    def _cloud(self, scans) -> np.ndarray:
        """The scans' points (each thinned, placed by its pose relative to the current robot frame)
        in the current robot frame, thinned together."""
        o = self.options
        clouds = []
        for _a, _r, p, (dx, dy, dt) in scans:
            q = voxel_filter(p, o.voxel_m)
            c, sn = math.cos(dt), math.sin(dt)
            clouds.append(np.column_stack([c * q[:, 0] - sn * q[:, 1] + dx, sn * q[:, 0] + c * q[:, 1] + dy]))
        return voxel_filter(np.vstack(clouds), o.voxel_m) if len(clouds) > 1 else clouds[0]

    def _ray_cast(self, pose, scans, per_scan: int) -> tuple[float, float, float, float]:
        """Beam counts (agreeing, counted, valid, seeing through) of the scans placed at ``pose``
        (each scan's pose relative to the current robot frame composed with it)."""
        beam = self.beam_model()
        good = counted = total = through = 0.0
        for a_j, r_j, _p, rel in scans:
            agree_j, counted_j = beam.agreement(a_j, r_j, compose(pose, rel), max_beams=per_scan)
            n_counted = counted_j * beam.last_valid
            good += agree_j * n_counted
            through += beam.see_through() * n_counted
            counted += n_counted
            total += beam.last_valid
        return good, counted, total, through

    def _hypothesis(self, points, c, scans, per_scan: int) -> Hypothesis:
        pose, score = self._refine(points, c)
        g, n, tot, th = self._ray_cast(pose, scans, per_scan)
        return Hypothesis(pose[0], pose[1], pose[2], score=score, bnb_score=float(getattr(c, "score", 0.0)),
                          good=g, counted=n, total=tot, through=th, disagreement=(n - g) / tot if tot else 1.0,
                          unmapped=(tot - n) / tot if tot else 0.0)

    def _window(self, m: BranchAndBoundMatcher, hint) -> tuple[float, float, float, float, float]:
        """Search window (centre x, y, theta, +- translation [m], +- rotation [rad]): around the hint, else the map."""
        if hint is not None:
            return hint[0], hint[1], hint[2], self._hint_window_m, self.options.hint_window_rad
        h, w = m.quantized.shape
        res = m.resolution_m
        return m.origin_x_m + w * res / 2, m.origin_y_m + h * res / 2, 0.0, max(w, h) * res / 2, math.pi

    def _decide(self, hyps: list[Hypothesis]) -> tuple[Hypothesis | None, float, str]:
        """The hypothesis that clearly agrees best with the map, the runner-up's agreement, or (None, why)."""
        o = self.options
        agree = [h.agreement if (h.score >= o.verify_min_score and h.counted_share >= o.min_counted) else 0.0
                 for h in hyps]
        order = np.argsort(agree, kind="stable")[::-1]
        top, a_top = hyps[int(order[0])], agree[int(order[0])]
        a_next = agree[int(order[1])] if len(hyps) > 1 else 0.0
        why = self._check(top)
        if why:
            return None, a_next, why
        if self._too_close(a_top, a_next):
            second = hyps[int(order[1])]
            return None, a_next, (f"ambiguous: ({top.x:.2f}, {top.y:.2f}) agrees {a_top:.0%}, ({second.x:.2f}, "
                                  f"{second.y:.2f}) {a_next:.0%} ({len(hyps)} candidates)")
        return top, a_next, ""

    def _check(self, top: Hypothesis) -> str:
        """"" when the best candidate is good enough on its own (refined score, see-through, mapped
        space, agreement), else why not."""
        o = self.options
        if top.score < o.verify_min_score:
            return f"refined score {top.score:.2f} < {o.verify_min_score:g} at ({top.x:.2f}, {top.y:.2f})"
        if top.see_through > o.max_see_through:
            return (f"best candidate ({top.x:.2f}, {top.y:.2f}): {top.see_through:.0%} of the beams see "
                    f"through mapped obstacles (> {o.max_see_through:.0%})")
        if top.counted_share < o.min_counted:
            return (f"best candidate ({top.x:.2f}, {top.y:.2f}): only {top.counted_share:.0%} of the "
                    f"beams see mapped space (< {o.min_counted:.0%})")
        if top.agreement < o.min_agreement:
            return (f"best candidate ({top.x:.2f}, {top.y:.2f}) agrees with only {top.agreement:.0%} of the "
                    f"beams (< {o.min_agreement:.0%})")
        return ""

    def _too_close(self, a_top: float, a_other: float) -> bool:
        o = self.options
        return a_other > min(a_top - o.agreement_margin, o.max_next_agreement) or (
            a_other >= o.close_next_agreement and a_top < o.close_min_agreement)

    def _finish(self, top: Hypothesis, points: np.ndarray, pts: np.ndarray, m: BranchAndBoundMatcher,
                a_next: float, candidates: int, t0: float, evaluated: int) -> tuple[Fix | None, str]:
        """Refinement restarts around the chosen pose, then the corridor (under-constrained) test."""
        o = self.options
        # refinement can stop in a shallow local optimum along a corridor: restart it from a few
        # nearby poses and keep the best refined score
        rpose = (top.x, top.y, top.theta)
        (rx, ry, rt), refined = rpose, top.score
        step = 2 * self.slam.options.resolution_m
        for dx, dy in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step)):
            start = _Start(rpose[0] + dx, rpose[1] + dy, rpose[2])
            pose, score = self._refine(points, start)
            if score > refined and math.hypot(pose[0] - rpose[0], pose[1] - rpose[1]) <= o.verify_max_shift_m:
                (rx, ry, rt), refined = pose, score
        # a corridor: the scan slides along it without losing score - wait for a view that pins it
        d = o.degenerate_shift_m
        here = m.score(pts, rx, ry, rt)
        for dx, dy in ((d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)):
            if m.score(pts, rx + dx, ry + dy, rt) >= o.degenerate_ratio * here:
                return None, (f"under-constrained: ({rx:.2f}, {ry:.2f}) scores as well shifted by "
                              f"({dx:+.2f}, {dy:+.2f}) m (a corridor?)")
        return Fix(rx, ry, wrap(rt), top.bnb_score, refined, top.agreement, a_next, candidates,
                   time.process_time() - t0, evaluated, top.scans, top.see_through, top.counted_share), ""

    def search(self, angles_rad: np.ndarray, ranges_m: np.ndarray, points: np.ndarray,
               hint: tuple[float, float, float] | None = None, history=None) -> tuple[Fix | None, str]:
        """Verified fix for one scan (robot-frame beams and their valid points (N, 2)) on the
        known map, or (None, why). Candidates: the exact best pose, then the best outside discs
        around those found so far, while they score >= ambiguity_ratio x the best; each is
        checked by ray casting; the fix must agree clearly better than every other candidate.
        When none does, the candidates that agree well enough are left in ``self.seeds``: the
        hypotheses the motion will tell apart (:meth:`_track_hypotheses`).

        history: earlier scans [(angles, ranges, points, pose relative to the current robot
        frame)], matched and ray-cast together with this one (their poses follow the candidate's)."""
        t0 = time.process_time()
        o = self.options
        self.seeds = []
        m = self.matcher()
        if m is None:
            return None, "the map is empty"
        scans = [(angles_rad, ranges_m, points, (0.0, 0.0, 0.0))] + list(history or [])
        pts = self._cloud(scans)
        cx, cy, ct, win, win_t = self._hyp_window = self._window(m, hint)
        best = m.match(pts, cx, cy, ct, win, win_t, o.global_min_score)
        if best is None:
            return None, f"no pose scores >= {o.global_min_score:g}"
        cands = [best]
        evaluated = best.evaluated
        discs = [(best.x, best.y, o.ambiguity_radius_m)]
        while len(cands) < o.max_candidates:
            c = m.match(pts, cx, cy, ct, win, win_t, o.ambiguity_ratio * best.score, exclude=discs)
            if c is None:
                break
            evaluated += c.evaluated
            cands.append(c)
            discs.append((c.x, c.y, o.ambiguity_radius_m))
        per_scan = max(60, 360 // len(scans))
        hyps = [self._hypothesis(points, c, scans, per_scan) for c in cands]
        self.seeds = self._seeds(hyps)
        top, a_next, why = self._decide(hyps)
        if top is None:
            return None, why
        fix, why = self._finish(top, points, pts, m, a_next, len(cands), t0, evaluated)
        if fix is None:
            return None, why
        if hint is not None:        # a hint (initialpose, the autosave's pose) vouches for the area
            return fix, ""
        # the candidates above all score >= ambiguity_ratio x the best on the known map; a place the
        # map saw only partly can score less and still be where the robot is: the completeness check
        self._hyps = list(hyps)
        try:
            why = self._elsewhere(top, points, pts, scans, m, lone=len(hyps) == 1)
            extra = self._hyps[len(hyps):]
        finally:
            self._hyps = []
        if why:
            self.seeds = self._seeds(hyps) + extra
            return None, why
        return replace(fix, cpu_s=time.process_time() - t0), ""

    def _seeds(self, hyps: list[Hypothesis]) -> list[Hypothesis]:
        o = self.options
        ok = [h for h in hyps if h.score >= o.verify_min_score and h.counted_share >= o.min_counted
              and h.agreement >= o.hyp_seed_agreement and h.see_through <= o.hyp_max_see_through]
        ok.sort(key=lambda h: -h.agreement)
        return ok[:o.max_hypotheses]

    # --- multi-hypothesis tracking ------------------------------------------------------------------
    def _track_hypotheses(self, angles: np.ndarray, ranges: np.ndarray, points: np.ndarray,
                          delta: tuple[float, float, float], history) -> tuple[Fix | None, str]:
        """Move every hypothesis by the scan-to-scan motion, match it to the map (the Slam's
        matcher, a small window around the prediction), ray-cast the scan there; a hypothesis
        that disagrees ``hyp_kill_after`` scans in a row is dropped. A fix is the hypothesis that
        agrees clearly best over the scans since the search (the same rule as a single scan's),
        checked once more over the whole search window with the path's scans together: a place
        elsewhere that fits the path as well becomes a hypothesis too, and nothing is accepted."""
        t0 = time.process_time()
        o = self.options
        s = self.slam
        before = len(self._hyps)
        live: list[Hypothesis] = []
        current = [(angles, ranges, points, (0.0, 0.0, 0.0))]
        # the motion comes from scan-to-scan matching: a small window around each prediction suffices
        saved = s.options
        if self._track_options is None or self._track_options[0] is not saved:
            self._track_options = (saved, saved.with_changes(
                search_linear_m=min(saved.search_linear_m, o.hyp_window_m),
                search_angular_rad=min(saved.search_angular_rad, o.hyp_window_rad)))
        s.options = self._track_options[1]
        try:
            for h in self._hyps:
                pred = compose((h.x, h.y, h.theta), delta)
                pose, score = self._refine(points, _Start(*pred))
                self._update_hypothesis(h, pose, score, pred, current, live)
        finally:
            s.options = saved
        # hypotheses that converged on the same place are one
        live.sort(key=lambda h: -h.agreement)
        merged: list[Hypothesis] = []
        for h in live:
            if all(math.hypot(h.x - k.x, h.y - k.y) > o.hyp_merge_m or abs(wrap(h.theta - k.theta)) > o.hyp_merge_rad
                   for k in merged):
                merged.append(h)
        self._hyps = merged
        if not merged:
            return None, f"all {before} hypotheses ruled out as the robot moved; searching again"
        merged, k = self._rank(merged)
        top = merged[0]
        worst = self._worst(top)
        self._hyps = merged
        why = self._check(top)
        if why:
            return None, f"{why}; tracking {len(merged)} hypotheses"
        if top.misses:
            return None, f"best hypothesis ({top.x:.2f}, {top.y:.2f}) disagrees with this scan; tracking {len(merged)}"
        if self._travel < o.hyp_min_travel_m:
            # a 360 deg lidar turning on the spot sees nothing new: only moving tells places apart
            return None, (f"ambiguous: {len(merged)} hypotheses, the robot moved {self._travel:.2f} m since the "
                          f"search (< {o.hyp_min_travel_m:g} m)")
        if k is not None and self._holds_back(k, top):
            return None, (f"ambiguous: ({top.x:.2f}, {top.y:.2f}) and ({k.x:.2f}, {k.y:.2f}) disagree with "
                          f"{worst:.2f} (worst case, {top.unmapped:.1f} unmapped) and {k.disagreement:.2f} scans' "
                          f"worth of beams over {top.scans} scans (< {o.hyp_margin:g} or x{o.hyp_margin_ratio:g} "
                          f"apart); tracking {len(merged)} hypotheses")
        a_next = k.agreement if k is not None else 0.0
        m = self.matcher()
        scans = current + list(history or [])
        pts = self._cloud(scans)
        # the cheap checks first (refinement restarts, a corridor): a robot driving along a corridor
        # would otherwise pay the search elsewhere on every scan until it leaves it
        fix, why = self._finish(top, points, pts, m, a_next, before, t0, 0)
        if fix is None:
            return None, why
        why = self._elsewhere(top, points, pts, scans, m, lone=k is None)
        if why:
            return None, why
        return replace(fix, cpu_s=time.process_time() - t0), ""

    def _worst(self, h: Hypothesis) -> float:
        """A hypothesis's disagreement at its worst case: its beams into unknown space (which the map
        cannot check) taken as disagreeing at ``unmapped_weight`` [scans' worth of beams]."""
        return h.disagreement + self.options.unmapped_weight * h.unmapped

    def _rank(self, hyps: list[Hypothesis]) -> tuple[list[Hypothesis], Hypothesis | None]:
        """(the hypotheses worth tracking on, the best first; the closest other at its best case, or None).

        The best is the one least in disagreement at its worst case (:meth:`_worst`: its beams into
        unknown space may disagree), the others are judged at their best (those beams agree): a
        look-alike judged on few mapped beams neither beats nor drops a place judged on many - the
        truth, which every mapped beam a SLAM map's small errors can cost (a barely mapped look-alike,
        ahead on contradicted beams only for lack of mapped ones, was accepted that way: 1 wrong fix in
        50 on the SLAM-made map). A hypothesis that trails the best by ``hyp_drop_margin`` even at its
        best will not catch up and is dropped (it stops costing CPU)."""
        ranked = sorted(hyps, key=self._worst)
        if not ranked:
            return ranked, None
        top = ranked[0]
        worst = self._worst(top)
        kept = [top] + [h for h in ranked[1:] if h.disagreement - worst <= self.options.hyp_drop_margin]
        k = min(kept[1:], key=lambda h: h.disagreement) if len(kept) > 1 else None
        return kept, k

    def _holds_back(self, k: Hypothesis, top: Hypothesis) -> bool:
        """``k`` at its best case (its disagreement, unknown space neutral) does not trail ``top`` at
        its worst (:meth:`_worst`) by ``hyp_margin`` scans' worth and ``hyp_margin_ratio`` times as much:
        ``top`` is not a fix yet."""
        o = self.options
        worst = self._worst(top)
        return k.disagreement - worst < o.hyp_margin or k.disagreement < o.hyp_margin_ratio * worst

    def _update_hypothesis(self, h: Hypothesis, pose, score: float, pred, current, live: list) -> None:
        """Ray-cast the current scan at a hypothesis's matched pose; add up its evidence; keep it in
        ``live`` unless it disagreed ``hyp_kill_after`` scans in a row."""
        o = self.options
        if score <= 0.0:
            pose = pred
        g, n, tot, th = self._ray_cast(pose, current, o.hyp_beams)
        a = g / n if n else 0.0
        # a miss is contradiction by the map: beams disagreeing or seeing through walls, or a low refined
        # score where the map knows the place; a place the map barely saw (a corner a SLAM tour left
        # unmapped) is not evidence against it, and dropping the true place there let a look-alike
        # elsewhere win (1 wrong fix in 50 on the SLAM-made map)
        ok = self._consistent(score, a, n / tot if tot else 0.0, th / n if n else 1.0)
        h.x, h.y, h.theta, h.score = pose[0], pose[1], wrap(pose[2]), score
        h.good += g
        h.counted += n
        h.total += tot
        h.through += th
        h.scans += 1
        h.disagreement += (n - g) / tot if tot else 1.0
        h.unmapped += (tot - n) / tot if tot else 0.0
        h.misses = 0 if ok else h.misses + 1
        if h.misses < o.hyp_kill_after:
            live.append(h)

    def _consistent(self, score: float, agreement: float, counted_share: float, see_through: float) -> bool:
        """A tracked scan does not contradict a hypothesis: enough of its counted beams agree, few see
        through walls, and the refined score is high enough where the map knows the place (where
        most beams meet unknown space a low score is no evidence against it)."""
        o = self.options
        return (agreement >= o.hyp_min_agreement and see_through <= o.hyp_max_see_through
                and (score >= o.verify_min_score or counted_share < o.min_counted))

    def _is_rival(self, h: Hypothesis, a_top: float, c_top: float, top: Hypothesis | None = None) -> bool:
        """A place elsewhere rivals the fix along the path: it fits about as well (agreement within
        ``path_margin``, a good refined score, mapped), or it contradicts the map (beams disagreeing
        with mapped space, per valid beam) no more than the fix does, with at least
        ``rival_min_counted`` of its beams on mapped space - whatever its refined score, which is low
        where most of its points fall in unknown space; and, for a tracked fix (``top`` given) and a
        place whose beams mostly meet mapped space, its share of contradicted beams, as if tracked since the search, would not leave it beaten by the
        rule that accepts a tracked fix among hypotheses (``hyp_margin`` scans' worth and
        ``hyp_margin_ratio`` x the fix's disagreement): a place tracked since the search would not
        have held the fix back either."""
        o = self.options
        contradicts = (h.counted - h.good) / h.total if h.total else 1.0
        fits = ((h.score >= o.verify_min_score and h.counted_share >= o.min_counted
                 and a_top - h.agreement < o.path_margin)
                or (h.counted_share >= o.rival_min_counted and contradicts <= c_top + o.rival_contradiction_margin))
        if not fits or top is None or top.scans == 0 or h.counted_share < o.min_counted:
            return fits
        # tracked since the search, it would have this much disagreement: beaten, it would not hold the
        # fix back (and added as a hypothesis it was dropped and found again on every scan, 0.2-1 s each).
        # Only where the map knows the place: where most beams meet unknown space the few mapped ones
        # (a SLAM tour's corridor, its walls a cell or two off) are too thin a sample to extrapolate
        # (the truth in a barely mapped corridor was judged beaten that way: 1 wrong fix in 50)
        est = replace(h, disagreement=contradicts * (top.scans + 1))
        return self._holds_back(est, top)

    def _path_evidence(self, pose, exclude) -> tuple[float, float, float, float]:
        """Beam counts (agreeing, counted, valid, seeing through) of up to ``replay_scans`` older key
        scans of the path since the robot was lost (not the last ``len(exclude)``: the current scan and
        the history, which the caller ray-casts itself), spread along it, placed by chaining back from ``pose`` (the current scan's)
        along the scratch map's motion, each matched to the map in the small window of hypothesis
        tracking (the scratch map drifts over a long path). A place that only fits the last metres
        of the path is contradicted by the scans from before."""
        o = self.options
        # the path's key scans end with the recent ones (the history) and maybe the current scan
        older = self._path[:max(0, len(self._path) - len(exclude))]
        if not older or o.replay_scans == 0 or self._scratch_pose is None:
            return 0.0, 0.0, 0.0, 0.0
        if len(older) > o.replay_scans:
            k = np.unique(np.linspace(0, len(older) - 1, o.replay_scans).round().astype(np.int64))
            older = [older[int(i)] for i in k]
        s = self.slam
        saved = s.options
        if self._track_options is None or self._track_options[0] is not saved:
            self._track_options = (saved, saved.with_changes(
                search_linear_m=min(saved.search_linear_m, o.hyp_window_m),
                search_angular_rad=min(saved.search_angular_rad, o.hyp_window_rad)))
        per_scan = max(60, 360 // max(1, len(older)))
        good = counted = total = through = 0.0
        here, at = pose, self._scratch_pose
        s.options = self._track_options[1]
        try:
            for a_j, r_j, p_j, sp_j in reversed(older):
                pred = compose(here, relative(at, sp_j))
                q, score = self._refine(p_j, _Start(*pred))
                if score <= 0.0:
                    q = pred
                g, n, tot, th = self._ray_cast(q, [(a_j, r_j, p_j, (0.0, 0.0, 0.0))], per_scan)
                good, counted, total, through = good + g, counted + n, total + tot, through + th
                here, at = q, sp_j
        finally:
            s.options = saved
        return good, counted, total, through

    def _elsewhere(self, top: Hypothesis, points: np.ndarray, pts: np.ndarray, scans, m, lone: bool = True) -> str:
        """"" when no place of the search window outside the hypotheses fits the path's scans about
        as well as ``top``; else why (and the look-alike is tracked as a new hypothesis).

        The places are the best by branch and bound on the field where unknown space is neutral
        (:meth:`open_matcher`, >= ``elsewhere_ratio`` x top's score) for the path's key scans; each
        is ray-cast with those scans and older ones of the path (:meth:`_path_evidence`), as top is;
        a rival is what :meth:`_is_rival` says. ``lone``: no other candidate or hypothesis was compared
        with ``top`` - then one judged on few mapped beams needs its path mapped (``path_min_counted``)."""
        o = self.options
        cx, cy, ct, win, win_t = self._hyp_window
        per_scan = max(60, 360 // len(scans))
        g, n, tot, th = self._ray_cast((top.x, top.y, top.theta), scans, per_scan)
        pe = self._path_evidence((top.x, top.y, top.theta), scans)
        if lone and top.counted_share < o.path_min_counted and pe[2] > 0 and pe[1] < o.path_min_counted * pe[2]:
            # judged on few mapped beams, and the path that led there (the older key scans, chained back
            # from it) runs through space the map barely saw too: the robot may be somewhere the map never
            # saw that looks like this place (the truth in a barely mapped corner is no candidate). One of
            # the two mapped is enough: the truth's path may cross unmapped space, and its view may look
            # into it. With a rival tracked, the worst-case rule (_rank) holds a look-alike back: only a
            # fix with none to compare (the truth, unmapped, never a candidate) needs this
            return (f"the path to ({top.x:.2f}, {top.y:.2f}): {top.counted_share:.0%} of its beams and "
                    f"{pe[1] / pe[2]:.0%} of its older scans' meet mapped space (< {o.path_min_counted:.0%})")
        g, n, tot = g + pe[0], n + pe[1], tot + pe[2]
        a_top = g / n if n else 0.0
        c_top = (n - g) / tot if tot else 1.0
        mo = self.open_matcher()
        here = mo.score(pts, top.x, top.y, top.theta)
        discs = [(h.x, h.y, o.ambiguity_radius_m) for h in self._hyps]
        tracked = top if top.scans > 0 else None
        for _ in range(o.elsewhere_searches):
            c = mo.match(pts, cx, cy, ct, win, win_t, o.elsewhere_ratio * here, exclude=discs)
            if c is None:
                return ""
            h = self._hypothesis(points, c, scans, per_scan)
            pe = self._path_evidence((h.x, h.y, h.theta), scans)
            h.good, h.counted, h.total, h.through = (h.good + pe[0], h.counted + pe[1], h.total + pe[2],
                                                     h.through + pe[3])
            if self._is_rival(h, a_top, c_top, tracked):
                if len(self._hyps) < o.max_hypotheses:
                    # its share of disagreeing beams along the path, as if tracked since the search
                    h.scans = top.scans
                    h.disagreement = (h.counted - h.good) / h.total * (top.scans + 1) if h.total else top.scans + 1.0
                    h.unmapped = (1.0 - h.counted_share) * (top.scans + 1)
                    self._hyps.append(h)
                return (f"ambiguous: ({top.x:.2f}, {top.y:.2f}) agrees {a_top:.0%} along the path, "
                        f"({h.x:.2f}, {h.y:.2f}) {h.agreement:.0%} of {h.counted_share:.0%} mapped; "
                        f"tracking {len(self._hyps)} hypotheses")
            discs.append((c.x, c.y, o.ambiguity_radius_m))
        return ""      # the best places elsewhere all fit clearly worse

    def _refine(self, points: np.ndarray, c) -> tuple[tuple[float, float, float], float]:
        """The Slam's own match + refinement from a candidate: (pose, refined score); score 0 when
        the refinement ran away (moved more than verify_max_shift_m)."""
        s = self.slam
        saved = s._rejects_in_row
        s._rejects_in_row = s.options.max_rejects      # verification: take the match as it is
        field = self.field()
        g = s.grid
        # one likelihood field of the whole fixed map, shared by every candidate and hypothesis
        # (the Slam's cache, centred on this candidate: it never needs a rebuild)
        s._lf = (field, (c.x, c.y, c.theta), math.inf, g.generation, g.updates)
        try:
            pose, score, _ = s._match(points, (c.x, c.y, c.theta))
        finally:
            s._rejects_in_row = saved
            s._lf = None
        if math.hypot(pose[0] - c.x, pose[1] - c.y) > self.options.verify_max_shift_m:
            return pose, 0.0
        return pose, float(score)

    def _forget_history(self) -> None:
        self._scratch = None
        self._history = []
        self._path = []
        self._hyps = []
        self._scratch_pose = None

    def _odometry(self, angles, ranges, pts, stamp, motion_prior) -> tuple[tuple[float, float, float], list]:
        """Track this scan on the scratch map (scan-to-scan, its own frame): (motion since the
        previous scan, robot frame; the key scans of the path so far, placed relative to this one:
        [(angles, ranges, points, relative pose)]). Key scans: one per ``keyscan_m`` / ``keyscan_rad``
        of motion, the last ``history_scans``."""
        o = self.options
        if self._scratch is None:
            so = self.slam.options
            # scans hyp_period_s apart: a window for the motion of that time (constant velocity predicted)
            self._scratch = Slam(so.with_changes(initial_x_m=0.0, initial_y_m=0.0, initial_theta_rad=0.0,
                                                 initial_size_m=max(20.0, 2.5 * so.range_max_m), grow=True,
                                                 search_linear_m=max(so.search_linear_m, 0.3),
                                                 search_angular_rad=max(so.search_angular_rad, math.radians(25.0))))
        sc = self._scratch
        sigma = None
        if motion_prior is None and sc._last_stamp is not None and sc.scans > 0:
            dt = stamp - sc._last_stamp
            if dt > o.odometry_gap_s:          # scans were missed (a long search): the motion is unknown
                motion_prior, sigma = self._gap_motion(sc, pts, dt)
        prev = sc.pose
        try:
            sc.update(angles, ranges, stamp, motion_prior, sigma)
        except SlamInputError:
            return (0.0, 0.0, 0.0), []
        here = sc.pose
        delta = relative(prev, here) if self._scratch_pose is not None else (0.0, 0.0, 0.0)
        self._travel += math.hypot(delta[0], delta[1])
        self._scratch_pose = here
        out = [(a, r, p, relative(here, pose)) for a, r, p, pose in self._history]
        last = self._history[-1][3] if self._history else None
        if last is None or (lambda d: math.hypot(d[0], d[1]) >= o.keyscan_m or abs(d[2]) >= o.keyscan_rad)(
                relative(last, here)):
            key = (angles, ranges, pts, here)
            self._history.append(key)
            del self._history[:-o.history_scans]
            self._path.append(key)
            del self._path[:-o.path_scans]
        return delta, out[-o.history_scans:]

    def _gap_motion(self, sc: Slam, pts: np.ndarray, dt: float):
        """(motion prior, its stds) across a gap of ``dt`` seconds on the scratch map: the exact
        branch-and-bound search over the motion possible in that time (max_speed_m_s,
        max_turn_rad_s), which a correlative window around a constant-velocity guess would miss."""
        o = self.options
        g = sc.grid
        bbox = g.known_bbox()
        reach_m, reach_rad = o.max_speed_m_s * dt, min(math.pi, o.max_turn_rad_s * dt)
        if bbox is not None:
            r0, r1, c0, c1 = bbox
            prob = g.probability(r0, r1, c0, c1)
            prob[g.known[r0:r1, c0:c1] == 0] = np.nan
            m = BranchAndBoundMatcher.from_probability(
                prob, g.resolution, g.origin_x + c0 * g.resolution, g.origin_y + r0 * g.resolution,
                occupied_threshold=0.5 + 1e-6, sigma_m=o.sigma_m, depth=5)
            x, y, t = sc.pose
            r = m.match(voxel_filter(pts, o.voxel_m), x, y, t, reach_m, reach_rad, o.global_min_score)
            if r is not None:
                res = g.resolution
                return relative(sc.pose, (r.x, r.y, r.theta)), (2 * res, math.radians(3.0))
        return (0.0, 0.0, 0.0), (reach_m / 3.0, reach_rad / 3.0)

    def _relocalize_scan(self, angles_rad, ranges_m, stamp, motion_prior=None) -> Pose:
        t0 = time.perf_counter()
        s = self.slam
        pts, _ = s._points(angles_rad, ranges_m)          # SlamInputError: nothing changed
        hint = self.hint if self._hint_left > 0 else None
        if self._hint_left > 0:
            self._hint_left -= 1
        if self._hyps and hint is None and float(stamp) - self._hyp_stamp < self.options.hyp_period_s:
            # tracking hypotheses: one scan per hyp_period_s is enough (the robot moves on meanwhile)
            s.seq += 1
            x, y, t = s.pose
            return Pose(stamp=float(stamp), seq=s.seq, x=x, y=y, theta=t, score=0.0,
                        update_ms=(time.perf_counter() - t0) * 1e3, status="lost")
        self._hyp_stamp = float(stamp)
        angles = np.asarray(angles_rad, np.float64)
        ranges = np.asarray(ranges_m, np.float64)
        delta, history = self._odometry(angles, ranges, pts, float(stamp), motion_prior)
        if self._hyps:
            fix, why = self._track_hypotheses(angles, ranges, pts, delta, history)
        else:
            fix, why = self.search(angles, ranges, pts, hint, history)
            self._hyps = self.seeds if fix is None else []
            self._travel = 0.0
            if fix is None and len(self._hyps) > 1:
                why += f"; tracking {len(self._hyps)} hypotheses as the robot moves"
        self.attempts += 1
        stamp = float(stamp)
        s.seq += 1
        if fix is None:
            self.state = "lost"
            where = "around the hint" if hint is not None else "on the whole map"
            self.message = f"no fix {where} ({why}); {self.attempts} scans"
            if self.mode == "mapping" and self.attempts >= self.options.give_up_scans:
                self._give_up()
            x, y, t = s.pose
            return Pose(stamp=stamp, seq=s.seq, x=x, y=y, theta=t, score=0.0,
                        update_ms=(time.perf_counter() - t0) * 1e3, status="lost")
        s.pose = (fix.x, fix.y, fix.theta)
        s._last_delta = (0.0, 0.0, 0.0)
        s._last_dt = 0.0
        s._last_stamp = stamp
        s._lf = None
        s.scans = max(s.scans, 1)
        s.last_score = fix.refined_score
        s.trajectory.append((stamp, fix.x, fix.y, fix.theta))
        self.state = "tracking"
        self.misses = 0
        self.fixes += 1
        self.last_fix = fix
        self.hint = None
        self._hint_left = 0
        self._forget_history()
        after = f", {fix.tracked} scans of motion" if fix.tracked else ""
        self.message = (f"relocalized at ({fix.x:.2f}, {fix.y:.2f}, {fix.theta:.2f}) score {fix.refined_score:.2f} "
                        f"after {self.attempts} scans{after} ({fix.cpu_s * 1e3:.0f} ms CPU)")
        self.attempts = 0
        return Pose(stamp=stamp, seq=s.seq, x=fix.x, y=fix.y, theta=fix.theta, score=fix.refined_score,
                    update_ms=(time.perf_counter() - t0) * 1e3, status="matched")

    def _give_up(self) -> None:
        """mapping: the saved map does not fit the surroundings - start a new map at the hint."""
        s = self.slam
        x, y, t = self.hint or s.pose
        s.options = s.options.with_changes(initial_x_m=x, initial_y_m=y, initial_theta_rad=t)
        s.reset()
        self.state = "tracking"
        self.gave_up = True
        self.message = (f"no fix on the loaded map after {self.attempts} scans: started a new map at "
                        f"({x:.2f}, {y:.2f}, {t:.2f})")

    # --- status -----------------------------------------------------------------------------------
    def status_fields(self) -> dict:
        """mode, state, message for schemas.SlamStatus."""
        return {"mode": self.mode, "state": self.state, "message": self.message}
