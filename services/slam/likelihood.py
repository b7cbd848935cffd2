"""Smoothed likelihood field of the occupancy grid, computed on a local patch.

``L(cell) = exp(-d^2 / (2 sigma^2))`` where ``d`` is the distance [m] from the cell centre
to the nearest occupied cell (``cv2.distanceTransform``): 1 on walls, smooth around them.
Matchers score poses by summing L at the scan's end points; refinement interpolates L
bilinearly. Only the patch the next match needs is computed (the scan's footprint at the
predicted pose plus the search window), so the cost does not grow with the map.

Patch coordinates: ``data[i, j]`` is grid cell ``(r0 + i, c0 + j)``; a map-frame point has
fractional patch coordinates ``u = (x - origin_x) / res - c0`` (col), ``v = ... - r0``
(row); ``floor`` gives its cell, cell centres sit at ``+0.5``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.jit import lazy_kernel

from .occupancy_grid import GridMap


@dataclass
class LikelihoodPatch:
    """A local likelihood field (float32 0..1, or uint8 0..255 for brute force)."""

    data: np.ndarray
    r0: int                 # grid row of data[0, 0]
    c0: int                 # grid col of data[0, 0]
    resolution: float       # [m/cell]
    origin_x: float         # grid origin (corner of cell (0, 0)) [m, map frame]
    origin_y: float
    sigma_m: float = 0.06   # std of the field [m]
    # Refinement evaluates the field exactly at each point from the nearest occupied cell's
    # wall *line* (point-to-line: smooth along walls, not pinned to cell centres as bilinear
    # interpolation of ``data`` would be). ``labels[k]``: index of the nearest occupied cell of
    # pixel k (row-major), -1 when none is within 3 sigma; the lines are fitted lazily, only
    # for the cells that points actually fall near (see ``wall_rows``).
    labels: np.ndarray | None = None
    _occ_ctx: tuple | None = field(default=None, repr=False)     # (occ, z, zr, zc, oy, ox)
    _lines: np.ndarray | None = field(default=None, repr=False)  # (M + 1, 5); last row = far
    _done: np.ndarray | None = field(default=None, repr=False)   # (M,) bool, line fitted
    cache: dict = field(default_factory=dict, repr=False)   # derived arrays (pyramid, uint8)

    def wall_rows(self, k: np.ndarray) -> np.ndarray:
        """(N, 5) float32 [wall_r, wall_c, normal_r, normal_c, is_line] for pixel indices k.

        wall_r/c: a point on the nearest wall line (fractional patch row, col; the centroid of
        the mean return positions of the 5x5 neighbourhood); normal: its unit normal; is_line
        0 at corners/isolated cells (point-to-point there). No wall near: a far-away point.
        """
        lab = self.labels.take(k)
        missing = ~self._done.take(lab)               # lab -1 reads the last entry: always done
        if missing.any():
            need = np.unique(lab[missing])
            occ, z, zr, zc, oy, ox = self._occ_ctx
            self._lines[need] = _wall_lines(occ, z[need], zr[need], zc[need], oy, ox)
            self._done[need] = True
        return self._lines.take(lab, axis=0)      # lab -1 -> the last (far) row

    def to_patch(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame metres -> fractional (row, col) patch coordinates (floor = cell)."""
        return (y - self.origin_y) / self.resolution - self.r0, (x - self.origin_x) / self.resolution - self.c0

    def quantized(self) -> "LikelihoodPatch":
        """The same field as uint8 0..255 (the thesis scored on 8-bit map values)."""
        q = np.rint(self.data * 255.0).astype(np.uint8) if self.data.dtype != np.uint8 else self.data
        return LikelihoodPatch(q, self.r0, self.c0, self.resolution, self.origin_x, self.origin_y, self.sigma_m)

    def pyramid(self, levels: int) -> list[np.ndarray]:
        """[L, max over 2x2 blocks, max over 4x4 blocks, ...] at full resolution.

        Level h holds at (i, j) the max of data[i:i+2^h, j:j+2^h]: an upper bound of the score
        of every integer translation inside that block (Olson's multi-resolution bound).
        """
        key = ("pyramid", levels)
        if key in self.cache:
            return self.cache[key]
        out = [self.data]
        self.cache[key] = out
        for h in range(1, levels):
            b = 1 << h
            out.append(cv2.dilate(self.data, np.ones((b, b), np.uint8), anchor=(0, 0),
                                  borderType=cv2.BORDER_CONSTANT, borderValue=0))
        return out


def build_likelihood(grid: GridMap, x0: float, y0: float, x1: float, y1: float,
                     sigma_m: float, submit=None) -> LikelihoodPatch:
    """Likelihood field over the map-frame box [x0, x1] x [y0, y1] (plus a 3-sigma margin).

    Distances are measured to the mean position of the returns in the nearest occupied
    cell (sub-cell), so a wall that thickened to two cells still peaks where it is.

    ``submit(fn, *args) -> job`` (``job.wait()`` returns fn's result), e.g. the SLAM's grid worker:
    the top half of the patch (its window pass, then its field) is computed there while this
    thread does the bottom half (the same values: a pixel's
    field only depends on occupied cells within ``near`` cells, and each half's distance transform
    covers its rows plus a margin beyond that, its labels shifted to the whole patch's numbering).
    """
    res = grid.resolution
    margin = int(math.ceil(3.0 * sigma_m / res)) + 1
    c0 = int(math.floor((x0 - grid.origin_x) / res)) - margin
    c1 = int(math.floor((x1 - grid.origin_x) / res)) + 1 + margin
    r0 = int(math.floor((y0 - grid.origin_y) / res)) - margin
    r1 = int(math.floor((y1 - grid.origin_y) / res)) + 1 + margin
    window = _window_fn() if _ready and "numba" in sys.modules else None
    h, w = r1 - r0, c1 - c0
    near = 3.0 * sigma_m / res + 1.5
    margin_rows = int(math.ceil(near)) + 4          # beyond near, plus the 5x5 mask's reach
    if window is not None:      # occupied(), hit_offsets(), flatnonzero and divmod in one compiled pass
        # only over the grid's observed cells plus margin_rows: every other cell is unknown (free,
        # offsets 0.5), so the field there is 0 / label -1 (below) and the distance transform of
        # the crop gives the whole patch's values: a pixel's field only depends on occupied cells
        # within ``near``, the crop holds every occupied cell (its labels: the patch's numbering)
        a0, a1, b0, b1 = _observed_crop(grid, r0, c0, h, w, margin_rows)
        occ = np.zeros((h, w), np.uint8)
        ox = np.empty((h, w), np.float32)       # the window pass writes every cell of the crop,
        oy = np.empty((h, w), np.float32)       # these fills the rest (np.full's values, written once)
        for a in (ox, oy):
            a[:a0] = 0.5
            a[a1:] = 0.5
            a[a0:a1, :b0] = 0.5
            a[a0:a1, b1:] = 0.5
        args = (grid.value, grid.hit_x, grid.hit_y, r0, c0, 0.0 if grid.mode == "logodds" else 0.5)
        if submit is not None and a1 - a0 >= 4 * margin_rows:     # the top rows on the worker
            mid = (a0 + a1) // 2
            job = submit(window, *args, a0, mid, b0, b1, occ, ox, oy)
            bottom = window(*args, mid, a1, b0, b1, occ, ox, oy)
            z, zr, zc = (np.concatenate(pair) for pair in zip(job.wait(), bottom))   # raster order
        else:
            z, zr, zc = window(*args, a0, a1, b0, b1, occ, ox, oy)
    else:
        occ = grid.occupied(r0, r1, c0, c1)
        z = np.flatnonzero(occ)
    fn = _field_fn() if _ready and len(z) and "numba" in sys.modules else None
    if fn is not None:          # the field from the distance transform in one compiled pass (same values)
        data = np.empty((h, w), np.float32)
        labels = np.empty(h * w, np.int64)
        patch = LikelihoodPatch(data, r0, c0, res, grid.origin_x, grid.origin_y, sigma_m, labels)
        k2 = -0.5 * (res / sigma_m) ** 2
        rows_fn = _rows_fn() if window is not None else None
        if rows_fn is not None:
            data[:a0] = 0.0
            data[a1:] = 0.0
            labels[:a0 * w] = -1
            labels[a1 * w:] = -1
            args = (b0, b1, occ, z, zr, zc, oy.ravel(), ox.ravel(), w, near, k2, data.ravel(), labels, rows_fn)
            if submit is not None and a1 - a0 >= 4 * margin_rows:     # top half on the worker
                mid = (a0 + a1) // 2
                job = submit(_field_rows, a0, mid + margin_rows, a0, mid, *args)
                _field_rows(mid - margin_rows, a1, mid, a1, *args)
                job.wait()
            else:
                _field_rows(a0, a1, a0, a1, *args)
        else:
            ox, oy = grid.hit_offsets(r0, r1, c0, c1)
            zr, zc = np.divmod(z, w)
            dist, lab_img = cv2.distanceTransformWithLabels(1 - occ, cv2.DIST_L2, cv2.DIST_MASK_5,
                                                            labelType=cv2.DIST_LABEL_PIXEL)
            fn(dist.ravel(), lab_img.ravel(), z, zr, zc, oy.ravel(), ox.ravel(), w, near, k2, data.ravel(), labels)
        patch._occ_ctx = (occ, z, zr, zc, oy, ox)
        return _finish(patch, len(z))
    data = np.zeros((h, w), np.float32)
    labels = np.full(h * w, -1, np.int64)
    patch = LikelihoodPatch(data, r0, c0, res, grid.origin_x, grid.origin_y, sigma_m, labels)
    if len(z):
        dist, lab_img = cv2.distanceTransformWithLabels(1 - occ, cv2.DIST_L2, cv2.DIST_MASK_5,
                                                        labelType=cv2.DIST_LABEL_PIXEL)
        near = np.flatnonzero(dist.ravel() <= 3.0 * sigma_m / res + 1.5)
        ox, oy = grid.hit_offsets(r0, r1, c0, c1)
        zr, zc = np.divmod(z, w)
        wr = zr + oy.ravel()[z]                        # sub-cell return position of each occupied cell
        wc = zc + ox.ravel()[z]
        lab = lab_img.ravel()[near] - 1                # labels: occupied pixels in raster order
        pr, pc = np.divmod(near, w)
        d2 = (pr + 0.5 - wr[lab]) ** 2 + (pc + 0.5 - wc[lab]) ** 2
        data.ravel()[near] = np.exp(d2 * (-0.5 * (res / sigma_m) ** 2))
        labels[near] = lab
        patch._occ_ctx = (occ, z, zr, zc, oy, ox)
    return _finish(patch, len(z))


def _finish(patch: LikelihoodPatch, m: int) -> LikelihoodPatch:
    lines = np.zeros((m + 1, 5), np.float32)
    lines[-1, :2] = _FAR
    patch._lines = lines
    patch._done = np.zeros(m + 1, bool)
    patch._done[-1] = True
    return patch


def _field_kernel(dist, lab_img, z, zr, zc, oy, ox, w, near_cells, k2, data, labels):
    """``build_likelihood``'s field from the distance transform (numba; the numpy path's values):
    pixels within ``near_cells`` of a wall get exp(k2 d^2), d to the sub-cell return position of
    their nearest occupied cell (label = its index), every other pixel 0 / -1."""
    m = z.shape[0]
    wr = np.empty(m)
    wc = np.empty(m)
    for i in range(m):
        wr[i] = zr[i] + np.float64(oy[z[i]])
        wc[i] = zc[i] + np.float64(ox[z[i]])
    for k in range(dist.shape[0]):
        if np.float64(dist[k]) <= near_cells:
            lab = np.int64(lab_img[k]) - 1
            pr = k // w
            pc = k - pr * w
            a = pr + 0.5 - wr[lab]
            b = pc + 0.5 - wc[lab]
            data[k] = np.float32(math.exp((a * a + b * b) * k2))
            labels[k] = lab
        else:
            data[k] = 0.0
            labels[k] = -1


def _observed_crop(grid: GridMap, r0: int, c0: int, h: int, w: int, pad: int) -> tuple[int, int, int, int]:
    """Patch rows [a0, a1) x cols [b0, b1): the grid's observed cells (``known_bbox``: every cell
    that is not unknown lies inside) grown by ``pad`` cells, within the h x w patch at (r0, c0)."""
    b = grid.known_bbox()
    if b is None:
        return 0, 0, 0, 0
    a0, a1 = min(max(b[0] - pad - r0, 0), h), min(max(b[1] + pad - r0, 0), h)
    b0, b1 = min(max(b[2] - pad - c0, 0), w), min(max(b[3] + pad - c0, 0), w)
    if a1 <= a0 or b1 <= b0:
        return 0, 0, 0, 0
    return a0, a1, b0, b1


def _field_rows(s, e, o0, o1, b0, b1, occ, z, zr, zc, oy, ox, w, near, k2, data, labels, rows_fn):
    """Rows o0:o1 of the field from the distance transform of rows s:e, cols b0:b1 (s <= o0 <= o1
    <= e; the columns hold every occupied cell of those rows)."""
    dist, lab_img = cv2.distanceTransformWithLabels(1 - occ[s:e, b0:b1], cv2.DIST_L2, cv2.DIST_MASK_5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
    off = int(np.searchsorted(z, s * w))       # occupied cells before row s: the label shift
    rows_fn(dist.ravel(), lab_img.ravel(), s, o0, o1, b0, b1, off, z, zr, zc, oy, ox, w, near, k2, data, labels)


def _field_rows_kernel(dist, lab_img, s, o0, o1, b0, b1, off, z, zr, zc, oy, ox, w, near_cells, k2, data, labels):
    """``_field_kernel`` for patch rows o0:o1 from the transform of rows s:e, cols b0:b1 (numba): the
    same operations per pixel; a sub-image label L is occupied cell L - 1 + off of the patch; the
    columns outside b0:b1 get 0 / -1."""
    bw = b1 - b0
    for r in range(o0, o1):
        for c in range(w):
            k = r * w + c
            if c < b0 or c >= b1:
                data[k] = 0.0
                labels[k] = -1
                continue
            ks = (r - s) * bw + (c - b0)
            if np.float64(dist[ks]) <= near_cells:
                lab = np.int64(lab_img[ks]) - 1 + off
                zk = z[lab]
                a = r + 0.5 - (zr[lab] + np.float64(oy[zk]))
                b = c + 0.5 - (zc[lab] + np.float64(ox[zk]))
                data[k] = np.float32(math.exp((a * a + b * b) * k2))
                labels[k] = lab
            else:
                data[k] = 0.0
                labels[k] = -1


_rows_fn = lazy_kernel(_field_rows_kernel)
_field_fn = lazy_kernel(_field_kernel)


def _window_kernel(value, hit_x, hit_y, r0, c0, thr, a0, a1, b0, b1, occ, ox, oy):
    """``GridMap.occupied`` and ``hit_offsets`` of the patch [r0, r0 + h) x [c0, c0 + w) over its rows
    a0:a1, cols b0:b1 (numba; the caller fills the rest: free, offsets 0.5; so are cells outside the
    allocation); returns ``np.flatnonzero(occ)`` and its ``divmod`` by w (grown as needed: no
    patch-sized index buffer, whose fresh pages cost more than the pass)."""
    gh, gw = value.shape
    w = occ.shape[1]
    cap = 1024
    zbuf = np.empty((3, cap), np.int64)
    m = 0
    for i in range(a0, a1):
        r = r0 + i
        for j in range(b0, b1):
            c = c0 + j
            if r >= 0 and r < gh and c >= 0 and c < gw:
                o = value[r, c] > thr
                ox[i, j] = hit_x[r, c]
                oy[i, j] = hit_y[r, c]
            else:
                o = False
                ox[i, j] = 0.5
                oy[i, j] = 0.5
            if o:
                occ[i, j] = 1
                if m == cap:
                    big = np.empty((3, 2 * cap), np.int64)
                    big[:, :cap] = zbuf
                    zbuf = big
                    cap *= 2
                zbuf[0, m] = i * w + j
                zbuf[1, m] = i
                zbuf[2, m] = j
                m += 1
            else:
                occ[i, j] = 0
    return zbuf[0, :m].copy(), zbuf[1, :m].copy(), zbuf[2, :m].copy()


_window_fn = lazy_kernel(_window_kernel)


_FAR = 1e4          # patch coordinate of "no wall near" [cells]
_WIN = 2            # neighbourhood half-size for the wall-line fit [cells]
_DR, _DC = (a.ravel() for a in np.mgrid[-_WIN:_WIN + 1, -_WIN:_WIN + 1])


def _wall_lines(occ: np.ndarray, z: np.ndarray, zr: np.ndarray, zc: np.ndarray, oy: np.ndarray,
                ox: np.ndarray) -> np.ndarray:
    """Per occupied cell (M, 5): a point on its wall line (centroid of the neighbourhood's return
    positions; the cell's own when not line-like), the line's unit normal, is_line."""
    h, w = occ.shape
    rr = zr[:, None] + _DR[None, :]
    cc = zc[:, None] + _DC[None, :]
    ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    k = np.where(ok, rr * w + cc, 0)
    m = ok & (occ.ravel()[k] > 0)
    py = np.where(m, _DR[None, :] + oy.ravel()[k], 0.0)     # relative to the cell's corner
    px = np.where(m, _DC[None, :] + ox.ravel()[k], 0.0)
    n = m.sum(axis=1)
    my = py.sum(axis=1) / n
    mx = px.sum(axis=1) / n
    dy = np.where(m, py - my[:, None], 0.0)
    dx = np.where(m, px - mx[:, None], 0.0)
    cyy = (dy * dy).sum(axis=1)
    cxx = (dx * dx).sum(axis=1)
    cxy = (dx * dy).sum(axis=1)
    phi = 0.5 * np.arctan2(2 * cxy, cxx - cyy)       # line direction
    tr = cxx + cyy
    lam_min = 0.5 * (tr - np.sqrt((cxx - cyy) ** 2 + 4 * cxy * cxy))
    line_like = (n >= 3) & (lam_min < 0.05 * tr)
    out = np.empty((len(z), 5), np.float32)
    out[:, 0] = np.where(line_like, zr + my, zr + oy.ravel()[z])
    out[:, 1] = np.where(line_like, zc + mx, zc + ox.ravel()[z])
    out[:, 2] = np.where(line_like, np.cos(phi), 0.0)     # normal = line direction + 90 deg
    out[:, 3] = np.where(line_like, -np.sin(phi), 0.0)
    out[:, 4] = line_like
    return out


_ready = False      # the compiled field is used once warm_up() has run (same values: numpy before)


def warm_up() -> None:
    """Compile / load the field kernel; from then on build_likelihood uses it."""
    global _ready
    fn = _field_fn()
    if fn is not None:
        i = np.zeros(1, np.int64)
        fn(np.zeros(1, np.float32), np.ones(1, np.int32), i, i, i, np.zeros(1, np.float32), np.zeros(1, np.float32), 1,
           5.0, -0.3, np.zeros(1, np.float32), np.zeros(1, np.int64))
        rows = _rows_fn()
        if rows is not None:
            rows(np.zeros(1, np.float32), np.ones(1, np.int32), 0, 0, 1, 0, 1, 0, i, i, i, np.zeros(1, np.float32),
                 np.zeros(1, np.float32), 1, 5.0, -0.3, np.zeros(1, np.float32), np.zeros(1, np.int64))
        window = _window_fn()
        if window is not None:
            f1 = np.zeros((2, 2), np.float32)
            window(f1, f1, f1, 0, 0, 0.0, 0, 2, 0, 2, np.zeros((2, 2), np.uint8), f1.copy(), f1.copy())
        _ready = True
