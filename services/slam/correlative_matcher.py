"""Fast coarse-to-fine correlative scan matcher (the ``fast`` matcher's search stage).

Method: E. Olson, "Real-Time Correlative Scan Matching" (ICRA 2009), multi-resolution
variant as in Cartographer's fast_correlative_scan_matcher_2d: for every rotation of the
window the scan is scored against max-pooled likelihood maps (upper bounds over blocks of
2^h x 2^h integer translations); the best ``keep`` blocks of each level are split into
4 children and re-scored one level finer, down to single cells. Every level is one
vectorised numpy gather over (candidates x points). The result (cell / angle-step
resolution) is then refined by :mod:`services.slam.refine`.

Prefer it over :mod:`services.slam.bruteforce_matcher` (the thesis's exhaustive search)
everywhere but for reproducing the thesis: it evaluates ~100x fewer poses for a larger
window. It is not guaranteed exact (a beam, not full branch and bound).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .likelihood import LikelihoodPatch


@dataclass(frozen=True)
class MatchResult:
    """Best pose found [m, m, rad, map frame]; score = mean likelihood at the points (0..1)."""

    x: float
    y: float
    theta: float
    score: float
    evaluated: int      # candidate poses scored


def rotated_cells(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float,
                  thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer patch cells (rows, cols), each (A, N) int64, of robot-frame ``points`` (N, 2)
    placed at (x, y, thetas[a])."""
    c = np.cos(thetas)[:, None]
    s = np.sin(thetas)[:, None]
    px, py = points[None, :, 0], points[None, :, 1]
    wx = c * px - s * py + x
    wy = s * px + c * py + y
    fr, fc = patch.to_patch(wx, wy)
    return np.floor(fr).astype(np.int64), np.floor(fc).astype(np.int64)


def _score(level: np.ndarray, rows: np.ndarray, cols: np.ndarray, ai: np.ndarray, sx: np.ndarray,
           sy: np.ndarray) -> np.ndarray:
    """Sum over points of level[rows[a] + sy, cols[a] + sx] for each candidate (a, sx, sy)."""
    h, w = level.shape
    r = rows[ai] + sy[:, None]
    c = cols[ai] + sx[:, None]
    if r.min() < 0 or r.max() >= h or c.min() < 0 or c.max() >= w:   # normally the patch covers all
        np.clip(r, 0, h - 1, out=r)
        np.clip(c, 0, w - 1, out=c)
    r *= w
    r += c
    return level.ravel().take(r).sum(axis=1, dtype=np.float64)


def match_correlative(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float, *,
                      linear_window_m: float, angular_window_rad: float, angle_step_rad: float,
                      levels: int = 3, keep: int = 8) -> MatchResult:
    """Best pose within +-linear_window_m (x and y) and +-angular_window_rad of (x, y, theta).

    ``points``: robot frame (N, 2) [m]. ``patch`` must cover the points over the window.
    """
    n = len(points)
    ka = int(math.floor(angular_window_rad / angle_step_rad + 1e-9))
    thetas = theta + angle_step_rad * np.arange(-ka, ka + 1)
    rows, cols = rotated_cells(patch, points, x, y, thetas)
    wc = int(math.ceil(linear_window_m / patch.resolution - 1e-9))
    maps = patch.pyramid(levels)
    b = 1 << (levels - 1)
    starts = np.arange(-wc, wc + 1, b)
    a_grid, sy_grid, sx_grid = np.meshgrid(np.arange(len(thetas)), starts, starts, indexing="ij")
    ai, sx, sy = a_grid.ravel(), sx_grid.ravel(), sy_grid.ravel()
    evaluated = 0
    for h in range(levels - 1, -1, -1):
        scores = _score(maps[h], rows, cols, ai, sx, sy)
        evaluated += len(ai)
        if h == 0:
            break
        if len(scores) > keep:
            best = np.argpartition(-scores, keep - 1)[:keep]
            ai, sx, sy = ai[best], sx[best], sy[best]
        half = 1 << (h - 1)
        dx = np.array([0, half, 0, half])
        dy = np.array([0, 0, half, half])
        ai = np.repeat(ai, 4)
        sx = np.repeat(sx, 4) + np.tile(dx, len(sx))
        sy = np.repeat(sy, 4) + np.tile(dy, len(sy))
        ok = (sx <= wc) & (sy <= wc)
        ai, sx, sy = ai[ok], sx[ok], sy[ok]
    i = int(np.argmax(scores))
    res = patch.resolution
    return MatchResult(x + sx[i] * res, y + sy[i] * res, float(thetas[ai[i]]),
                       float(scores[i]) / max(n, 1), evaluated)
