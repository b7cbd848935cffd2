"""Levenberg-Marquardt pose refinement on the smoothed likelihood field.

Minimises ``sum_i (1 - L(T(x, y, theta) p_i))^2`` over the pose, with ``L`` interpolated
bilinearly between cell centres and its analytic gradient (the scan-to-map step of
Kohlbrecher et al., "A Flexible and Scalable SLAM System with Full 3D Motion Estimation"
(Hector SLAM), with LM damping instead of plain Gauss-Newton). Sub-cell, sub-step accurate;
converges from within about two sigma of the likelihood field, which the correlative
search guarantees. The thesis's "levmarq" option, done on a smooth map.

Kernels: one evaluation (field value and gradient at every point, then cost, J^T J and
J^T r) runs in a numba-compiled loop when numba is importable (no N-sized temporaries;
~same result as the numpy path, which stays as the fallback and the tests' reference).
Wall lines are still fitted lazily, by the kernel itself for the cells its points reach
(bit-identical to ``likelihood._wall_lines``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.jit import bind_compiled, compile_kernel, lazy, numba_error

from .likelihood import LikelihoodPatch


@dataclass(frozen=True)
class RefineResult:
    """Refined pose [m, m, rad, map frame]; score = mean likelihood (0..1); iterations done;
    cost (sum of squared residuals, prior included) and the Gauss-Newton Hessian J^T J (3x3,
    order x, y, theta; prior weights included) at the result: the match's information."""

    x: float
    y: float
    theta: float
    score: float
    iterations: int
    cost: float = 0.0
    hessian: np.ndarray | None = None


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
    """Mean bilinear likelihood (0..1) of robot-frame ``points`` at the pose.

    Once the LM kernels are loaded (``warm_up``), a patch with wall labels and no extra variance
    is scored by the compiled ``_score_kernel`` (bit-identical: same operations, numpy's pairwise
    sum)."""
    if (_numba_score is not None and patch.labels is not None and 0 < len(points) <= 8192
            and isinstance(extra_var_m2, float) and extra_var_m2 == 0.0):
        h, w = patch.data.shape
        if patch._occ_ctx is not None:
            occ, z, zr, zc, oy, ox = patch._occ_ctx
            occ, oy, ox = occ.reshape(-1), oy.reshape(-1), ox.reshape(-1)
        else:
            z = zr = zc = np.zeros(1, np.int64)
            occ, oy, ox = np.zeros(1, np.uint8), np.zeros(1, np.float32), np.zeros(1, np.float32)
        pts = points if points.dtype == np.float64 else points.astype(np.float64)
        s2 = (patch.sigma_m ** 2 + extra_var_m2) / patch.resolution ** 2
        total = _numba_score(pts, float(x), float(y), float(theta), patch.labels, patch._lines, patch._done, h, w,
                             patch.r0, patch.c0, float(patch.origin_x), float(patch.origin_y),
                             float(patch.resolution), s2, occ, z, zr, zc, oy, ox, np.zeros((5, 25)),
                             np.empty(len(points)))
        return float(total / len(points))
    c, s = math.cos(theta), math.sin(theta)
    wx = c * points[:, 0] - s * points[:, 1] + x
    wy = s * points[:, 0] + c * points[:, 1] + y
    return float(sample(patch, wx, wy, extra_var_m2)[0].mean()) if len(points) else 0.0


def _sum25(a):
    """Sum of a[0:25] in numpy's order for a row reduction (first element + 8-way pairwise of the
    rest), so the compiled wall-line fit matches ``likelihood._wall_lines`` bit for bit."""
    r0 = a[1]; r1 = a[2]; r2 = a[3]; r3 = a[4]; r4 = a[5]; r5 = a[6]; r6 = a[7]; r7 = a[8]
    for i in range(9, 25, 8):
        r0 += a[i]; r1 += a[i + 1]; r2 += a[i + 2]; r3 += a[i + 3]
        r4 += a[i + 4]; r5 += a[i + 5]; r6 += a[i + 6]; r7 += a[i + 7]
    return a[0] + (((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)))


def _fit_line(lab, occ, h, w, z, zr, zc, oy, ox, lines, tmp):
    """``likelihood._wall_lines`` for one occupied cell ``lab`` (5x5 window), written to lines[lab].

    occ, oy, ox: the patch's flattened occupancy / sub-cell offsets; tmp: (5, 25) float64 scratch.
    """
    py = tmp[0]; px = tmp[1]; dy = tmp[2]; dx = tmp[3]; m = tmp[4]
    zr_ = zr[lab]; zc_ = zc[lab]
    n = 0; t = 0
    for a in range(-2, 3):
        for b in range(-2, 3):
            rr = zr_ + a; cc = zc_ + b
            if rr >= 0 and rr < h and cc >= 0 and cc < w and occ[rr * w + cc] > 0:
                kk = rr * w + cc
                m[t] = 1.0; py[t] = a + np.float64(oy[kk]); px[t] = b + np.float64(ox[kk]); n += 1
            else:
                m[t] = 0.0; py[t] = 0.0; px[t] = 0.0
            t += 1
    my = _sum25_nb(py) / n
    mx = _sum25_nb(px) / n
    for t in range(25):
        dy[t] = py[t] - my if m[t] > 0.0 else 0.0
        dx[t] = px[t] - mx if m[t] > 0.0 else 0.0
    for t in range(25):
        py[t] = dy[t] * dy[t]; px[t] = dx[t] * dx[t]; m[t] = dx[t] * dy[t]
    cyy = _sum25_nb(py); cxx = _sum25_nb(px); cxy = _sum25_nb(m)
    phi = 0.5 * math.atan2(2 * cxy, cxx - cyy)
    tr = cxx + cyy
    lam_min = 0.5 * (tr - math.sqrt((cxx - cyy) ** 2 + 4 * cxy * cxy))
    if n >= 3 and lam_min < 0.05 * tr:
        lines[lab, 0] = zr_ + my; lines[lab, 1] = zc_ + mx
        lines[lab, 2] = math.cos(phi); lines[lab, 3] = -math.sin(phi); lines[lab, 4] = 1.0
    else:
        zk = z[lab]
        lines[lab, 0] = zr_ + np.float64(oy[zk]); lines[lab, 1] = zc_ + np.float64(ox[zk])
        lines[lab, 2] = 0.0; lines[lab, 3] = 0.0; lines[lab, 4] = 0.0


_sum25_nb = _sum25          # rebound to the compiled versions by _get_numba_kernel
_fit_line_nb = _fit_line


def _point_scales(var, sigma2, res, s2k, s2r):
    """Each point's ``s2 = (sigma2 + var) / res^2`` and ``s2 * res`` (``_eval_points``'s per-point
    constants: the same operations as inside its loop, done once per LM run instead of per evaluation)."""
    res2 = res * res
    for k in range(var.shape[0]):
        s2k[k] = (sigma2 + var[k]) / res2
        s2r[k] = s2k[k] * res


def _eval_kernel(px, py, var, x, y, theta, labels, lines, done, h, w, r0, c0, origin_x, origin_y,
                 res, sigma2, out, occ, z, zr, zc, oy, ox, tmp):
    """One LM evaluation at pose (x, y, theta) (numba-compiled; same maths as ``sample``).

    Writes out[0] = cost (sum r^2), out[1] = sum r, out[2:11] = J^T J (row-major 3x3),
    out[11:14] = -(J^T r) with J rows (gx, gy, jt) and r = 1 - L. Wall lines not fitted yet
    are fitted on the way (``_fit_line``, bit-identical to ``likelihood._wall_lines``; occ ..
    ox: the patch's ``_occ_ctx``, flattened). Returns the number of lines fitted.
    """
    s2k = np.empty(px.shape[0])
    s2r = np.empty(px.shape[0])
    _point_scales_nb(var, sigma2, res, s2k, s2r)
    return _eval_points_nb(px, py, s2k, s2r, x, y, theta, labels, lines, done, h, w, r0, c0, origin_x, origin_y,
                           res, out, occ, z, zr, zc, oy, ox, tmp)


def _eval_points(px, py, s2k, s2r, x, y, theta, labels, lines, done, h, w, r0, c0, origin_x, origin_y,
                 res, out, occ, z, zr, zc, oy, ox, tmp):
    """``_eval_kernel`` with the per-point constants given (``_point_scales``)."""
    c = math.cos(theta)
    s = math.sin(theta)
    n = px.shape[0]
    nfit = 0
    cost = 0.0; sr = 0.0
    h00 = 0.0; h01 = 0.0; h02 = 0.0; h11 = 0.0; h12 = 0.0; h22 = 0.0
    g0 = 0.0; g1 = 0.0; g2 = 0.0
    # three passes (geometry, exp, sums): no accumulator lives across the exp calls (the same
    # operations in the same order as one pass; ~15 % faster)
    buf = np.empty((5, n))
    ev = buf[0]; gcs = buf[1]; grs = buf[2]; wxs = buf[3]; wys = buf[4]
    for k in range(n):
        wx = c * px[k] - s * py[k] + x
        wy = s * px[k] + c * py[k] + y
        fr = (wy - origin_y) / res - r0
        fc = (wx - origin_x) / res - c0
        i = h - 1 if fr >= h else (int(fr) if fr > 0.0 else 0)   # outside: a border pixel
        j = w - 1 if fc >= w else (int(fc) if fc > 0.0 else 0)
        lab = labels[i * w + j]
        if lab < 0:
            lab = lines.shape[0] - 1
        if not done[lab]:
            _fit_line_nb(lab, occ, h, w, z, zr, zc, oy, ox, lines, tmp)
            done[lab] = True
            nfit += 1
        gr = np.float64(lines[lab, 0]); gc = np.float64(lines[lab, 1])
        nr = np.float64(lines[lab, 2]); nc = np.float64(lines[lab, 3]); line = np.float64(lines[lab, 4])
        dr = fr - gr
        dc = fc - gc
        d_line = dr * nr + dc * nc
        d2 = line * (d_line * d_line) + (1.0 - line) * (dr * dr + dc * dc)
        grs[k] = line * (d_line * nr) + (1.0 - line) * dr
        gcs[k] = line * (d_line * nc) + (1.0 - line) * dc
        e = -0.5 * d2 / s2k[k]
        ev[k] = e if e > -50.0 else -50.0
        wxs[k] = wx
        wys[k] = wy
    for k in range(n):
        ev[k] = math.exp(ev[k])
    for k in range(n):
        val = ev[k]
        wx = wxs[k]
        wy = wys[k]
        f = -val / s2r[k]
        gx = f * gcs[k]
        gy = f * grs[k]
        r = 1.0 - val
        jt = gx * (y - wy) + gy * (wx - x)
        cost += r * r
        sr += r
        h00 += gx * gx; h01 += gx * gy; h02 += gx * jt
        h11 += gy * gy; h12 += gy * jt; h22 += jt * jt
        g0 -= gx * r; g1 -= gy * r; g2 -= jt * r
    out[0] = cost; out[1] = sr
    out[2] = h00; out[3] = h01; out[4] = h02
    out[5] = h01; out[6] = h11; out[7] = h12
    out[8] = h02; out[9] = h12; out[10] = h22
    out[11] = g0; out[12] = g1; out[13] = g2
    return nfit


def _pairwise_block(a, lo, n):
    """numpy's pairwise-sum leaf (n <= 128): 8 accumulators, then the rest in order."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0 = a[lo]; r1 = a[lo + 1]; r2 = a[lo + 2]; r3 = a[lo + 3]
    r4 = a[lo + 4]; r5 = a[lo + 5]; r6 = a[lo + 6]; r7 = a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]; r1 += a[lo + i + 1]; r2 += a[lo + i + 2]; r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]; r5 += a[lo + i + 5]; r6 += a[lo + i + 6]; r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


def _pairwise_sum(a, lo, n):
    """numpy's pairwise sum of float64 a[lo:lo + n] (``numpy/_core/src/umath/loops_utils.h.src``:
    leaves of <= 128 elements, halves rounded to multiples of 8 above), its recursion unrolled
    onto a small stack (numba's cache does not handle recursive functions)."""
    if n <= 128:
        return _pairwise_block_nb(a, lo, n)
    st_lo = np.empty(64, np.int64)
    st_n = np.empty(64, np.int64)
    st_phase = np.zeros(64, np.int64)
    st_left = np.empty(64)
    top = 0
    st_lo[0] = lo
    st_n[0] = n
    ret = 0.0
    while top >= 0:
        m = st_n[top]
        if m <= 128:
            ret = _pairwise_block_nb(a, st_lo[top], m)
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if st_phase[top] == 0:            # left half first
            st_phase[top] = 1
            st_lo[top + 1] = st_lo[top]
            st_n[top + 1] = n2
            st_phase[top + 1] = 0
            top += 1
        elif st_phase[top] == 1:          # left done: keep it, then the right half
            st_left[top] = ret
            st_phase[top] = 2
            st_lo[top + 1] = st_lo[top] + n2
            st_n[top + 1] = m - n2
            st_phase[top + 1] = 0
            top += 1
        else:
            ret = st_left[top] + ret
            top -= 1
    return ret


def _score_kernel(pts, x, y, theta, labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, s2,
                  occ, z, zr, zc, oy, ox, tmp, vals):
    """Sum of ``sample``'s field values at robot-frame ``pts`` (N >= 1) placed at the pose, in
    numpy's order (``vals.sum()`` of a 1-D array: its pairwise sum); fits
    missing wall lines on the way as ``_eval_kernel``. s2: (sigma^2 + 0) / res^2."""
    c = math.cos(theta)
    s = math.sin(theta)
    n = pts.shape[0]
    for k in range(n):
        wx = c * pts[k, 0] - s * pts[k, 1] + x
        wy = s * pts[k, 0] + c * pts[k, 1] + y
        fr = (wy - origin_y) / res - r0
        fc = (wx - origin_x) / res - c0
        i = h - 1 if fr >= h else (int(fr) if fr > 0.0 else 0)
        j = w - 1 if fc >= w else (int(fc) if fc > 0.0 else 0)
        lab = labels[i * w + j]
        if lab < 0:
            lab = lines.shape[0] - 1
        if not done[lab]:
            _fit_line_nb(lab, occ, h, w, z, zr, zc, oy, ox, lines, tmp)
            done[lab] = True
        gr = np.float64(lines[lab, 0]); gc = np.float64(lines[lab, 1])
        nr = np.float64(lines[lab, 2]); nc = np.float64(lines[lab, 3]); line = np.float64(lines[lab, 4])
        dr = fr - gr
        dc = fc - gc
        d_line = dr * nr + dc * nc
        d2 = line * (d_line * d_line) + (1.0 - line) * (dr * dr + dc * dc)
        e = -0.5 * d2 / s2
        vals[k] = math.exp(e if e > -50.0 else -50.0)
    return _pairwise_sum_nb(vals, 0, n)


def _solve3(a, b, out):
    """Solve the 3x3 system a x = b (Gaussian elimination, partial pivoting) into out; a and b
    are overwritten. Returns False for a singular matrix (an exactly zero pivot, as LAPACK)."""
    for k in range(3):
        p = k
        for i in range(k + 1, 3):
            if abs(a[i, k]) > abs(a[p, k]):
                p = i
        if a[p, k] == 0.0:
            return False
        if p != k:
            for j in range(3):
                t = a[k, j]; a[k, j] = a[p, j]; a[p, j] = t
            t = b[k]; b[k] = b[p]; b[p] = t
        inv = 1.0 / a[k, k]
        for i in range(k + 1, 3):
            f = a[i, k] * inv
            for j in range(k + 1, 3):
                a[i, j] -= f * a[k, j]
            b[i] -= f * b[k]
    for k in range(2, -1, -1):
        v = b[k]
        for j in range(k + 1, 3):
            v -= a[k, j] * out[j]
        out[k] = v / a[k, k]
    return True


def _eval_prior(px, py, s2k, s2r, p, pw, use_prior, p0, ev_out, hg, labels, lines, done, h, w, r0, c0,
                origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp):
    """``_eval_points`` at pose p plus the prior residuals (as ``_with_prior``); hg[0:9] = J^T J,
    hg[9:12] = -(J^T r); returns (cost, sum r)."""
    _eval_points_nb(px, py, s2k, s2r, p[0], p[1], p[2], labels, lines, done, h, w, r0, c0, origin_x, origin_y, res,
                    ev_out, occ, z, zr, zc, oy, ox, tmp)
    cost = ev_out[0]
    for k in range(9):
        hg[k] = ev_out[2 + k]
    for k in range(3):
        hg[9 + k] = ev_out[11 + k]
    if use_prior:
        d0 = p[0] - p0[0]; d1 = p[1] - p0[1]; d2 = p[2] - p0[2]
        d2 = math.atan2(math.sin(d2), math.cos(d2))
        cost += pw[0] * (d0 * d0) + pw[1] * (d1 * d1) + pw[2] * (d2 * d2)
        hg[0] += pw[0]; hg[4] += pw[1]; hg[8] += pw[2]
        hg[9] += pw[0] * d0; hg[10] += pw[1] * d1; hg[11] += pw[2] * d2
    return cost, ev_out[1]


def _lm_kernel(px, py, var, x, y, theta, iterations, tol_m, tol_rad, p0, pw, use_prior, result,
               labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, sigma2, occ, z, zr, zc, oy, ox, tmp):
    """``_lm`` with ``_CompiledEval`` (+ ``_with_prior``) in one compiled loop: no Python per
    evaluation. result <- [x, y, theta, sum r, iterations, cost, J^T J (9)]."""
    s2k = np.empty(px.shape[0])
    s2r = np.empty(px.shape[0])
    _point_scales_nb(var, sigma2, res, s2k, s2r)
    _lm_loop_nb(px, py, s2k, s2r, x, y, theta, iterations, tol_m, tol_rad, p0, pw, use_prior, result,
                labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp)


def _lm_loop(px, py, s2k, s2r, x, y, theta, iterations, tol_m, tol_rad, p0, pw, use_prior, result,
             labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp):
    """``_lm_kernel``'s loop on the per-point constants (``_point_scales``)."""
    ev_out = np.zeros(14)
    hg = np.zeros(12)
    hg2 = np.zeros(12)
    a = np.zeros((3, 3))
    b = np.zeros(3)
    delta = np.zeros(3)
    pose = np.empty(3)
    cand = np.empty(3)
    pose[0] = x; pose[1] = y; pose[2] = theta
    lam = 1e-3
    cost, sr = _eval_prior_nb(px, py, s2k, s2r, pose, pw, use_prior, p0, ev_out, hg, labels, lines, done, h, w, r0,
                              c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp)
    it = 0
    for it in range(1, iterations + 1):
        step_ok = False
        for _ in range(6):
            for i in range(3):
                for j in range(3):
                    a[i, j] = hg[3 * i + j]
                a[i, i] = hg[4 * i] + lam * (hg[4 * i] + 1e-9)
                b[i] = hg[9 + i]
            if not _solve3_nb(a, b, delta):
                lam *= 10.0
                continue
            for i in range(3):
                delta[i] = -delta[i]
                cand[i] = pose[i] + delta[i]
            cost2, sr2 = _eval_prior_nb(px, py, s2k, s2r, cand, pw, use_prior, p0, ev_out, hg2, labels, lines, done,
                                        h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp)
            if cost2 < cost:
                for i in range(3):
                    pose[i] = cand[i]
                for i in range(12):
                    hg[i] = hg2[i]
                cost = cost2; sr = sr2
                lam = max(lam * 0.3, 1e-7)
                step_ok = True
                break
            lam *= 10.0
        if not step_ok or (math.hypot(delta[0], delta[1]) < tol_m and abs(delta[2]) < tol_rad):
            break
    result[0] = pose[0]; result[1] = pose[1]; result[2] = pose[2]
    result[3] = sr; result[4] = it; result[5] = cost
    for k in range(9):
        result[6 + k] = hg[k]


def _two_stage_kernel(pts, var, x, y, theta, iterations, tol_m, tol_rad, p0, pw, use_prior, sigma2_a, sigma2_b,
                      score_s2, result, labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc,
                      oy, ox, tmp, vals):
    """``refine_two_stage`` compiled: ``_lm_kernel`` at sigma2_a, then at sigma2_b from its result
    (the same points, variances and prior), then ``_score_kernel`` (score_s2) at the final pose.
    result <- [x, y, theta, sum r, iterations, cost, J^T J (9)] of the second stage, then the
    final score's sum at result[15]."""
    n = pts.shape[0]
    px = np.empty(n)
    py = np.empty(n)
    for k in range(n):
        px[k] = pts[k, 0]
        py[k] = pts[k, 1]
    s2k = np.empty(n)
    s2r = np.empty(n)
    _point_scales_nb(var, sigma2_a, res, s2k, s2r)
    _lm_loop_nb(px, py, s2k, s2r, x, y, theta, iterations, tol_m, tol_rad, p0, pw, use_prior, result,
                labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp)
    _point_scales_nb(var, sigma2_b, res, s2k, s2r)
    _lm_loop_nb(px, py, s2k, s2r, result[0], result[1], result[2], iterations, tol_m, tol_rad, p0, pw, use_prior,
                result, labels, lines, done, h, w, r0, c0, origin_x, origin_y, res, occ, z, zr, zc, oy, ox, tmp)
    result[15] = _score_nb(pts, result[0], result[1], result[2], labels, lines, done, h, w, r0, c0, origin_x,
                           origin_y, res, score_s2, occ, z, zr, zc, oy, ox, tmp, vals)


_numba_lm = None
_numba_two_stage = None     # the compiled _two_stage_kernel (refine_two_stage uses it once loaded)
_numba_score = None         # the compiled _score_kernel (score_at uses it once loaded)
_score_nb = _score_kernel
_point_scales_nb = _point_scales
_eval_points_nb = _eval_points
_lm_loop_nb = _lm_loop
_pairwise_sum_nb = _pairwise_sum
_pairwise_block_nb = _pairwise_block
_eval_nb = _eval_kernel     # rebound to the compiled versions by _get_numba_kernel
_eval_prior_nb = _eval_prior
_solve3_nb = _solve3


def _compile_kernels():
    """Compile (or load from numba's on-disk cache) the evaluation kernel and the kernels it and
    the LM loop call; the evaluation kernel, or None without numba."""
    global _numba_score, _numba_two_stage
    # the kernels call these module globals: bound to the compiled versions before they first run
    if not bind_compiled(globals(), {"_sum25_nb": _sum25, "_fit_line_nb": _fit_line, "_eval_nb": _eval_kernel,
                                     "_solve3_nb": _solve3, "_eval_prior_nb": _eval_prior, "_numba_lm": _lm_kernel,
                                     "_pairwise_block_nb": _pairwise_block, "_pairwise_sum_nb": _pairwise_sum,
                                     "_point_scales_nb": _point_scales, "_eval_points_nb": _eval_points,
                                     "_lm_loop_nb": _lm_loop, "_score_nb": _score_kernel}):
        return None
    two_stage = compile_kernel(_two_stage_kernel)
    _warm_score(_score_nb)
    _numba_score = _score_nb    # score_at uses it from now on
    _warm_two_stage(two_stage)
    _numba_two_stage = two_stage
    return _eval_nb


_get_numba_kernel = lazy(_compile_kernels)


def _warm_score(fn) -> None:
    """Compile / load ``_score_kernel`` (and the recursive pairwise sum) before score_at uses it."""
    occ = np.zeros(9, np.uint8)
    occ[4] = 1
    i1 = np.ones(1, np.int64)
    off = np.full(9, 0.5, np.float32)
    fn(np.zeros((200, 2)), 0.075, 0.075, 0.0, np.zeros(9, np.int64), np.zeros((2, 5), np.float32),
       np.array([False, True]), 3, 3, 0, 0, 0.0, 0.0, 0.05, 1.44, occ, 4 * i1, i1, i1, off, off, np.zeros((5, 25)),
       np.empty(200))


def _warm_two_stage(fn) -> None:
    """Compile / load ``_two_stage_kernel`` (the types refine_two_stage passes) before it is used."""
    occ = np.zeros(9, np.uint8)
    occ[4] = 1
    i1 = np.ones(1, np.int64)
    off = np.full(9, 0.5, np.float32)
    fn(np.zeros((3, 2)), np.zeros(3), 0.075, 0.075, 0.0, 2, 5e-4, 5e-5, np.zeros(3), np.ones(3), True, 0.0036,
       0.0002, 1.44, np.zeros(16), np.zeros(9, np.int64), np.zeros((2, 5), np.float32), np.array([False, True]),
       3, 3, 0, 0, 0.0, 0.0, 0.05, occ, 4 * i1, i1, i1, off, off, np.zeros((5, 25)), np.empty(3))


def refine_two_stage(patch: LikelihoodPatch, sharp_sigma_m: float, points: np.ndarray, x: float, y: float,
                     theta: float, *, iterations: int, extra_var_m2: np.ndarray, prior: tuple[float, float, float],
                     prior_weight: np.ndarray, tol_m: float = 5e-4,
                     tol_rad: float = 5e-5) -> tuple[float, float, float, float] | None:
    """``refine_lm`` on ``patch``, then on its field at ``sharp_sigma_m`` (a ``dataclasses.replace``
    of it sharing labels and wall lines) from that result, then ``score_at(patch)`` at the final
    pose, in one compiled call (bit-identical to those three calls with the numba kernels).
    Returns (x, y, theta, score), or None where that path does not apply (kernels not loaded
    yet, a patch without wall labels, a non-diagonal prior weight, no or > 8192 points): then
    make the three calls."""
    fn = _numba_two_stage
    n = len(points)
    if (fn is None or patch.labels is None or not 0 < n <= 8192 or points.dtype != np.float64
            or not isinstance(extra_var_m2, np.ndarray) or extra_var_m2.shape != (n,)
            or extra_var_m2.dtype != np.float64 or prior_weight.shape != (3,)):
        return None
    use_prior = prior is not None and any(w > 0 for w in prior_weight)
    p0 = np.array(prior if use_prior else (0.0, 0.0, 0.0), np.float64)
    pw = np.ascontiguousarray(prior_weight if use_prior else (0.0, 0.0, 0.0), np.float64)
    h, w = patch.data.shape
    if patch._occ_ctx is not None:
        occ, z, zr, zc, oy, ox = patch._occ_ctx
        occ, oy, ox = occ.reshape(-1), oy.reshape(-1), ox.reshape(-1)
    else:       # no occupied cell: every label is -1, nothing to fit
        z = zr = zc = np.zeros(1, np.int64)
        occ, oy, ox = np.zeros(1, np.uint8), np.zeros(1, np.float32), np.zeros(1, np.float32)
    # the scalars as refine_lm / score_at compute them (Python's ** is not always x * x)
    score_s2 = (patch.sigma_m ** 2 + 0.0) / patch.resolution ** 2
    out = np.empty(16)
    fn(np.ascontiguousarray(points), np.ascontiguousarray(extra_var_m2), float(x), float(y), float(theta),
       int(iterations), float(tol_m), float(tol_rad), p0, pw, use_prior, float(patch.sigma_m) ** 2,
       float(sharp_sigma_m) ** 2, score_s2, out, patch.labels, patch._lines, patch._done, h, w, patch.r0, patch.c0,
       float(patch.origin_x), float(patch.origin_y), float(patch.resolution), occ, z, zr, zc, oy, ox,
       np.zeros((5, 25)), np.empty(n))
    return float(out[0]), float(out[1]), float(out[2]), float(out[15] / n)


def warm_up() -> float:
    """Compile/load the numba evaluation kernel now; returns the seconds it took (0 without numba)."""
    import time  # noqa: PLC0415

    t0 = time.perf_counter()
    fn = _get_numba_kernel()
    if fn is None:
        return 0.0
    # a 3x3 patch with one occupied cell (label 0) whose line gets fitted: every code path
    occ = np.zeros(9, np.uint8)
    occ[4] = 1
    i1 = np.ones(1, np.int64)
    off = np.full(9, 0.5, np.float32)
    lines = np.zeros((2, 5), np.float32)
    done = np.array([False, True])
    fn(np.zeros(1), np.zeros(1), np.zeros(1), 0.075, 0.075, 0.0, np.zeros(9, np.int64), lines, done,
       3, 3, 0, 0, 0.0, 0.0, 0.05, 0.0036, np.zeros(14), occ, 4 * i1, i1, i1, off, off, np.zeros((5, 25)))
    done[0] = False
    _numba_lm(np.zeros(1), np.zeros(1), np.zeros(1), 0.075, 0.075, 0.0, 2, 5e-4, 5e-5, np.zeros(3), np.ones(3), True,
              np.zeros(15), np.zeros(9, np.int64), lines, done, 3, 3, 0, 0, 0.0, 0.0, 0.05, 0.0036, occ, 4 * i1, i1, i1,
              off, off, np.zeros((5, 25)))
    return time.perf_counter() - t0


class _CompiledEval:
    """``evaluate`` for refine_lm through the numba kernel: (cost, sum r, H, -J^T r)."""

    def __init__(self, fn, patch: LikelihoodPatch, points: np.ndarray, extra_var_m2) -> None:
        self.fn = fn
        self.n = len(points)
        self.patch = patch
        self.px = np.ascontiguousarray(points[:, 0], np.float64)
        self.py = np.ascontiguousarray(points[:, 1], np.float64)
        n = len(self.px)
        v = extra_var_m2
        if isinstance(v, np.ndarray) and v.shape == (n,) and v.dtype == np.float64 and v.flags.c_contiguous:
            self.var = v
        else:
            self.var = np.ascontiguousarray(np.broadcast_to(np.asarray(v, np.float64), (n,)))
        self.out = np.zeros(14)
        h, w = patch.data.shape
        if patch._occ_ctx is not None:
            occ, z, zr, zc, oy, ox = patch._occ_ctx
            ctx = (occ.reshape(-1), z, zr, zc, oy.reshape(-1), ox.reshape(-1))
        else:   # no occupied cell: every label is -1, nothing to fit
            e = np.zeros(1, np.int64)
            ctx = (np.zeros(1, np.uint8), e, e, e, np.zeros(1, np.float32), np.zeros(1, np.float32))
        self.args = (patch.labels, patch._lines, patch._done, h, w, patch.r0, patch.c0,
                     float(patch.origin_x), float(patch.origin_y), float(patch.resolution), float(patch.sigma_m) ** 2,
                     self.out, *ctx, np.zeros((5, 25)))

    def refine(self, x: float, y: float, theta: float, iterations: int, tol_m: float, tol_rad: float,
               prior, prior_weight) -> RefineResult:
        """The whole LM loop in the compiled ``_lm_kernel`` (same steps as ``_lm``)."""
        a = self.args
        use_prior = prior is not None and any(w > 0 for w in prior_weight)
        p0 = np.asarray(prior if use_prior else (0.0, 0.0, 0.0), np.float64)
        pw = np.asarray(prior_weight if use_prior else (0.0, 0.0, 0.0), np.float64)
        out = np.empty(15)
        _numba_lm(self.px, self.py, self.var, float(x), float(y), float(theta), int(iterations), float(tol_m),
                  float(tol_rad), p0, pw, use_prior, out, *a[:11], *a[12:])
        n = self.n
        score = float(1.0 - out[3] / n) if n else 0.0
        return RefineResult(float(out[0]), float(out[1]), float(out[2]), score, int(out[4]), float(out[5]),
                            out[6:15].reshape(3, 3).copy())

    def __call__(self, p: np.ndarray):
        self.fn(self.px, self.py, self.var, float(p[0]), float(p[1]), float(p[2]), *self.args)
        o = self.out
        return float(o[0]), float(o[1]), o[2:11].reshape(3, 3).copy(), o[11:14].copy()


def refine_lm(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float, *,
              iterations: int = 12, tol_m: float = 5e-4, tol_rad: float = 5e-5,
              extra_var_m2: np.ndarray | float = 0.0, kernel: str = "auto",
              prior: tuple[float, float, float] | None = None,
              prior_weight: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RefineResult:
    """Refine (x, y, theta) so the robot-frame ``points`` (N, 2) best fit the field.

    ``extra_var_m2``: per-point measurement variance [m^2] added to the field's (range noise).
    Stops when a step moves less than ``tol_m`` / ``tol_rad`` (0.5 mm / 0.003 deg: far below the
    5 cm cell and the 5 mm range noise, and it saves a third of the evaluations).
    ``kernel``: "auto" (numba when importable and the patch has wall lines), "numba" or "numpy".
    ``prior`` / ``prior_weight``: adds ``w_x (x - x0)^2 + w_y (y - y0)^2 + w_t (theta - theta0)^2``
    to the cost (Cartographer's Ceres translation / rotation weights; [1/m^2, 1/m^2, 1/rad^2],
    in units of the points' squared residuals); a 3x3 ``prior_weight`` W adds ``d^T W d``
    (d = pose - prior); the returned score stays the points' own.
    """
    if kernel not in ("auto", "numba", "numpy"):
        raise ValueError(f"kernel {kernel!r} unknown; use auto, numba or numpy")
    fn = _get_numba_kernel() if kernel != "numpy" and patch.labels is not None and len(points) else None
    if kernel == "numba" and fn is None:
        raise ValueError(f"kernel 'numba' unavailable: {numba_error() or 'patch without wall labels / no points'}")
    pw = np.asarray(prior_weight, np.float64)
    if fn is not None and pw.ndim == 1:  # the whole loop compiled (a diagonal prior weight)
        return _CompiledEval(fn, patch, points, extra_var_m2).refine(x, y, theta, iterations, tol_m, tol_rad,
                                                                     prior, pw)
    evaluate = _CompiledEval(fn, patch, points, extra_var_m2) if fn is not None else _numpy_eval(patch, points, extra_var_m2)
    if prior is not None and np.any(pw > 0):
        evaluate = _with_prior(evaluate, np.asarray(prior, np.float64), np.asarray(prior_weight, np.float64))
    return _lm(evaluate, len(points), x, y, theta, iterations, tol_m, tol_rad)


def _lm(evaluate, n: int, x: float, y: float, theta: float, iterations: int, tol_m: float,
        tol_rad: float) -> RefineResult:
    """The Levenberg-Marquardt loop; ``evaluate(pose) -> (cost, sum r, J^T J, -J^T r)``."""
    pose = np.array([x, y, theta], np.float64)
    lam = 1e-3
    cost, sr, H, g = evaluate(pose)
    done = 0
    for done in range(1, iterations + 1):
        step_ok = False
        for _ in range(6):
            A = H + lam * np.diag(np.diag(H) + 1e-9)
            try:
                delta = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            cand = pose + delta
            cost2, sr2, H2, g2 = evaluate(cand)
            if cost2 < cost:
                pose, cost, sr, H, g = cand, cost2, sr2, H2, g2
                lam = max(lam * 0.3, 1e-7)
                step_ok = True
                break
            lam *= 10.0
        if not step_ok or (math.hypot(delta[0], delta[1]) < tol_m and abs(delta[2]) < tol_rad):
            break
    score = float(1.0 - sr / n) if n else 0.0
    return RefineResult(float(pose[0]), float(pose[1]), float(pose[2]), score, done, float(cost), H)


def _with_prior(evaluate, p0: np.ndarray, w: np.ndarray):
    """``evaluate`` plus the quadratic prior cost d^T W d, d = p - p0 (angle wrapped); w: the
    diagonal of W (3,) or W itself (3, 3, symmetric)."""
    W = np.diag(w) if w.ndim == 1 else w

    def wrapped(p: np.ndarray):
        cost, sr, H, g = evaluate(p)
        d = p - p0
        d[2] = math.atan2(math.sin(d[2]), math.cos(d[2]))
        wd = W @ d
        return cost + float(d @ wd), sr, H + W, g + wd

    return wrapped


def _numpy_eval(patch: LikelihoodPatch, points: np.ndarray, extra_var_m2: np.ndarray | float):
    """The evaluation of ``_lm`` with numpy (the fallback and the tests' reference)."""
    px = points[:, 0]
    py = points[:, 1]

    def evaluate(p: np.ndarray):
        c, s = math.cos(p[2]), math.sin(p[2])
        wx = c * px - s * py + p[0]
        wy = s * px + c * py + p[1]
        val, gx, gy = sample(patch, wx, wy, extra_var_m2)
        r = 1.0 - val
        # d(world point)/d theta = (-(s px + c py), c px - s py) = (-(wy - y), wx - x)
        jt = gx * (p[1] - wy) + gy * (wx - p[0])
        J = np.stack([gx, gy, jt])  # the Jacobian of the residuals is -J
        return float(r @ r), float(r.sum()), J @ J.T, -(J @ r)

    return evaluate
