"""Loop-closure search: a new key frame against submaps of older key frames.

Candidates (``candidates``): key frames at least ``loop_min_travel_m`` back along the path whose
current pose estimate lies within the search radius of the new key frame's; the radius grows
with the path travelled since the candidate (``loop_search_radius_m + loop_search_growth *
travel``, capped at ``loop_search_max_m``): the uncertainty the front end accumulated.

Match (``match_submap``): the candidate and ``loop_submap_keyframes`` key frames either side
are rendered into a submap at their current poses; the new key frame's scan is searched over
the whole window with the exact branch-and-bound matcher (services/slam/branch_bound.py,
Cartographer's fast_correlative_scan_matcher_2d; ``loop_matcher="correlative"``: the beam
search of services/slam/correlative_matcher.py with a deep pyramid) and refined by
Levenberg-Marquardt. Verification: at least ``loop_min_overlap`` of the scan's points land on
cells the submap observed, and their score is >= ``loop_min_score`` (points beyond the submap's
coverage say nothing about the fit: counted in the score, a true closure that half leaves the
submap looked as bad as a false one; orebro's return to its start was refused so); not ambiguous
(branch and bound again with the best pose's 0.5 m disc excluded: no other pose may reach
``loop_ambiguity_ratio`` of its score - a corridor's along-axis aliases are refused); at most
``loop_max_far_side`` of the points on observed cells on surfaces the submap saw only from the far
side (along the beam, observed free just past the point and not just short of it: a wall's other
face, a wall's thickness off); the implied
correction consistent
with the uncertainty accumulated along the chain (chi^2 <= ``loop_chi2_gate``); the optimiser
then checks the closure once more against the whole graph (pose_graph.PoseGraph.optimise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .correlative_matcher import match_correlative
from .keyframes import KeyFrame, render
from .likelihood import build_likelihood
from .options import SlamOptions
from .pose_graph import Edge, PoseGraph, chain_variance, path_lengths, wrap
from .refine import refine_lm, score_at


@dataclass(frozen=True)
class Closure:
    """A verified closure: the edge, its score (on the submap's observed cells), its chi^2
    against the chain and the share of its points on observed cells."""

    edge: Edge
    score: float
    chi2: float
    overlap: float = 1.0


def candidates(o: SlamOptions, poses: np.ndarray, n: int) -> list[tuple[int, float]]:
    """(index, search radius [m]) of older key frames near key frame n, nearest first, one per
    stretch of path (at most ``loop_max_candidates``)."""
    if n < 2:
        return []
    s = path_lengths(poses[:n + 1])
    travel = s[n] - s[:n]
    old = np.flatnonzero(travel >= o.loop_min_travel_m)
    if len(old) == 0:
        return []
    radius = np.minimum(o.loop_search_radius_m + o.loop_search_growth * travel[old], o.loop_search_max_m)
    d = np.hypot(poses[old, 0] - poses[n, 0], poses[old, 1] - poses[n, 1])
    ok = d <= np.maximum(radius, o.loop_candidate_distance_m)   # the window stays radius, around key frame n
    old, radius, d = old[ok], radius[ok], d[ok]
    out: list[tuple[int, float]] = []
    for k in np.argsort(d):
        i = int(old[k])
        if all(abs(s[i] - s[j]) > 2.0 * o.loop_submap_keyframes * o.keyframe_distance_m for j, _ in out):
            out.append((i, float(radius[k])))
        if len(out) >= o.loop_max_candidates:
            break
    return out


def match_submap(o: SlamOptions, poses: np.ndarray, frames: list[KeyFrame], graph: PoseGraph, n: int,
                 cand: int, radius_m: float, why: list | None = None) -> Closure | None:
    """Match key frame n against the submap around key frame ``cand``; a verified Closure or None
    (``why``, when given, gets the reason of a refusal appended)."""
    def refuse(reason: str) -> None:
        if why is not None:
            why.append(reason)

    lo = max(0, cand - o.loop_submap_keyframes)
    hi = min(cand + o.loop_submap_keyframes + 1, n)
    s = path_lengths(poses[:n + 1])
    idx = [k for k in range(lo, hi) if s[n] - s[k] >= o.loop_min_travel_m]
    if not idx:
        return refuse("no submap")
    sub = render(o, poses, frames, idx, size_m=2 * o.range_max_m + 4, cap=False)
    kf = frames[n]
    pts = kf.points.astype(np.float64)
    if len(pts) < o.min_valid_points:
        return refuse("few points")
    from .slam import voxel_filter

    search_pts = voxel_filter(pts, max(o.search_voxel_m, 0.05))
    ref_pts = voxel_filter(pts, o.refine_voxel_m)
    res = o.resolution_m
    levels = max(3, min(6, int(math.ceil(math.log2(max(2.0, radius_m / res / 2.0)))) + 1))
    reach = float(np.sqrt((pts * pts).sum(axis=1)).max()) + radius_m + (1 << levels) * res + 2 * res
    x, y, th = poses[n]
    lf = build_likelihood(sub, x - reach, y - reach, x + reach, y + reach, o.likelihood_sigma_m)
    if o.loop_matcher == "bnb":
        from .branch_bound import BranchAndBoundMatcher

        bnb = BranchAndBoundMatcher(lf.data, res, lf.origin_x + lf.c0 * res, lf.origin_y + lf.r0 * res,
                                    depth=levels + 1)
        m = bnb.match(search_pts, x, y, th, radius_m, o.loop_search_angular_rad, 0.6 * o.loop_min_score)
        if m is None:
            return refuse("no match")
        alt = bnb.match(search_pts, x, y, th, radius_m, o.loop_search_angular_rad,
                        max(0.6 * o.loop_min_score, o.loop_ambiguity_ratio * m.score), exclude=(m.x, m.y, 0.5))
        if alt is not None:
            return refuse("ambiguous")          # another pose of the window fits about as well
    else:
        m = match_correlative(lf, search_pts, x, y, th, linear_window_m=radius_m,
                              angular_window_rad=o.loop_search_angular_rad, angle_step_rad=o.search_angle_step_rad,
                              levels=levels, keep=max(32, o.search_keep))
    r = refine_lm(lf, ref_pts, m.x, m.y, m.theta, iterations=o.refine_iterations, kernel=o.refine_kernel)
    if o.refine_final_sigma_m > 0:
        r = refine_lm(replace(lf, sigma_m=o.refine_final_sigma_m), ref_pts, r.x, r.y, r.theta,
                      iterations=o.refine_iterations, kernel=o.refine_kernel)
    if math.hypot(r.x - m.x, r.y - m.y) > o.max_correction_m:
        return refuse("refinement ran away")
    # scored where the submap can judge: points on cells its key frames observed (a scan that
    # half leaves the submap is not a worse fit for it), with a minimum share of such points
    seen = _seen(sub, ref_pts, r.x, r.y, r.theta)
    overlap = float(seen.mean())
    if overlap < o.loop_min_overlap:
        return refuse(f"overlap {overlap:.2f}")
    # a wall the submap saw from one room and the scan from the next lies a wall's thickness off:
    # matching one face onto the other passed as a closure 0.19 m / 1.1 deg off (maze: 49 % of the
    # points on observed cells, 61 % of those on surfaces the submap saw only from the far side)
    if o.loop_max_far_side < 1.0:
        far = seen & ~_seen_same_side(sub, ref_pts, r.x, r.y, r.theta, kf.sensor_xy, o.free_stop_m + res)
        far_share = float(far.sum()) / max(1, int(seen.sum()))
        if far_share > o.loop_max_far_side:
            return refuse(f"far side {far_share:.2f} of the points on observed cells")
    score = score_at(lf, ref_pts[seen], r.x, r.y, r.theta)
    if score < o.loop_min_score:
        return refuse(f"score {score:.2f} on the submap's observed cells (overlap {overlap:.2f})")
    # the measured pose of n seen from cand, vs the chain's estimate
    pc = poses[cand]
    c, si = math.cos(pc[2]), math.sin(pc[2])
    dx, dy = r.x - pc[0], r.y - pc[1]
    meas = (c * dx + si * dy, -si * dx + c * dy, wrap(r.theta - pc[2]))
    ex, ey = r.x - x, r.y - y
    eth = wrap(r.theta - th)
    vxy, vth = chain_variance(graph.edges, cand, n, float(s[n] - s[cand]))
    vxy += o.loop_sigma_xy_m ** 2
    vth += o.loop_sigma_theta_rad ** 2
    chi2 = (ex * ex + ey * ey) / vxy + eth * eth / vth
    if chi2 > o.loop_chi2_gate:
        return refuse(f"chi2 {chi2:.1f}")
    return Closure(Edge(cand, n, *meas, o.loop_sigma_xy_m, o.loop_sigma_theta_rad, "loop"), score, chi2, overlap)


def _seen(grid, points: np.ndarray, x: float, y: float, theta: float) -> np.ndarray:
    """Mask of the robot-frame ``points`` that land, at the pose, on cells the grid observed."""
    c, s = math.cos(theta), math.sin(theta)
    fr, fc = grid.world_to_cell(c * points[:, 0] - s * points[:, 1] + x, s * points[:, 0] + c * points[:, 1] + y)
    i, j = np.floor(fr).astype(np.int64), np.floor(fc).astype(np.int64)
    h, w = grid.known.shape
    ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    out = np.zeros(len(points), bool)
    out[ok] = grid.known[i[ok], j[ok]] > 0
    return out


def _seen_same_side(grid, points: np.ndarray, x: float, y: float, theta: float, sensor_xy: tuple[float, float],
                    step_m: float) -> np.ndarray:
    """Mask of the robot-frame ``points`` that land, at the pose, on cells the grid observed, except
    those on a surface the grid saw only from the far side: along the beam, ``step_m`` past the
    point lies a cell the grid observed free and ``step_m`` short of it none (the wall between
    two rooms, seen from the next). A surface the grid saw from both sides (a thin partition, free
    on both) still counts. ``step_m`` must pass the free space the grid leaves unmarked before a
    return (``free_stop_m``)."""
    c, s = math.cos(theta), math.sin(theta)
    wx = c * points[:, 0] - s * points[:, 1] + x
    wy = s * points[:, 0] + c * points[:, 1] + y
    sx = x + c * sensor_xy[0] - s * sensor_xy[1]
    sy = y + s * sensor_xy[0] + c * sensor_xy[1]
    d = np.maximum(np.hypot(wx - sx, wy - sy), 1e-9)
    ux, uy = step_m * (wx - sx) / d, step_m * (wy - sy) / d
    h, w = grid.known.shape
    thr = 0.0 if grid.mode == "logodds" else 0.5

    def observed_free(px, py):
        fr, fc = grid.world_to_cell(px, py)
        i, j = np.floor(fr).astype(np.int64), np.floor(fc).astype(np.int64)
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        out = np.zeros(len(px), bool)
        out[ok] = (grid.known[i[ok], j[ok]] > 0) & (grid.value[i[ok], j[ok]] <= thr)
        return out

    far_side = observed_free(wx + ux, wy + uy) & ~observed_free(wx - ux, wy - uy)
    return _seen(grid, points, x, y, theta) & ~far_side


def search(o: SlamOptions, poses: np.ndarray, frames: list[KeyFrame], graph: PoseGraph, n: int) -> list[Closure]:
    """Every verified closure of key frame n (at most one per candidate submap)."""
    out = []
    for cand, radius in candidates(o, poses, n):
        c = match_submap(o, poses, frames, graph, n, cand, radius)
        if c is not None:
            out.append(c)
    return out
