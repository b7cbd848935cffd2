"""Levenberg-Marquardt pose refinement on the smoothed likelihood field.

Minimises ``sum_i (1 - L(T(x, y, theta) p_i))^2`` over the pose, with ``L`` interpolated
bilinearly between cell centres and its analytic gradient (the scan-to-map step of
Kohlbrecher et al., "A Flexible and Scalable SLAM System with Full 3D Motion Estimation"
(Hector SLAM), with LM damping instead of plain Gauss-Newton). Sub-cell, sub-step accurate;
converges from within about two sigma of the likelihood field, which the correlative
search guarantees. The thesis's "levmarq" option, done on a smooth map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .likelihood import LikelihoodPatch


@dataclass(frozen=True)
class RefineResult:
    """Refined pose [m, m, rad, map frame]; score = mean likelihood (0..1); iterations done."""

    x: float
    y: float
    theta: float
    score: float
    iterations: int


def sample(patch: LikelihoodPatch, wx: np.ndarray, wy: np.ndarray,
           extra_var_m2: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Field value and gradient (d/dx, d/dy per metre) at map-frame points.

    ``exp(-d^2 / 2 sigma^2)`` with d the distance to the nearest wall point of the point's
    cell (exact, not interpolated); ``sigma^2 = patch.sigma_m^2 + extra_var_m2`` (per point: the
    range noise of far returns widens their Gaussian); falls back to bilinear interpolation of ``patch.data``
    for a patch without wall points. Points outside the patch or far from walls read 0.
    """
    if patch.labels is None:
        return _sample_bilinear(patch, wx, wy)
    h, w = patch.data.shape
    fr, fc = patch.to_patch(wx, wy)
    i = np.clip(fr.astype(np.int64), 0, h - 1)     # outside: a border pixel, whose wall is far
    j = np.clip(fc.astype(np.int64), 0, w - 1)
    g = patch.wall_rows(i * w + j)
    dr = fr - g[:, 0]
    dc = fc - g[:, 1]
    line = g[:, 4]
    d_line = dr * g[:, 2] + dc * g[:, 3]
    # point-to-line where the wall is line-like, else point-to-point; gradient of d^2 / 2
    d2 = line * (d_line * d_line) + (1.0 - line) * (dr * dr + dc * dc)
    g_r = line * (d_line * g[:, 2]) + (1.0 - line) * dr
    g_c = line * (d_line * g[:, 3]) + (1.0 - line) * dc
    res = patch.resolution
    s2 = (patch.sigma_m ** 2 + extra_var_m2) / res ** 2
    val = np.exp(np.maximum(-0.5 * d2 / s2, -50.0))
    f = -val / (s2 * res)
    return val, f * g_c, f * g_r


def _sample_bilinear(patch: LikelihoodPatch, wx: np.ndarray, wy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear value and gradient of ``patch.data`` (cell centres at +0.5)."""
    data = patch.data
    h, w = data.shape
    fr, fc = patch.to_patch(wx, wy)
    v = fr - 0.5
    u = fc - 0.5
    i0 = np.floor(v).astype(np.int64)
    j0 = np.floor(u).astype(np.int64)
    fy = v - i0
    fx = u - j0
    inside = (i0 >= 0) & (i0 < h - 1) & (j0 >= 0) & (j0 < w - 1)
    k = np.where(inside, i0 * w + j0, 0)
    flat = data.ravel()
    m00 = flat.take(k)
    m01 = flat.take(k + 1)
    m10 = flat.take(k + w)
    m11 = flat.take(k + w + 1)
    a = m00 + fx * (m01 - m00)
    b = m10 + fx * (m11 - m10)
    val = np.where(inside, a + fy * (b - a), 0.0)
    gx = np.where(inside, ((1 - fy) * (m01 - m00) + fy * (m11 - m10)) / patch.resolution, 0.0)
    gy = np.where(inside, (b - a) / patch.resolution, 0.0)
    return val, gx, gy


def score_at(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float,
             extra_var_m2: np.ndarray | float = 0.0) -> float:
    """Mean bilinear likelihood (0..1) of robot-frame ``points`` at the pose."""
    c, s = math.cos(theta), math.sin(theta)
    wx = c * points[:, 0] - s * points[:, 1] + x
    wy = s * points[:, 0] + c * points[:, 1] + y
    return float(sample(patch, wx, wy, extra_var_m2)[0].mean()) if len(points) else 0.0


def refine_lm(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float, *,
              iterations: int = 12, tol_m: float = 5e-4, tol_rad: float = 5e-5,
              extra_var_m2: np.ndarray | float = 0.0) -> RefineResult:
    """Refine (x, y, theta) so the robot-frame ``points`` (N, 2) best fit the field.

    ``extra_var_m2``: per-point measurement variance [m^2] added to the field's (range noise).
    Stops when a step moves less than ``tol_m`` / ``tol_rad`` (0.5 mm / 0.003 deg: far below the
    5 cm cell and the 5 mm range noise, and it saves a third of the evaluations).
    """
    px = points[:, 0]
    py = points[:, 1]
    pose = np.array([x, y, theta], np.float64)
    lam = 1e-3

    def evaluate(p: np.ndarray):
        c, s = math.cos(p[2]), math.sin(p[2])
        wx = c * px - s * py + p[0]
        wy = s * px + c * py + p[1]
        val, gx, gy = sample(patch, wx, wy, extra_var_m2)
        r = 1.0 - val
        # d(world point)/d theta = (-(s px + c py), c px - s py) = (-(wy - y), wx - x)
        jt = gx * (p[1] - wy) + gy * (wx - p[0])
        return r, gx, gy, jt, float(r @ r)

    r, gx, gy, jt, cost = evaluate(pose)
    done = 0
    for done in range(1, iterations + 1):
        # J = -[gx, gy, jt]; H = J^T J; g = J^T r
        J = np.stack([gx, gy, jt])
        H = J @ J.T
        g = -(J @ r)
        step_ok = False
        for _ in range(6):
            A = H + lam * np.diag(np.diag(H) + 1e-9)
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            cand = pose + delta
            r2, gx2, gy2, jt2, cost2 = evaluate(cand)
            if cost2 < cost:
                pose, r, gx, gy, jt, cost = cand, r2, gx2, gy2, jt2, cost2
                lam = max(lam * 0.3, 1e-7)
                step_ok = True
                break
            lam *= 10.0
        if not step_ok or (math.hypot(delta[0], delta[1]) < tol_m and abs(delta[2]) < tol_rad):
            break
    score = float(1.0 - r.mean()) if len(r) else 0.0
    return RefineResult(float(pose[0]), float(pose[1]), float(pose[2]), score, done)
