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
from dataclasses import dataclass, field

import cv2
import numpy as np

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
    # Per pixel: fractional patch (row, col) of the nearest wall point (mean return position of
    # the nearest occupied cell), NaN where no wall is near. Refinement evaluates the field
    # exactly at a point from it (smooth, unbiased; bilinear interpolation between cell
    # centres would pin axis-aligned walls to cell centres).
    wall_r: np.ndarray | None = None
    wall_c: np.ndarray | None = None
    # Per pixel: unit normal (row, col components) of the wall line at that wall point, fitted
    # to the wall points of the 5x5 neighbourhood; NaN at corners/isolated cells (there the
    # distance is point-to-point). Point-to-line distances make the field smooth along walls.
    normal_r: np.ndarray | None = None
    normal_c: np.ndarray | None = None
    cache: dict = field(default_factory=dict, repr=False)   # derived arrays (pyramid, uint8)

    def geometry(self) -> np.ndarray:
        """(h*w, 5) float32 rows [wall_r, wall_c, n_r, n_c, is_line] for one-gather lookups.

        Pixels without a near wall get a wall point far away (the field reads 0 there);
        point-like walls get a zero normal and is_line 0.
        """
        g = self.cache.get("geometry")
        if g is None:
            far = np.float32(1e4)
            line = np.isfinite(self.normal_r)
            g = np.column_stack([np.nan_to_num(self.wall_r.ravel(), nan=far),
                                 np.nan_to_num(self.wall_c.ravel(), nan=far),
                                 np.where(line, self.normal_r, 0).ravel(), np.where(line, self.normal_c, 0).ravel(),
                                 line.ravel()]).astype(np.float32)
            self.cache["geometry"] = g
        return g

    def to_patch(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame metres -> fractional (row, col) patch coordinates (floor = cell)."""
        return (y - self.origin_y) / self.resolution - self.r0, (x - self.origin_x) / self.resolution - self.c0

    def quantized(self) -> "LikelihoodPatch":
        """The same field as uint8 0..255 (the thesis scored on 8-bit map values)."""
        q = np.rint(self.data * 255.0).astype(np.uint8) if self.data.dtype != np.uint8 else self.data
        return LikelihoodPatch(q, self.r0, self.c0, self.resolution, self.origin_x, self.origin_y, self.sigma_m,
                               self.wall_r, self.wall_c, self.normal_r, self.normal_c)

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
                     sigma_m: float) -> LikelihoodPatch:
    """Likelihood field over the map-frame box [x0, x1] x [y0, y1] (plus a 3-sigma margin).

    Distances are measured to the mean position of the returns in the nearest occupied
    cell (sub-cell), so a wall that thickened to two cells still peaks where it is.
    """
    res = grid.resolution
    margin = int(math.ceil(3.0 * sigma_m / res)) + 1
    c0 = int(math.floor((x0 - grid.origin_x) / res)) - margin
    c1 = int(math.floor((x1 - grid.origin_x) / res)) + 1 + margin
    r0 = int(math.floor((y0 - grid.origin_y) / res)) - margin
    r1 = int(math.floor((y1 - grid.origin_y) / res)) + 1 + margin
    occ = grid.occupied(r0, r1, c0, c1)
    h, w = occ.shape
    data = np.zeros((h, w), np.float32)
    out = [np.full((h, w), np.nan, np.float32) for _ in range(4)]   # wall r, c; normal r, c
    z = np.flatnonzero(occ)
    if len(z):
        dist, labels = cv2.distanceTransformWithLabels(1 - occ, cv2.DIST_L2, cv2.DIST_MASK_5,
                                                       labelType=cv2.DIST_LABEL_PIXEL)
        near = np.flatnonzero(dist.ravel() <= 3.0 * sigma_m / res + 1.5)
        ox, oy = grid.hit_offsets(r0, r1, c0, c1)
        zr, zc = np.divmod(z, w)
        wr = (zr + oy.ravel()[z]).astype(np.float32)   # sub-cell wall point of each occupied cell
        wc = (zc + ox.ravel()[z]).astype(np.float32)
        lr, lc, nr, nc = _wall_lines(occ, z, zr, zc, oy, ox)
        lab = labels.ravel()[near] - 1                  # labels: occupied pixels in raster order
        pr, pc = np.divmod(near, w)
        d2 = (pr + 0.5 - wr[lab]) ** 2 + (pc + 0.5 - wc[lab]) ** 2
        data.ravel()[near] = np.exp(d2 * (-0.5 * (res / sigma_m) ** 2)).astype(np.float32)
        for arr, src in zip(out, (lr, lc, nr, nc)):
            arr.ravel()[near] = src[lab]
    return LikelihoodPatch(data, r0, c0, res, grid.origin_x, grid.origin_y, sigma_m, *out)


_WIN = 2            # neighbourhood half-size for the wall-line fit [cells]
_DR, _DC = (a.ravel() for a in np.mgrid[-_WIN:_WIN + 1, -_WIN:_WIN + 1])


def _wall_lines(occ: np.ndarray, z: np.ndarray, zr: np.ndarray, zc: np.ndarray, oy: np.ndarray,
                ox: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per occupied cell: a point on its wall line (centroid of the neighbourhood's wall points)
    and the line's unit normal (NaN when the neighbourhood is not line-like), patch cells."""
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
    nr = np.where(line_like, np.cos(phi), np.nan).astype(np.float32)    # normal = direction + 90 deg
    nc = np.where(line_like, -np.sin(phi), np.nan).astype(np.float32)
    lr = (zr + my).astype(np.float32)
    lc = (zc + mx).astype(np.float32)
    own_r = (zr + oy.ravel()[z]).astype(np.float32)
    own_c = (zc + ox.ravel()[z]).astype(np.float32)
    lr = np.where(line_like, lr, own_r)
    lc = np.where(line_like, lc, own_c)
    return lr, lc, nr, nc
