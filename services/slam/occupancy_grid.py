"""The SLAM occupancy grid: a growable 2-D array of log-odds (or thesis-weighted) cell values.

Cell ``(row, col)`` covers ``x in [origin_x + col*res, origin_x + (col+1)*res)`` and
``y in [origin_y + row*res, ...)`` (map frame, row 0 = lowest y, as schemas.OccupancyGrid).

Update semantics per scan (each touched cell is updated at most once per scan):
- a cell holding a return (ray end) gets a *hit*;
- a cell crossed by a ray (or by a no-return beam up to ``no_return_free_m``) and holding
  no return of this scan gets a *miss*;
- nothing else changes. ``logodds``: value += logit(hit_prob | miss_prob), clamped.
  ``weighted`` (thesis): value = w * value + (1 - w) * m, m = 1 for a hit, 0 for a miss,
  values are probabilities starting at 0.5.
Rays are rasterised in one ``cv2.polylines`` call onto a local mask (no Python loop).
The allocation grows (re-allocated, by at least ``grow_step_m`` per side) when asked to
contain a region outside it, so memory follows the mapped area.
"""

from __future__ import annotations

import math
import sys

import cv2
import numpy as np

from schemas import OccupancyGrid
from services.jit import bind_compiled, compile_kernel, lazy

_SHIFT = 4            # fractional bits for cv2 drawing (sub-cell ray endpoints)
_SCALE = 1 << _SHIFT
_KNOWN_LUT = np.r_[np.zeros(1, np.uint8), np.ones(255, np.uint8)]   # code > 0 -> observed
HIT_COUNT_CAP = 30    # running-mean memory of a cell's return position [returns]


class GridCapError(MemoryError):
    """Growing the grid would exceed its cell cap (``max_cells``); the grid is unchanged."""


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class GridMap:
    """Occupancy values + an "observed" mask, in one growable allocation."""

    def __init__(self, resolution_m: float, center_x_m: float, center_y_m: float, size_m: float, *,
                 mode: str = "logodds", w: float = 0.7, hit_prob: float = 0.7, miss_prob: float = 0.4,
                 clamp: float = 4.0, grow: bool = True, grow_step_m: float = 10.0,
                 max_cells: int | None = None) -> None:
        self.resolution = float(resolution_m)
        self.max_cells = max_cells
        self.mode = mode
        self.grow = grow
        self.grow_step_cells = max(1, int(math.ceil(grow_step_m / resolution_m)))
        n = max(8, int(math.ceil(size_m / resolution_m)))
        self.origin_x = center_x_m - (n // 2) * self.resolution
        self.origin_y = center_y_m - (n // 2) * self.resolution
        self._unknown_value = 0.0 if mode == "logodds" else 0.5
        self.value = np.full((n, n), self._unknown_value, np.float32)
        self.known = np.zeros((n, n), np.uint8)
        # Sub-cell position of the returns seen in each cell (running mean, [0, 1) cells)
        # and their count (capped so the mean follows a moved wall): lets the likelihood
        # field put walls where they are, not at cell centres.
        self.hit_x = np.full((n, n), 0.5, np.float32)
        self.hit_y = np.full((n, n), 0.5, np.float32)
        self.hit_n = np.zeros((n, n), np.uint8)
        self.generation = 0        # bumped on every re-allocation (cell indices change)
        self._bbox: list[int] | None = None   # [r0, r1, c0, c1) of observed cells
        if mode == "logodds":
            lh, lm = _logit(hit_prob), _logit(miss_prob)
            self._mul = None
            self._add = np.array([0.0, lm, lh, lh], np.float32)
        else:
            self._mul = np.array([1.0, w, w, w], np.float32)
            self._add = np.array([0.0, 0.0, 1.0 - w, 1.0 - w], np.float32)
        self._clamp = float(clamp)
        self._add_lut = np.zeros(256, np.float32)
        self._add_lut[:4] = self._add
        self._mul_lut = np.ones(256, np.float32)
        if self._mul is not None:
            self._mul_lut[:4] = self._mul
        self.updates = 0
        # integrate's per-cell pass through a numba kernel (bit-identical to the OpenCV / numpy
        # path, which stays as the fallback) when numba is loaded already: the SLAM core loads it
        # unless refine_kernel=numpy (~110 MB less RSS without LLVM), which this then respects
        self.compiled = "numba" in sys.modules

    # --- geometry ------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return self.value.shape[0]

    @property
    def width(self) -> int:
        return self.value.shape[1]

    @property
    def nbytes(self) -> int:
        return self.value.nbytes + self.known.nbytes + self.hit_x.nbytes + self.hit_y.nbytes + self.hit_n.nbytes

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame metres -> fractional (row, col); floor gives the cell index."""
        return (np.asarray(y) - self.origin_y) / self.resolution, (np.asarray(x) - self.origin_x) / self.resolution

    def ensure_contains(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Grow the allocation so the map-frame box [x0, x1] x [y0, y1] lies inside it.

        Returns True when it re-allocated. A fixed-size grid (grow=False) never changes.
        """
        if not self.grow:
            return False
        res = self.resolution
        c0 = math.floor((x0 - self.origin_x) / res)
        c1 = math.floor((x1 - self.origin_x) / res) + 1
        r0 = math.floor((y0 - self.origin_y) / res)
        r1 = math.floor((y1 - self.origin_y) / res) + 1
        h, w = self.value.shape
        add_l = max(0, -c0)
        add_r = max(0, c1 - w)
        add_b = max(0, -r0)
        add_t = max(0, r1 - h)
        if not (add_l or add_r or add_b or add_t):
            return False
        step = self.grow_step_cells
        add_l, add_r, add_b, add_t = (max(a, step) if a else 0 for a in (add_l, add_r, add_b, add_t))
        nh, nw = h + add_b + add_t, w + add_l + add_r
        if self.max_cells is not None and nh * nw > self.max_cells:
            raise GridCapError(f"the map would grow to {nw} x {nh} cells ({nw * res:.0f} m x {nh * res:.0f} m), "
                               f"beyond max_grid_cells {self.max_cells}: the run probably diverged "
                               f"(reset it) or the area is larger (raise --max-grid-cells)")

        def grown(a: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((nh, nw), fill, a.dtype)
            out[add_b:add_b + h, add_l:add_l + w] = a
            return out

        self.value = grown(self.value, self._unknown_value)
        self.known = grown(self.known, 0)
        self.hit_x = grown(self.hit_x, 0.5)
        self.hit_y = grown(self.hit_y, 0.5)
        self.hit_n = grown(self.hit_n, 0)
        self.generation += 1
        self.origin_x -= add_l * res
        self.origin_y -= add_b * res
        if self._bbox is not None:
            self._bbox = [self._bbox[0] + add_b, self._bbox[1] + add_b, self._bbox[2] + add_l, self._bbox[3] + add_l]
        return True

    # --- update --------------------------------------------------------------------------
    def integrate(self, robot_x: float, robot_y: float, hits_xy: np.ndarray,
                  free_ends_xy: np.ndarray | None = None, free_stop_m: float = 0.0) -> None:
        """Integrate one scan: rays from the robot to ``hits_xy`` (N, 2) [m, map frame] and
        to ``free_ends_xy`` (K, 2) (no-return beams, miss only). Rays to hits mark free space
        only up to ``free_stop_m`` before the hit (keeps the near face of a wall)."""
        hits_xy = np.asarray(hits_xy, np.float64).reshape(-1, 2)
        seg_fn = _segments_fn() if self.compiled and _ready else None
        if seg_fn is not None:      # the numpy steps below, from one compiled loop (same segments, same box)
            free = np.zeros((0, 2)) if free_ends_xy is None else np.asarray(free_ends_xy, np.float64).reshape(-1, 2)
            hits_c = np.ascontiguousarray(hits_xy)
            n = len(hits_c) + len(free)
            if n == 0:
                return
            seg = np.empty((n, 2, 2), np.int32)
            hfc = np.empty(len(hits_c))
            hfr = np.empty(len(hits_c))
            box = np.empty(4, np.int64)
            h, w = self.value.shape
            if not seg_fn(hits_c, np.ascontiguousarray(free), float(robot_x), float(robot_y), float(free_stop_m),
                          float(self.origin_x), float(self.origin_y), float(self.resolution), h, w, _SCALE,
                          seg, hfc, hfr, box):
                return
            r0, r1, c0, c1 = (int(v) for v in box)
            code = np.zeros((r1 - r0, c1 - c0), np.uint8)
            cv2.polylines(code, seg, False, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)
            _apply_fn()(code, hfc, hfr, r0, c0, self.value, self.known, self.hit_x, self.hit_y, self.hit_n,
                        self._mul is None, self._mul_lut, self._add_lut, self._clamp, HIT_COUNT_CAP)
            self._finish_update(r0, r1, c0, c1)
            return
        ray_ends = hits_xy
        if free_stop_m > 0 and len(hits_xy):
            v = hits_xy - (robot_x, robot_y)
            r = np.sqrt((v * v).sum(axis=1))
            f = np.maximum(r - free_stop_m, 0.0) / np.maximum(r, 1e-9)
            ray_ends = (robot_x, robot_y) + v * f[:, None]
        ends = ray_ends if free_ends_xy is None or len(free_ends_xy) == 0 else \
            np.vstack([ray_ends, np.asarray(free_ends_xy, np.float64).reshape(-1, 2)])
        if len(ends) == 0:
            return
        res = self.resolution
        h, w = self.value.shape
        fc = (ends[:, 0] - self.origin_x) / res
        fr = (ends[:, 1] - self.origin_y) / res
        rc = (robot_x - self.origin_x) / res
        rr = (robot_y - self.origin_y) / res
        allc = fc if len(hits_xy) == 0 else np.concatenate([fc, (hits_xy[:, 0] - self.origin_x) / res])
        allr = fr if len(hits_xy) == 0 else np.concatenate([fr, (hits_xy[:, 1] - self.origin_y) / res])
        c0 = max(0, int(math.floor(min(allc.min(), rc))) - 1)
        c1 = min(w, int(math.floor(max(allc.max(), rc))) + 2)
        r0 = max(0, int(math.floor(min(allr.min(), rr))) - 1)
        r1 = min(h, int(math.floor(max(allr.max(), rr))) + 2)
        if c1 <= c0 or r1 <= r0:
            return
        ph, pw = r1 - r0, c1 - c0
        code = np.zeros((ph, pw), np.uint8)
        # Segments in drawing coordinates: pixel centres at integers, fixed point with _SHIFT bits.
        seg = np.empty((len(ends), 2, 2), np.int32)
        seg[:, 0, 0] = int(round((rc - 0.5 - c0) * _SCALE))
        seg[:, 0, 1] = int(round((rr - 0.5 - r0) * _SCALE))
        seg[:, 1, 0] = np.round((fc - 0.5 - c0) * _SCALE)
        seg[:, 1, 1] = np.round((fr - 0.5 - r0) * _SCALE)
        cv2.polylines(code, seg, False, 1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)
        if len(hits_xy):
            hfc = (hits_xy[:, 0] - self.origin_x) / res
            hfr = (hits_xy[:, 1] - self.origin_y) / res
            hc = np.floor(hfc).astype(np.int64) - c0
            hr = np.floor(hfr).astype(np.int64) - r0
            ok = (hc >= 0) & (hc < pw) & (hr >= 0) & (hr < ph)
            hr, hc = hr[ok], hc[ok]
            code[hr, hc] = 2
            self._accumulate_hits(r0 + hr, c0 + hc, hfc[ok] - (c0 + hc), hfr[ok] - (r0 + hr))
        # per-cell update through 256-entry tables on the patch view (OpenCV, in place)
        view = self.value[r0:r1, c0:c1]
        if self._mul is None:
            cv2.add(view, cv2.LUT(code, self._add_lut), dst=view)
            cv2.min(view, self._clamp, dst=view)
            cv2.max(view, -self._clamp, dst=view)
        else:
            cv2.multiply(view, cv2.LUT(code, self._mul_lut), dst=view)
            cv2.add(view, cv2.LUT(code, self._add_lut), dst=view)
        kv = self.known[r0:r1, c0:c1]
        cv2.max(kv, cv2.LUT(code, _KNOWN_LUT), dst=kv)
        self._finish_update(r0, r1, c0, c1)

    def _finish_update(self, r0: int, r1: int, c0: int, c1: int) -> None:
        if self._bbox is None:
            self._bbox = [r0, r1, c0, c1]
        else:
            b = self._bbox
            self._bbox = [min(b[0], r0), max(b[1], r1), min(b[2], c0), max(b[3], c1)]
        self.updates += 1

    def _accumulate_hits(self, rows: np.ndarray, cols: np.ndarray, off_x: np.ndarray, off_y: np.ndarray) -> None:
        """Fold this scan's returns into the per-cell running mean of their sub-cell position."""
        if len(rows) == 0:
            return
        key = rows * self.width + cols
        uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        sx = np.bincount(inv, weights=off_x)
        sy = np.bincount(inv, weights=off_y)
        ur, uc = np.divmod(uk, self.width)
        n_old = self.hit_n[ur, uc].astype(np.float64)
        tot = n_old + cnt
        self.hit_x[ur, uc] = (self.hit_x[ur, uc] * n_old + sx) / tot
        self.hit_y[ur, uc] = (self.hit_y[ur, uc] * n_old + sy) / tot
        self.hit_n[ur, uc] = np.minimum(tot, HIT_COUNT_CAP).astype(np.uint8)

    # --- read ----------------------------------------------------------------------------
    def occupied(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """uint8 mask (1 = occupied) of rows r0:r1, cols c0:c1; outside the allocation = 0."""
        out = np.zeros((r1 - r0, c1 - c0), np.uint8)
        h, w = self.value.shape
        a0, a1, b0, b1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
        if a1 > a0 and b1 > b0:
            thr = 0.0 if self.mode == "logodds" else 0.5
            out[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = self.value[a0:a1, b0:b1] > thr
        return out

    def hit_offsets(self, r0: int, r1: int, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean sub-cell (x, y) offsets [cells, 0..1] of returns in a sub-array (0.5 outside)."""
        ox = np.full((r1 - r0, c1 - c0), 0.5, np.float32)
        oy = np.full((r1 - r0, c1 - c0), 0.5, np.float32)
        h, w = self.value.shape
        a0, a1, b0, b1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
        if a1 > a0 and b1 > b0:
            ox[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = self.hit_x[a0:a1, b0:b1]
            oy[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = self.hit_y[a0:a1, b0:b1]
        return ox, oy

    def probability(self, r0: int = 0, r1: int | None = None, c0: int = 0, c1: int | None = None) -> np.ndarray:
        """Occupancy probability 0..1 (float32) of a sub-array (unknown cells read 0.5)."""
        v = self.value[r0:r1, c0:c1]
        if self.mode == "logodds":
            return (1.0 / (1.0 + np.exp(-v))).astype(np.float32)
        return v.copy()

    def known_bbox(self) -> tuple[int, int, int, int] | None:
        """[r0, r1, c0, c1) of every cell ever observed, or None before the first scan. Every cell
        whose value, offsets or counts are not the unknown ones lies inside (the likelihood field
        computes its distance transform there only)."""
        return None if self._bbox is None else tuple(self._bbox)  # type: ignore[return-value]

    def to_message(self, stamp: float, seq: int = 0, margin_cells: int = 5) -> OccupancyGrid:
        """schemas.OccupancyGrid of the known bounding box plus a margin (-1 unknown, 0..100)."""
        h, w = self.value.shape
        b = self._bbox
        if b is None:
            r0 = r1 = c0 = c1 = 0
        else:
            r0, r1 = max(0, b[0] - margin_cells), min(h, b[1] + margin_cells)
            c0, c1 = max(0, b[2] - margin_cells), min(w, b[3] + margin_cells)
        p = self.probability(r0, r1, c0, c1)
        data = np.rint(p * 100.0).astype(np.int8)
        data[self.known[r0:r1, c0:c1] == 0] = -1
        return OccupancyGrid(stamp=float(stamp), seq=int(seq), resolution=self.resolution, width=c1 - c0,
                             height=r1 - r0, origin_x=self.origin_x + c0 * self.resolution,
                             origin_y=self.origin_y + r0 * self.resolution, data=np.ascontiguousarray(data))


def _stable_argsort(key):
    """Indices sorting ``key`` ascending, equal keys in index order (``np.argsort(kind="stable")``):
    insertion sorts of runs of 16, then a bottom-up merge sort (compiles in a fraction of numba's
    generic np.argsort; a stable order is unique, so any stable sort gives these indices)."""
    n = key.shape[0]
    idx = np.arange(n)
    tmp = np.empty(n, np.int64)
    width = 16
    for s in range(0, n, width):        # scan order is mostly in runs: few moves
        for i in range(s + 1, min(s + width, n)):
            v = idx[i]
            kv = key[v]
            j = i - 1
            while j >= s and key[idx[j]] > kv:      # strictly: equal keys stay in index order
                idx[j + 1] = idx[j]
                j -= 1
            idx[j + 1] = v
    while width < n:
        i = 0
        while i < n:
            mid = min(i + width, n)
            hi = min(i + 2 * width, n)
            a = i
            b = mid
            o = i
            while a < mid and b < hi:
                if key[idx[b]] < key[idx[a]]:
                    tmp[o] = idx[b]
                    b += 1
                else:
                    tmp[o] = idx[a]
                    a += 1
                o += 1
            while a < mid:
                tmp[o] = idx[a]
                a += 1
                o += 1
            while b < hi:
                tmp[o] = idx[b]
                b += 1
                o += 1
            i += 2 * width
        idx, tmp = tmp, idx
        width *= 2
    return idx


_stable_argsort_nb = _stable_argsort     # rebound to the compiled version by _apply_fn


def _group_sums(keys, xs, ys, out_key, out_sx, out_sy, out_n):
    """Equal ``keys`` grouped, ascending (a stable sort): per group its key, the sums of its ``xs``
    and ``ys`` in index order (as ``np.bincount``) and its size into ``out_*``; returns how many
    groups. Shared by ``_apply_kernel`` (a cell's returns) and slam's ``_voxel_kernel``."""
    n = keys.shape[0]
    order = _stable_argsort_nb(keys)
    m = 0
    i = 0
    while i < n:
        key = keys[order[i]]
        sx = 0.0
        sy = 0.0
        cnt = 0
        while i < n and keys[order[i]] == key:
            sx += xs[order[i]]
            sy += ys[order[i]]
            cnt += 1
            i += 1
        out_key[m] = key
        out_sx[m] = sx
        out_sy[m] = sy
        out_n[m] = cnt
        m += 1
    return m


_group_sums_nb = _group_sums             # rebound to the compiled version by _apply_fn


def _apply_kernel(code, hfc, hfr, r0, c0, value, known, hit_x, hit_y, hit_n, logodds, mul_lut, add_lut, clamp, cap):
    """The per-cell part of ``GridMap.integrate`` after the rays are drawn into ``code`` (the
    patch at r0, c0): return cells get code 2 and their running mean position (sums in return
    order, as ``np.bincount``), then value / known through the tables (float32, as OpenCV)."""
    ph, pw = code.shape
    width = value.shape[1]
    n = hfc.shape[0]
    keys = np.empty(n, np.int64)
    offx = np.empty(n)
    offy = np.empty(n)
    m = 0
    for k in range(n):
        hc = np.int64(math.floor(hfc[k])) - c0
        hr = np.int64(math.floor(hfr[k])) - r0
        if hc >= 0 and hc < pw and hr >= 0 and hr < ph:
            code[hr, hc] = 2
            keys[m] = (r0 + hr) * width + (c0 + hc)
            offx[m] = hfc[k] - (c0 + hc)
            offy[m] = hfr[k] - (r0 + hr)
            m += 1
    if m > 0:
        cell = np.empty(m, np.int64)
        sums_x = np.empty(m)
        sums_y = np.empty(m)
        counts = np.empty(m, np.int64)
        cells = _group_sums_nb(keys[:m], offx[:m], offy[:m], cell, sums_x, sums_y, counts)  # a cell's returns in order
        for g in range(cells):
            key = cell[g]
            r = key // width
            c = key - r * width
            n_old = np.float64(hit_n[r, c])
            tot = n_old + counts[g]
            hit_x[r, c] = np.float32((np.float64(hit_x[r, c]) * n_old + sums_x[g]) / tot)
            hit_y[r, c] = np.float32((np.float64(hit_y[r, c]) * n_old + sums_y[g]) / tot)
            hit_n[r, c] = np.uint8(min(tot, cap))
    lo = np.float32(-clamp)
    hi = np.float32(clamp)
    for i in range(ph):
        crow = code[i]
        vrow = value[r0 + i, c0:c0 + pw]
        krow = known[r0 + i, c0:c0 + pw]
        for j in range(pw):
            k = crow[j]
            v = vrow[j]
            if k == 0:          # untouched: the tables add +0 (x1) there, so the value keeps its bits unless
                if v != 0.0:    # it is -0 (+0 after adding) or (log-odds) beyond the clamp (or NaN)
                    if not logodds or (v >= -clamp and v <= clamp):
                        continue
                elif math.copysign(1.0, v) > 0.0:
                    continue
            if logodds:
                v = v + add_lut[k]
                if v > clamp:
                    v = hi
                if v < -clamp:
                    v = lo
                vrow[j] = v
            else:
                vrow[j] = v * mul_lut[k] + add_lut[k]
            if k > 0 and krow[j] < 1:
                krow[j] = 1


def _segments_kernel(hits, free, rx, ry, free_stop, origin_x, origin_y, res, h, w, scale, seg, hfc, hfr, box):
    """``GridMap.integrate``'s geometry (numba; the numpy path's operations, element by element):
    ray ends (``free_stop`` short of each hit, then the no-return ends), the patch box [r0, r1,
    c0, c1) covering rays and hits, the fixed-point segments and the hits' fractional cells.
    Returns False when the box is empty."""
    n = hits.shape[0]
    k = free.shape[0]
    ex = np.empty(n + k)
    ey = np.empty(n + k)
    for i in range(n):
        if free_stop > 0:
            vx = hits[i, 0] - rx
            vy = hits[i, 1] - ry
            r = math.sqrt(vx * vx + vy * vy)
            f = max(r - free_stop, 0.0) / max(r, 1e-9)
            ex[i] = rx + vx * f
            ey[i] = ry + vy * f
        else:
            ex[i] = hits[i, 0]
            ey[i] = hits[i, 1]
    for i in range(k):
        ex[n + i] = free[i, 0]
        ey[n + i] = free[i, 1]
    rc = (rx - origin_x) / res
    rr = (ry - origin_y) / res
    cmin = rc; cmax = rc; rmin = rr; rmax = rr
    for i in range(n + k):
        ex[i] = (ex[i] - origin_x) / res
        ey[i] = (ey[i] - origin_y) / res
        cmin = min(cmin, ex[i]); cmax = max(cmax, ex[i]); rmin = min(rmin, ey[i]); rmax = max(rmax, ey[i])
    for i in range(n):
        hfc[i] = (hits[i, 0] - origin_x) / res
        hfr[i] = (hits[i, 1] - origin_y) / res
        cmin = min(cmin, hfc[i]); cmax = max(cmax, hfc[i]); rmin = min(rmin, hfr[i]); rmax = max(rmax, hfr[i])
    c0 = max(0, np.int64(math.floor(cmin)) - 1)
    c1 = min(w, np.int64(math.floor(cmax)) + 2)
    r0 = max(0, np.int64(math.floor(rmin)) - 1)
    r1 = min(h, np.int64(math.floor(rmax)) + 2)
    box[0] = r0; box[1] = r1; box[2] = c0; box[3] = c1
    if c1 <= c0 or r1 <= r0:
        return False
    sx = np.int32(np.rint((rc - 0.5 - c0) * scale))
    sy = np.int32(np.rint((rr - 0.5 - r0) * scale))
    for i in range(n + k):
        seg[i, 0, 0] = sx
        seg[i, 0, 1] = sy
        seg[i, 1, 0] = np.int32(np.rint((ex[i] - 0.5 - c0) * scale))
        seg[i, 1, 1] = np.int32(np.rint((ey[i] - 0.5 - r0) * scale))
    return True


def _compile_apply():
    """The compiled ``_apply_kernel`` (with the compiled ``_group_sums`` and ``_stable_argsort`` it
    calls), or None without numba."""
    if not bind_compiled(globals(), {"_stable_argsort_nb": _stable_argsort, "_group_sums_nb": _group_sums}):
        return None
    return compile_kernel(_apply_kernel)


_apply_fn = lazy(_compile_apply)
# the compiled ``_segments_kernel`` (once ``_apply_kernel`` compiled), or None without numba
_segments_fn = lazy(lambda: compile_kernel(_segments_kernel) if _apply_fn() is not None else None)


_ready = False      # the compiled integrate is used once warm_up() has run (bit-identical: OpenCV before)


def warm_up() -> None:
    """Compile / load the integrate kernels; from then on compiled grids use them."""
    global _ready
    seg = _segments_fn()
    fn = _apply_fn()
    if seg is None or fn is None:
        return
    g = np.zeros((4, 4), np.float32)
    seg(np.ones((1, 2)), np.ones((1, 2)), 0.0, 0.0, 0.1, 0.0, 0.0, 0.5, 4, 4, _SCALE, np.zeros((2, 2, 2), np.int32),
        np.zeros(1), np.zeros(1), np.zeros(4, np.int64))
    fn(np.zeros((2, 2), np.uint8), np.ones(1), np.ones(1), 0, 0, g, np.zeros((4, 4), np.uint8), g.copy(), g.copy(),
       np.zeros((4, 4), np.uint8), True, np.ones(256, np.float32), np.zeros(256, np.float32), 4.0, 30)
    _ready = True
