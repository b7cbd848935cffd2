"""Exact branch-and-bound correlative scan matcher (global relocalization, loop closure).

Method: W. Hess, D. Kohler, H. Rapp, D. Andor, "Real-Time Loop Closure in 2D LIDAR SLAM"
(ICRA 2016), section V.C, as implemented in Cartographer's
``mapping/internal/2d/scan_matching/fast_correlative_scan_matcher_2d.cc``:

- the likelihood map is quantised to 0..255 and, for each depth ``h`` (0 .. depth-1), a
  *precomputation grid* holds at cell (r, c) the max over the ``2^h x 2^h`` block of cells
  ``[r, r + 2^h) x [c, c + 2^h)`` - the score of a candidate at depth ``h`` read on that grid is
  an upper bound of the score of every integer translation of the block it stands for;
- the scan is rotated once per angle of the window (step ``acos(1 - r^2 / (2 d^2))`` for the
  scan's farthest point ``d``, resolution ``r``: the farthest point moves by at most one cell);
- candidates (rotation, translation block) start at the coarsest depth, are scored, and are
  expanded depth-first, best child first; a node whose bound does not beat the best leaf found
  so far (initially ``min_score``) is pruned. The bound never underestimates, so the result is
  the best pose of the discretised window - exactly what an exhaustive search over every
  rotation and cell offset returns (tested). Ties go to the lowest (rotation, dy, dx) index.

Compared with :mod:`services.slam.correlative_matcher` (a beam: fast but not exact, for small
tracking windows), this one is exact and stays fast on windows as large as the whole map,
which is what relocalization and loop closure need.

Frames and units: the likelihood grid's row 0 is the lowest y; cell (0, 0)'s outer corner is at
``(origin_x_m, origin_y_m)`` in the map frame; points are robot-frame metres (mount offset
already applied); poses are map-frame (x [m], y [m], theta [rad]).

The depth-first search runs in a numba kernel (:mod:`services.jit`); without numba a
vectorised level-by-level search with the same pruning rule gives the identical result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.jit import compile_kernel, numba_error

KERNELS = ("auto", "numba", "numpy")
_CHUNK = 4_000_000          # max gathered elements per numpy call (bounds temporary memory)


@dataclass(frozen=True)
class BnbResult:
    """Best pose of the window [m, m, rad, map frame]; score = mean likelihood (0..1) at the
    points; evaluated = candidates (all depths) scored."""

    x: float
    y: float
    theta: float
    score: float
    evaluated: int


def angular_step_rad(points_robot: np.ndarray, resolution_m: float) -> float:
    """Cartographer's rotation step: the farthest point moves by about one cell [rad]."""
    d = float(np.sqrt((points_robot * points_robot).sum(axis=1)).max()) if len(points_robot) else 0.0
    if d <= resolution_m:
        return math.pi / 4
    return math.acos(1.0 - resolution_m * resolution_m / (2.0 * d * d))


def window_angles(theta: float, window_theta_rad: float, step_rad: float) -> np.ndarray:
    """Rotations of the window: theta + k * step, |k * step| <= window; a window of pi or more
    is the full circle, split evenly (no angle twice)."""
    if window_theta_rad >= math.pi - 1e-9:
        count = max(1, int(math.ceil(2 * math.pi / step_rad - 1e-9)))
        step = 2 * math.pi / count
        k = np.arange(count) - count // 2
        return theta + step * k
    n = int(math.floor(window_theta_rad / step_rad + 1e-9))
    return theta + step_rad * np.arange(-n, n + 1)


def quantize(likelihood: np.ndarray) -> np.ndarray:
    """Likelihood 0..1 (NaN = 0) -> uint8 0..255 (Cartographer's precomputation grids are 8-bit)."""
    l = np.nan_to_num(np.asarray(likelihood, np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    return np.rint(np.clip(l, 0.0, 1.0) * 255.0).astype(np.uint8)


def precomputation_grids(q: np.ndarray, depth: int) -> np.ndarray:
    """(depth, H + 2P, W + 2P) uint8, P = 2^(depth-1): level h at padded (r, c) = max of the
    padded quantised map over [r, r + 2^h) x [c, c + 2^h) (zero outside the map)."""
    pad = 1 << (depth - 1)
    h, w = q.shape
    out = np.zeros((depth, h + 2 * pad, w + 2 * pad), np.uint8)
    out[0, pad:pad + h, pad:pad + w] = q
    for d in range(1, depth):
        half = 1 << (d - 1)
        prev = out[d - 1]
        cur = out[d]
        cur[...] = prev
        np.maximum(cur[:-half, :], prev[half:, :], out=cur[:-half, :])
        np.maximum(cur[:, :-half], cur[:, half:].copy(), out=cur[:, :-half])
    return out


# --- kernels ---------------------------------------------------------------------------------
def _node_score(grids, h, rows, cols, a, sx, sy):
    """Sum over points of grids[h] at (rows[a] + sy, cols[a] + sx), indices clipped (the padded
    border is zero, so clipping never raises a bound)."""
    hp = grids.shape[1]
    wp = grids.shape[2]
    n = rows.shape[1]
    s = 0
    for i in range(n):
        r = rows[a, i] + sy
        c = cols[a, i] + sx
        if r < 0:
            r = 0
        elif r >= hp:
            r = hp - 1
        if c < 0:
            c = 0
        elif c >= wp:
            c = wp - 1
        s += grids[h, r, c]
    return s


def _excluded(x0, y0, w, ex_x, ex_y, ex_r2):
    """True when every offset of the block [x0, x0 + w) x [y0, y0 + w) lies in one exclusion disc
    (centres ex_x, ex_y [cells, window offsets], squared radii ex_r2 [cells^2])."""
    for k in range(ex_x.shape[0]):
        dx = max(abs(x0 - ex_x[k]), abs(x0 + w - 1 - ex_x[k]))
        dy = max(abs(y0 - ex_y[k]), abs(y0 + w - 1 - ex_y[k]))
        if dx * dx + dy * dy <= ex_r2[k]:
            return True
    return False


def _flat_score(flat, base, idx, a, off):
    """``_node_score`` on the flattened, widely padded grids: sum over points of
    flat[base + idx[a, i] + off] (idx = padded row * width + col; base = level offset, off = sy *
    width + sx). No clipping: ``match`` uses it only when every index of the window lies inside."""
    n = idx.shape[1]
    s = 0
    for i in range(n):
        s += flat[base + idx[a, i] + off]
    return s


def _bound(grids, rows, cols, flat, level, wp, idx, h, a, sx, sy):
    """Score of node (rotation a, offset sx, sy) at depth h: on the flattened grids
    (``_flat_score``) when ``flat`` is not empty, else on the grids with clipping (``_node_score``)."""
    if flat.shape[0] > 0:
        return _flat_score_nb(flat, h * level, idx, a, sy * wp + sx)
    return _node_score_nb(grids, h, rows, cols, a, sx, sy)


def _bnb_kernel(grids, rows, cols, flat, level, wp, idx, top_a, top_sx, top_sy, top_key, depth_top, wc, nx, k_mul,
                best_key0, ex_x, ex_y, ex_r2):
    """Depth-first branch and bound, best child first. Top candidates come sorted by ascending
    key (the best is popped first). Offsets inside an exclusion disc are not results. Nodes are
    scored by ``_bound`` (the flattened grids when ``flat`` is not empty). Returns (best_key, a,
    sx, sy, evaluated); a = -1: none."""
    m = top_a.shape[0]
    cap = m + 4 * (depth_top + 2)
    sa = np.empty(cap, np.int64)
    ssx = np.empty(cap, np.int64)
    ssy = np.empty(cap, np.int64)
    sh = np.empty(cap, np.int64)
    sk = np.empty(cap, np.int64)
    for i in range(m):
        sa[i] = top_a[i]
        ssx[i] = top_sx[i]
        ssy[i] = top_sy[i]
        sh[i] = depth_top
        sk[i] = top_key[i]
    sp = m
    best_key = best_key0
    ba = -1
    bsx = 0
    bsy = 0
    evaluated = 0
    ca = np.empty(4, np.int64)
    csx = np.empty(4, np.int64)
    csy = np.empty(4, np.int64)
    ck = np.empty(4, np.int64)
    ny = nx
    while sp > 0:
        sp -= 1
        key = sk[sp]
        if key <= best_key:
            continue
        a = sa[sp]
        x0 = ssx[sp]
        y0 = ssy[sp]
        h = sh[sp]
        if _excluded_nb(x0, y0, 1 << h, ex_x, ex_y, ex_r2):
            continue
        if h == 0:
            best_key = key
            ba = a
            bsx = x0
            bsy = y0
            continue
        half = 1 << (h - 1)
        nc = 0
        for q in range(4):
            cx = x0 + half * (q & 1)
            cy = y0 + half * (q >> 1)
            if cx > wc or cy > wc:
                continue
            s = _bound_nb(grids, rows, cols, flat, level, wp, idx, h - 1, a, cx, cy)
            evaluated += 1
            kk = s * k_mul - ((a * ny + (cy + wc)) * nx + (cx + wc))
            if kk <= best_key:
                continue
            # insertion sort, ascending key
            j = nc
            while j > 0 and ck[j - 1] > kk:
                ca[j] = ca[j - 1]
                csx[j] = csx[j - 1]
                csy[j] = csy[j - 1]
                ck[j] = ck[j - 1]
                j -= 1
            ca[j] = a
            csx[j] = cx
            csy[j] = cy
            ck[j] = kk
            nc += 1
        for j in range(nc):
            sa[sp] = ca[j]
            ssx[sp] = csx[j]
            ssy[sp] = csy[j]
            sh[sp] = h - 1
            sk[sp] = ck[j]
            sp += 1
    return best_key, ba, bsx, bsy, evaluated


def _top_kernel(grids, rows, cols, flat, level, wp, idx, starts, depth_top):
    """Scores (A * S * S,) int64 of the coarsest candidates, order (a, sy, sx) (``_bound``)."""
    na = rows.shape[0]
    ns = starts.shape[0]
    out = np.empty(na * ns * ns, np.int64)
    k = 0
    for a in range(na):
        for iy in range(ns):
            for ix in range(ns):
                out[k] = _bound_nb(grids, rows, cols, flat, level, wp, idx, depth_top, a, starts[ix], starts[iy])
                k += 1
    return out


# the kernels call these module globals: the Python scorers, or their compiled versions once bound
_node_score_nb = _node_score
_flat_score_nb = _flat_score
_bound_nb = _bound
_excluded_nb = _excluded
_kernels: tuple | None = None
_NO_FLAT = np.zeros(0, np.uint8)            # "no flattened grids": the kernels clip on the grids
_NO_IDX = np.zeros((1, 1), np.int64)
FLAT_MAX_CELLS = 1 << 26       # widely padded grids (the kernels read them flat) up to this many cells per level


def _get_kernels():
    """(top, bnb) numba kernels, or None without numba (first call compiles or loads the cache)."""
    global _kernels, _node_score_nb, _excluded_nb, _flat_score_nb, _bound_nb
    if _kernels is None and numba_error() is None:
        node = compile_kernel(_node_score)
        if node is None:
            return None
        _node_score_nb = node      # bound before the kernels compile: they call the compiled ones
        _flat_score_nb = compile_kernel(_flat_score)
        _excluded_nb = compile_kernel(_excluded)
        _bound_nb = compile_kernel(_bound)
        _kernels = (compile_kernel(_top_kernel), compile_kernel(_bnb_kernel))
    return _kernels


def warm_up() -> float:
    """Compile/load the numba kernels now; seconds it took (0 without numba)."""
    import time  # noqa: PLC0415

    t0 = time.perf_counter()
    if _get_kernels() is None:
        return 0.0
    m = BranchAndBoundMatcher(np.ones((8, 8), np.float32), 0.1, 0.0, 0.0, depth=2, kernel="numba")
    m.match(np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]]), 0.4, 0.4, 0.0, 0.1, 0.1, 0.0, exclude=(0.4, 0.4, 0.05))
    return time.perf_counter() - t0


def _score_nodes(grids: np.ndarray, h: int, rows: np.ndarray, cols: np.ndarray, a: np.ndarray,
                 sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
    """numpy twin of the kernels' scorer: (M,) int64 sums for candidates (a, sx, sy) at depth h."""
    _, hp, wp = grids.shape
    level = grids[h].ravel()
    n = rows.shape[1]
    out = np.empty(len(a), np.int64)
    chunk = max(1, _CHUNK // max(n, 1))
    for s in range(0, len(a), chunk):
        aa = a[s:s + chunk]
        r = np.clip(rows[aa] + sy[s:s + chunk, None], 0, hp - 1)
        c = np.clip(cols[aa] + sx[s:s + chunk, None], 0, wp - 1)
        r *= wp
        r += c
        out[s:s + chunk] = level.take(r).sum(axis=1, dtype=np.int64)
    return out


class BranchAndBoundMatcher:
    """Exact branch-and-bound scan matcher on one fixed likelihood map (see the module doc).

    likelihood: f4[H, W] 0..1 (NaN = 0), row 0 = lowest y; resolution_m [m/cell]; the outer
    corner of cell (0, 0) is at (origin_x_m, origin_y_m) [m, map frame]. depth: number of
    precomputation grids (the coarsest candidate covers 2^(depth-1) x 2^(depth-1) cells;
    Cartographer's default 7). kernel: "auto" (numba when importable), "numba" or "numpy".
    The grids are computed once here; ``match`` may then be called for any window.
    """

    def __init__(self, likelihood: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float,
                 depth: int = 7, kernel: str = "auto") -> None:
        lik = np.asarray(likelihood)
        if lik.ndim != 2 or lik.shape[0] < 1 or lik.shape[1] < 1:
            raise ValueError(f"likelihood must be a non-empty 2-D array, got shape {lik.shape}")
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m must be > 0, got {resolution_m!r}")
        if not (math.isfinite(origin_x_m) and math.isfinite(origin_y_m)):
            raise ValueError("origin_x_m and origin_y_m must be finite")
        if not 1 <= int(depth) <= 12:
            raise ValueError(f"depth must be 1..12, got {depth!r}")
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if kernel == "numba" and _get_kernels() is None:
            raise ValueError(f"kernel 'numba' unavailable: {numba_error()}")
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_x_m)
        self.origin_y_m = float(origin_y_m)
        self.depth = int(depth)
        self.kernel = kernel
        self.quantized = quantize(lik)
        self.grids = precomputation_grids(self.quantized, self.depth)
        self.pad = 1 << (self.depth - 1)
        self._wide: tuple[int, np.ndarray] | None = None     # (extra padding E, flat grids padded by E)
        self._top_cache: tuple | None = None                  # (key, top scores) of the last window

    def _wide_grids(self, extra: int) -> tuple[int, np.ndarray] | None:
        """(E, the grids padded by E >= extra more zero cells on every side, flattened), or None
        when that would exceed FLAT_MAX_CELLS per level. Grown in steps of 64 cells, kept."""
        if self._wide is not None and self._wide[0] >= extra:
            return self._wide
        e = ((max(extra, 0) + 63) // 64) * 64
        d, hp, wp = self.grids.shape
        if (hp + 2 * e) * (wp + 2 * e) > FLAT_MAX_CELLS:
            return None
        wide = np.zeros((d, hp + 2 * e, wp + 2 * e), np.uint8)
        wide[:, e:e + hp, e:e + wp] = self.grids
        self._wide = (e, wide.reshape(-1))
        return self._wide

    @classmethod
    def from_probability(cls, prob: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float, *,
                         occupied_threshold: float = 0.65, sigma_m: float = 0.05, depth: int = 7,
                         kernel: str = "auto") -> "BranchAndBoundMatcher":
        """From an occupancy probability grid (0..1, NaN or < 0 = unknown; row 0 = lowest y).

        sigma_m > 0: the likelihood is ``exp(-d^2 / (2 sigma^2))`` of the distance d [m] to the
        nearest cell with prob >= occupied_threshold (a smooth field: scores degrade gracefully
        with small offsets). sigma_m = 0: the probability itself (unknown = 0), as Cartographer.
        """
        p = np.asarray(prob, np.float32)
        if p.ndim != 2:
            raise ValueError(f"prob must be a 2-D array, got shape {p.shape}")
        known = np.isfinite(p) & (p >= 0)
        if sigma_m <= 0:
            lik = np.where(known, np.clip(p, 0.0, 1.0), 0.0).astype(np.float32)
        else:
            occ = known & (p >= occupied_threshold)
            if not occ.any():
                lik = np.zeros(p.shape, np.float32)
            else:
                d = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)
                lik = np.exp(-0.5 * (d * (resolution_m / sigma_m)) ** 2).astype(np.float32)
        return cls(lik, resolution_m, origin_x_m, origin_y_m, depth=depth, kernel=kernel)

    # --- search ----------------------------------------------------------------------------
    def discretize(self, points_robot: np.ndarray, x: float, y: float, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Padded grid cells (rows, cols), each (A, N) int64, of the points at (x, y, thetas[a])."""
        c = np.cos(thetas)[:, None]
        s = np.sin(thetas)[:, None]
        px, py = points_robot[None, :, 0], points_robot[None, :, 1]
        inv = 1.0 / self.resolution_m
        rows = np.floor((s * px + c * py + (y - self.origin_y_m)) * inv).astype(np.int64) + self.pad
        cols = np.floor((c * px - s * py + (x - self.origin_x_m)) * inv).astype(np.int64) + self.pad
        return rows, cols

    def match(self, points_robot: np.ndarray, x: float, y: float, theta: float, window_xy_m: float,
              window_theta_rad: float, min_score: float, angle_step_rad: float | None = None,
              exclude=None) -> BnbResult | None:
        """The best pose (x + dx, y + dy, theta + dtheta), |dx|, |dy| <= window_xy_m (multiples of the
        resolution), |dtheta| <= window_theta_rad (multiples of the angular step; >= pi: the full
        circle), scored by the mean quantised likelihood at the points; None when no pose of the
        window scores >= min_score (0..1) or there are no finite points.

        exclude: (x, y, radius_m) map frame, or a sequence of them - poses within radius_m of (x, y)
        (any heading) are not results (the next-best hypotheses elsewhere, for an ambiguity test)."""
        pts = np.asarray(points_robot, np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        n = len(pts)
        for name, v in (("x", x), ("y", y), ("theta", theta), ("window_xy_m", window_xy_m),
                        ("window_theta_rad", window_theta_rad), ("min_score", min_score)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if window_xy_m < 0 or window_theta_rad < 0:
            raise ValueError("window_xy_m and window_theta_rad must be >= 0")
        if n == 0:
            return None
        step = angle_step_rad if angle_step_rad is not None else angular_step_rad(pts, self.resolution_m)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"angle_step_rad must be > 0, got {angle_step_rad!r}")
        thetas = window_angles(float(theta), float(window_theta_rad), step)
        rows, cols = self.discretize(pts, float(x), float(y), thetas)
        wc = int(math.floor(window_xy_m / self.resolution_m + 1e-9))
        nx = 2 * wc + 1
        k_mul = len(thetas) * nx * nx
        if 255 * n * k_mul >= 1 << 62:
            raise ValueError(f"window too large ({len(thetas)} rotations x {nx}^2 cells x {n} points)")
        top_h = self.depth - 1
        starts = np.arange(-wc, wc + 1, 1 << top_h, dtype=np.int64)
        ns = len(starts)
        a_g, sy_g, sx_g = np.meshgrid(np.arange(len(thetas), dtype=np.int64), starts, starts, indexing="ij")
        a_t, sy_t, sx_t = a_g.ravel(), sy_g.ravel(), sx_g.ravel()
        kernels = _get_kernels() if self.kernel in ("auto", "numba") else None
        flat = None
        level = wpe = 0
        idx = _NO_IDX
        if kernels is not None:
            # every cell the window reads, (rows + sy, cols + sx) for |sy|, |sx| <= wc, inside the
            # widely padded grids: the kernels read them flat (no clipping; points sorted by cell per rotation
            # for locality - integer sums, the same scores)
            _d, hp, wp = self.grids.shape
            extra = max(wc - int(rows.min()), int(rows.max()) + wc - (hp - 1),
                        wc - int(cols.min()), int(cols.max()) + wc - (wp - 1), 0)
            wide = self._wide_grids(extra)
            if wide is not None:
                e, flat = wide
                wpe = wp + 2 * e
                idx = np.sort((rows + e) * wpe + (cols + e), axis=1)
                level = (hp + 2 * e) * wpe
        cache_key = (pts.tobytes(), float(x), float(y), float(theta), wc, len(thetas), step, flat is not None)
        if self._top_cache is not None and self._top_cache[0] == cache_key:
            scores = self._top_cache[1]     # the same points and window (the next-best searches)
        elif kernels is not None:
            scores = kernels[0](self.grids, rows, cols, _NO_FLAT if flat is None else flat, level, wpe, idx, starts,
                                top_h)
        else:
            scores = _score_nodes(self.grids, top_h, rows, cols, a_t, sx_t, sy_t)
        self._top_cache = (cache_key, scores)
        keys = scores * k_mul - ((a_t * nx + (sy_t + wc)) * nx + (sx_t + wc))
        discs = np.zeros((0, 3))
        if exclude is not None and len(exclude):
            discs = np.asarray(exclude, np.float64)
            discs = discs.reshape(-1, 3) if discs.ndim == 1 else discs
            if discs.ndim != 2 or discs.shape[1] != 3 or not np.isfinite(discs).all():
                raise ValueError(f"exclude must be (x, y, radius_m) or a sequence of them, got {exclude!r}")
        ex_x = np.ascontiguousarray((discs[:, 0] - float(x)) / self.resolution_m)
        ex_y = np.ascontiguousarray((discs[:, 1] - float(y)) / self.resolution_m)
        ex_r2 = np.ascontiguousarray((discs[:, 2] / self.resolution_m) ** 2)
        min_sum = int(math.ceil(max(min_score, 0.0) * 255.0 * n - 1e-6))
        best0 = (min_sum - 1) * k_mul
        keep = keys > best0
        order = np.argsort(keys[keep], kind="stable")
        a_t, sx_t, sy_t, keys = a_t[keep][order], sx_t[keep][order], sy_t[keep][order], keys[keep][order]
        evaluated = len(thetas) * ns * ns
        if kernels is not None:
            best_key, ba, bsx, bsy, ev = kernels[1](self.grids, rows, cols, _NO_FLAT if flat is None else flat, level,
                                                    wpe, idx, a_t, sx_t, sy_t, keys, top_h, wc, nx, k_mul, best0,
                                                    ex_x, ex_y, ex_r2)
        else:
            best_key, ba, bsx, bsy, ev = _numpy_search(self.grids, rows, cols, a_t, sx_t, sy_t, keys, top_h,
                                                       wc, nx, k_mul, best0, ex_x, ex_y, ex_r2)
        evaluated += int(ev)
        if ba < 0:
            return None
        idx = (int(ba) * nx + (int(bsy) + wc)) * nx + (int(bsx) + wc)
        total = (int(best_key) + idx) // k_mul
        res = self.resolution_m
        return BnbResult(float(x) + int(bsx) * res, float(y) + int(bsy) * res, float(thetas[int(ba)]),
                         total / (255.0 * n), evaluated)

    def score(self, points_robot: np.ndarray, x: float, y: float, theta: float) -> float:
        """Mean quantised likelihood (0..1) of the points at one pose (the matcher's own score)."""
        pts = np.asarray(points_robot, np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            return 0.0
        rows, cols = self.discretize(pts, x, y, np.array([theta]))
        z = np.zeros(1, np.int64)
        return float(_score_nodes(self.grids, 0, rows, cols, z, z, z)[0]) / (255.0 * len(pts))


def _excluded_np(sx, sy, w, ex_x, ex_y, ex_r2):
    out = np.zeros(len(sx), bool)
    for k in range(len(ex_x)):
        dx = np.maximum(np.abs(sx - ex_x[k]), np.abs(sx + w - 1 - ex_x[k]))
        dy = np.maximum(np.abs(sy - ex_y[k]), np.abs(sy + w - 1 - ex_y[k]))
        out |= dx * dx + dy * dy <= ex_r2[k]
    return out


def _numpy_search(grids, rows, cols, a, sx, sy, keys, top_h, wc, nx, k_mul, best0, ex_x=None, ex_y=None,
                  ex_r2=None):
    """Level-by-level branch and bound (numpy): the same result as the depth-first kernel.

    At each depth the best candidate is first followed greedily down to a leaf (a pose that
    exists, so its key is a valid lower bound), then every candidate whose bound does not beat
    the best leaf is pruned and the survivors are split into their children.
    """
    best_key, best = best0, (-1, 0, 0)
    evaluated = 0
    h = top_h
    if ex_x is None:
        ex_x = ex_y = ex_r2 = np.zeros(0)
    quad_x = np.array([0, 1, 0, 1], np.int64)
    quad_y = np.array([0, 0, 1, 1], np.int64)

    def children(a, sx, sy, h):
        half = 1 << (h - 1)
        ca = np.repeat(a, 4)
        cx = np.repeat(sx, 4) + np.tile(quad_x * half, len(sx))
        cy = np.repeat(sy, 4) + np.tile(quad_y * half, len(sy))
        ok = (cx <= wc) & (cy <= wc)
        ca, cx, cy = ca[ok], cx[ok], cy[ok]
        s = _score_nodes(grids, h - 1, rows, cols, ca, cx, cy)
        return ca, cx, cy, s * k_mul - ((ca * nx + (cy + wc)) * nx + (cx + wc))

    while True:
        keep = ~_excluded_np(sx, sy, 1 << h, ex_x, ex_y, ex_r2)
        a, sx, sy, keys = a[keep], sx[keep], sy[keep], keys[keep]
        if not len(a):
            break
        if h == 0:
            i = int(np.argmax(keys))
            if keys[i] > best_key:
                best_key, best = int(keys[i]), (int(a[i]), int(sx[i]), int(sy[i]))
            break
        # greedy dive from the best candidate: a reachable leaf raises the pruning threshold
        i = int(np.argmax(keys))
        da, dx, dy, dk = a[i:i + 1], sx[i:i + 1], sy[i:i + 1], keys[i:i + 1]
        for hh in range(h, 0, -1):
            da, dx, dy, dk = children(da, dx, dy, hh)
            evaluated += len(da)
            j = int(np.argmax(dk))
            da, dx, dy, dk = da[j:j + 1], dx[j:j + 1], dy[j:j + 1], dk[j:j + 1]
        if dk[0] > best_key and not _excluded_np(dx, dy, 1, ex_x, ex_y, ex_r2)[0]:
            best_key, best = int(dk[0]), (int(da[0]), int(dx[0]), int(dy[0]))
        keep = keys > best_key
        a, sx, sy = a[keep], sx[keep], sy[keep]
        if not len(a):
            break
        a, sx, sy, keys = children(a, sx, sy, h)
        evaluated += len(a)
        keep = keys > best_key
        a, sx, sy, keys = a[keep], sx[keep], sy[keep], keys[keep]
        h -= 1
    return best_key, best[0], best[1], best[2], evaluated
