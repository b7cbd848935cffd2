"""Exhaustive scan matcher: the thesis's brute-force search, vectorised.

Every pose offset from the prediction on the grid
``dx = i * x_var``, ``dy = j * y_var`` [cells], ``dtheta = k * angle_var`` [deg] with
``|dx| <= range_x / 2``, ``|dy| <= range_y / 2``, ``|dtheta| <= range_angle / 2``
(thesis table 4.1 notation "x_var / y_var / angle_var / range_x / range_y / range_angle")
is scored by the sum of the 8-bit likelihood map at the cells of the scan's end points;
the best one wins (ties: lowest k, then j, then i). Scores are integer sums, so the result is
exactly the one of a naive per-pose loop (tests/unit/slam/test_bruteforce_matcher.py).
For each rotation all translations are scored in one numpy gather (translations x points).

Use it to reproduce the thesis; prefer :mod:`services.slam.correlative_matcher` otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from .correlative_matcher import MatchResult, rotated_cells
from .likelihood import LikelihoodPatch

_CHUNK = 4_000_000   # max gathered elements per numpy call (bounds temporary memory)


def window_offsets(var: float, full_range: float) -> np.ndarray:
    """Offsets k * var with |k * var| <= full_range / 2 (k integer), ascending."""
    k = int(math.floor((full_range / 2.0) / var + 1e-9))
    return var * np.arange(-k, k + 1)


def match_bruteforce(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float, *,
                     x_var_cells: int, y_var_cells: int, angle_var_deg: float, range_x_cells: int,
                     range_y_cells: int, range_angle_deg: float) -> MatchResult:
    """Best pose of the exhaustive window around (x, y, theta). ``patch.data`` must be uint8.

    ``points``: robot frame (N, 2) [m]. Cells outside the patch score as its border cells.
    """
    q = patch if patch.data.dtype == np.uint8 else patch.quantized()
    data = q.data
    h, w = data.shape
    flat = data.ravel()
    dxs = window_offsets(x_var_cells, range_x_cells).astype(np.int64)
    dys = window_offsets(y_var_cells, range_y_cells).astype(np.int64)
    dths = np.radians(window_offsets(angle_var_deg, range_angle_deg))
    thetas = theta + dths
    rows, cols = rotated_cells(q, points, x, y, thetas)
    n = len(points)
    t_dy = np.repeat(dys, len(dxs))          # candidate order: dy major, dx minor
    t_dx = np.tile(dxs, len(dys))
    best_score, best = -1, (0, 0, 0)
    chunk = max(1, _CHUNK // max(n, 1))
    for a in range(len(thetas)):             # loop over rotations only; poses are vectorised
        r_in = (rows[a].min() + dys[0] >= 0) and (rows[a].max() + dys[-1] < h)
        c_in = (cols[a].min() + dxs[0] >= 0) and (cols[a].max() + dxs[-1] < w)
        base = rows[a] * w + cols[a]
        for s in range(0, len(t_dx), chunk):
            tdy, tdx = t_dy[s:s + chunk, None], t_dx[s:s + chunk, None]
            if r_in and c_in:
                idx = base[None, :] + (tdy * w + tdx)
            else:
                idx = np.clip(rows[a][None, :] + tdy, 0, h - 1) * w + np.clip(cols[a][None, :] + tdx, 0, w - 1)
            scores = flat.take(idx).sum(axis=1, dtype=np.int64)
            i = int(np.argmax(scores))
            if scores[i] > best_score:
                best_score, best = int(scores[i]), (a, int(t_dx[s + i]), int(t_dy[s + i]))
    a, dx, dy = best
    res = patch.resolution
    return MatchResult(x + dx * res, y + dy * res, float(thetas[a]), best_score / (255.0 * max(n, 1)),
                       len(thetas) * len(t_dx))
