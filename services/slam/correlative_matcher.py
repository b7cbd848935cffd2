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

Prior cost (Cartographer's real-time correlative matcher, translation_delta_cost_weight /
rotation_delta_cost_weight): with weights > 0 every candidate's score is multiplied by
``exp(-(wt (d / sigma_xy)^2 + wr (dtheta / sigma_theta)^2) / 2)``, d and dtheta its offset from
the prediction (the window centre); a block's factor uses its translation nearest the centre,
so the pyramid bound stays an upper bound. The returned ``score`` is the raw mean likelihood.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.jit import bind_compiled, compile_kernel, lazy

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
    k = _kernels() if _ready and points.dtype == np.float64 and points.ndim == 2 else None
    if k is not None:       # the same operations per element, in one compiled loop
        rows = np.empty((len(thetas), len(points)), np.int64)
        cols = np.empty((len(thetas), len(points)), np.int64)
        k[3](np.cos(thetas), np.sin(thetas), np.ascontiguousarray(points), float(x), float(y),
             float(patch.origin_x), float(patch.origin_y), float(patch.resolution), patch.r0, patch.c0, rows, cols)
        return rows, cols
    c = np.cos(thetas)[:, None]
    s = np.sin(thetas)[:, None]
    px, py = points[None, :, 0], points[None, :, 1]
    wx = c * px - s * py + x
    wy = s * px + c * py + y
    fr, fc = patch.to_patch(wx, wy)
    return np.floor(fr).astype(np.int64), np.floor(fc).astype(np.int64)


def _cells_kernel(c, s, points, x, y, origin_x, origin_y, res, r0, c0, rows, cols):
    """``rotated_cells`` (numba): the numpy expression's operations, element by element."""
    n = points.shape[0]
    for a in range(c.shape[0]):
        ca = c[a]
        sa = s[a]
        for i in range(n):
            px = points[i, 0]
            py = points[i, 1]
            wx = ca * px - sa * py + x
            wy = sa * px + ca * py + y
            rows[a, i] = np.int64(math.floor((wy - origin_y) / res - r0))
            cols[a, i] = np.int64(math.floor((wx - origin_x) / res - c0))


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


def _score_kernel(level, rows, cols, ai, sx, sy, out):
    """``_score`` as one compiled loop (numba): no (candidates x points) temporaries. The sums
    are bit-identical to numpy's whatever the order: float32 field values >= ~1e-5 (the field
    is 0 beyond ~6 cells of a wall) summed in float64 are exact up to ~2^11 points.

    Candidates are taken in runs of up to 16 with the same angle (the top level's 9 blocks per
    angle, the 4 children of a block): each point's cell is read once per run and each candidate's
    sum still goes over the points in order; a run whose cells all lie inside ``level`` skips the
    clamping."""
    h, w = level.shape
    flat = level.ravel()
    n = rows.shape[1]
    m = ai.shape[0]
    acc = np.empty(16)
    off = np.empty(16, np.int64)
    k0 = 0
    while k0 < m:
        a = ai[k0]
        k1 = k0 + 1
        while k1 < m and k1 - k0 < 16 and ai[k1] == a:
            k1 += 1
        nk = k1 - k0
        ra = rows[a]
        ca = cols[a]
        rmin = ra[0]
        rmax = ra[0]
        cmin = ca[0]
        cmax = ca[0]
        for i in range(1, n):
            rmin = min(rmin, ra[i])
            rmax = max(rmax, ra[i])
            cmin = min(cmin, ca[i])
            cmax = max(cmax, ca[i])
        inside = True
        for j in range(nk):
            k = k0 + j
            acc[j] = 0.0
            off[j] = sy[k] * w + sx[k]
            if rmin + sy[k] < 0 or rmax + sy[k] >= h or cmin + sx[k] < 0 or cmax + sx[k] >= w:
                inside = False
        if inside and nk == 9:      # a top-level angle's 9 blocks: the sums in registers (same order)
            o0 = off[0]; o1 = off[1]; o2 = off[2]; o3 = off[3]; o4 = off[4]; o5 = off[5]; o6 = off[6]; o7 = off[7]
            o8 = off[8]
            s0 = 0.0; s1 = 0.0; s2 = 0.0; s3 = 0.0; s4 = 0.0; s5 = 0.0; s6 = 0.0; s7 = 0.0; s8 = 0.0
            for i in range(n):
                base = ra[i] * w + ca[i]
                s0 += np.float64(flat[base + o0]); s1 += np.float64(flat[base + o1]); s2 += np.float64(flat[base + o2])
                s3 += np.float64(flat[base + o3]); s4 += np.float64(flat[base + o4]); s5 += np.float64(flat[base + o5])
                s6 += np.float64(flat[base + o6]); s7 += np.float64(flat[base + o7]); s8 += np.float64(flat[base + o8])
            acc[0] = s0; acc[1] = s1; acc[2] = s2; acc[3] = s3; acc[4] = s4; acc[5] = s5; acc[6] = s6; acc[7] = s7
            acc[8] = s8
        elif inside and nk == 4:    # a block's 4 children
            o0 = off[0]; o1 = off[1]; o2 = off[2]; o3 = off[3]
            s0 = 0.0; s1 = 0.0; s2 = 0.0; s3 = 0.0
            for i in range(n):
                base = ra[i] * w + ca[i]
                s0 += np.float64(flat[base + o0]); s1 += np.float64(flat[base + o1])
                s2 += np.float64(flat[base + o2]); s3 += np.float64(flat[base + o3])
            acc[0] = s0; acc[1] = s1; acc[2] = s2; acc[3] = s3
        elif inside:
            for i in range(n):
                base = ra[i] * w + ca[i]
                for j in range(nk):
                    acc[j] += np.float64(flat[base + off[j]])
        else:
            for i in range(n):
                for j in range(nk):
                    r = ra[i] + sy[k0 + j]
                    c = ca[i] + sx[k0 + j]
                    r = 0 if r < 0 else (h - 1 if r >= h else r)
                    c = 0 if c < 0 else (w - 1 if c >= w else c)
                    acc[j] += np.float64(level[r, c])
        for j in range(nk):
            out[k0 + j] = acc[j]
        k0 = k1


def _level_kernel(level, rows, cols, ai, sx, sy, use_cost, kt, ang_cost, span, raw, scores):
    """One pyramid level of ``match_correlative``: raw = ``_score_kernel``; scores = raw x the prior
    cost factor (the same operations as the numpy path, element by element)."""
    _score_nb(level, rows, cols, ai, sx, sy, raw)
    for k in range(ai.shape[0]):
        if use_cost:
            x = sx[k]
            y = sy[k]
            nx = max(0, max(x, -(x + span)))
            ny = max(0, max(y, -(y + span)))
            scores[k] = raw[k] * math.exp(-(kt * (nx * nx + ny * ny) + ang_cost[ai[k]]))
        else:
            scores[k] = raw[k]


def _children_kernel(ai, sx, sy, best, half, wc, out_ai, out_sx, out_sy):
    """The 4 children of each kept block (``best`` order, then (0,0), (h,0), (0,h), (h,h)) that
    start inside the window, as the numpy path's repeat / tile / mask; returns their count."""
    m = 0
    for j in range(best.shape[0]):
        b = best[j]
        for d in range(4):
            x = sx[b] + (half if d == 1 or d == 3 else 0)
            y = sy[b] + (half if d >= 2 else 0)
            if x <= wc and y <= wc:
                out_ai[m] = ai[b]
                out_sx[m] = x
                out_sy[m] = y
                m += 1
    return m


_score_nb = _score_kernel   # rebound to the compiled version by _kernels


def _scorer():
    """The compiled ``_score_kernel`` (None without numba: numpy ``_score``)."""
    k = _kernels()
    return k[0] if k else None


def _compile_kernels():
    """(score, level, children, cells) kernels compiled, or None without numba."""
    if not bind_compiled(globals(), {"_score_nb": _score_kernel}, error_model="numpy"):  # _level_kernel calls it
        return None
    return (_score_nb, compile_kernel(_level_kernel, error_model="numpy"),
            compile_kernel(_children_kernel, error_model="numpy"), compile_kernel(_cells_kernel))


_kernels = lazy(_compile_kernels)


_ready = False      # the compiled path is used once warm_up() has run (bit-identical: numpy before)


def warm_up() -> None:
    """Compile / load from numba's cache the search kernels; from then on the search uses them."""
    global _ready
    k = _kernels()
    if k is not None:
        z = np.zeros(1, np.int64)
        lv = np.zeros((2, 2), np.float32)
        k[0](lv, np.zeros((1, 1), np.int64), np.zeros((1, 1), np.int64), z, z, z, np.zeros(1))
        top = z.copy()
        top.flags.writeable = False     # the cached top level's arrays (_top_candidates): their own signature
        for c in (z, top):              # (loaded from the cache on the first scan otherwise: ~20-45 ms in the loop)
            k[1](lv, np.zeros((1, 1), np.int64), np.zeros((1, 1), np.int64), c, c, c, True, 0.1, np.zeros(1), 1,
                 np.zeros(1), np.zeros(1))
            k[2](c, c, c, z, 1, 2, np.zeros(4, np.int64), np.zeros(4, np.int64), np.zeros(4, np.int64))
        k[3](np.ones(1), np.zeros(1), np.zeros((1, 2)), 0.0, 0.0, 0.0, 0.0, 0.05, 0, 0, np.zeros((1, 1), np.int64),
             np.zeros((1, 1), np.int64))
        _ready = True


def _score_fast(level: np.ndarray, rows: np.ndarray, cols: np.ndarray, ai: np.ndarray, sx: np.ndarray,
                sy: np.ndarray, kernel: str = "auto") -> np.ndarray:
    """``_score`` through the compiled kernel when allowed (kernel "auto"/"numba", float32 field)."""
    fn = _scorer() if _ready and kernel != "numpy" and level.dtype == np.float32 and rows.shape[1] <= 2048 else None
    if fn is None:
        return _score(level, rows, cols, ai, sx, sy)
    out = np.empty(len(ai))
    fn(level, rows, cols, ai, sx, sy, out)
    return out


_TOP: dict = {}      # (angles, wc, block) -> the top level's candidate arrays (read-only)


def _top_candidates(n_angles: int, wc: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angle index, sx, sy) of every top-level block, angle-major then sy then sx (np.meshgrid
    "ij" order); cached: the same few windows come back every scan."""
    key = (n_angles, wc, b)
    out = _TOP.get(key)
    if out is None:
        starts = np.arange(-wc, wc + 1, b)
        a_grid, sy_grid, sx_grid = np.meshgrid(np.arange(n_angles), starts, starts, indexing="ij")
        out = tuple(np.ascontiguousarray(g.ravel()) for g in (a_grid, sx_grid, sy_grid))
        for g in out:
            g.flags.writeable = False
        if len(_TOP) > 64:
            _TOP.clear()
        _TOP[key] = out
    return out


def match_correlative(patch: LikelihoodPatch, points: np.ndarray, x: float, y: float, theta: float, *,
                      linear_window_m: float, angular_window_rad: float, angle_step_rad: float,
                      levels: int = 3, keep: int = 8, sigma_xy_m: float = 1.0, sigma_theta_rad: float = 1.0,
                      translation_weight: float = 0.0, rotation_weight: float = 0.0,
                      kernel: str = "auto") -> MatchResult:
    """Best pose within +-linear_window_m (x and y) and +-angular_window_rad of (x, y, theta).

    ``points``: robot frame (N, 2) [m]. ``patch`` must cover the points over the window.
    ``sigma_*`` / ``*_weight``: the prior cost (module docstring; weights 0 = none).
    ``kernel``: "auto" / "numba" score with the compiled loop when numba is importable, "numpy"
    never imports numba (SlamOptions.refine_kernel; same scores either way).
    """
    n = len(points)
    ka = int(math.floor(angular_window_rad / angle_step_rad + 1e-9))
    thetas = theta + angle_step_rad * np.arange(-ka, ka + 1)
    rows, cols = rotated_cells(patch, points, x, y, thetas)
    wc = int(math.ceil(linear_window_m / patch.resolution - 1e-9))
    maps = patch.pyramid(levels)
    b = 1 << (levels - 1)
    ai, sx, sy = _top_candidates(len(thetas), wc, b)
    evaluated = 0
    res = patch.resolution
    use_cost = translation_weight > 0 or rotation_weight > 0
    kt = 0.0
    ang_cost = np.zeros(len(thetas))
    if use_cost:
        kt = 0.5 * translation_weight * (res / sigma_xy_m) ** 2       # per cell^2
        ang_cost = 0.5 * rotation_weight * ((thetas - theta) / sigma_theta_rad) ** 2
    compiled = _kernels() if _ready and kernel != "numpy" and maps[0].dtype == np.float32 and n <= 2048 else None
    if compiled is not None:        # the same steps, per level in two compiled loops
        _, level_fn, children_fn = compiled[:3]
        for h in range(levels - 1, -1, -1):
            raw = np.empty(len(ai))
            scores = np.empty(len(ai))
            level_fn(maps[h], rows, cols, ai, sx, sy, use_cost, kt, ang_cost, (1 << h) - 1, raw, scores)
            evaluated += len(ai)
            if h == 0:
                break
            best = np.argpartition(-scores, keep - 1)[:keep] if len(scores) > keep else np.arange(len(scores))
            out = np.empty((3, 4 * len(best)), np.int64)
            m = children_fn(ai, sx, sy, best, 1 << (h - 1), wc, out[0], out[1], out[2])
            ai, sx, sy = out[0, :m], out[1, :m], out[2, :m]
        i = int(np.argmax(scores))
        return MatchResult(x + sx[i] * res, y + sy[i] * res, float(thetas[ai[i]]), float(raw[i]) / max(n, 1), evaluated)
    for h in range(levels - 1, -1, -1):
        scores = _score_fast(maps[h], rows, cols, ai, sx, sy, kernel)
        evaluated += len(ai)
        if use_cost:
            span = (1 << h) - 1                       # the block covers offsets s .. s + span
            nx = np.maximum(0, np.maximum(sx, -(sx + span)))
            ny = np.maximum(0, np.maximum(sy, -(sy + span)))
            pen = np.exp(-(kt * (nx * nx + ny * ny) + ang_cost[ai]))
            raw = scores
            scores = scores * pen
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
    best = float(raw[i]) if use_cost else float(scores[i])
    return MatchResult(x + sx[i] * res, y + sy[i] * res, float(thetas[ai[i]]), best / max(n, 1), evaluated)
