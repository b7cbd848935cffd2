"""A costmap at the map's own resolution: lethal footprint + inflation (Nav2 costmap_2d style).

Built from an occupancy grid (i1[H, W], row 0 = lowest y, -1 unknown, 0..100) padded to a
planning area (robot, goal, margins; the added area is unknown):

- **clearance** f4[H, W] [m]: distance from each pixel centre to the nearest occupied pixel's
  edge, ``(EDT(pixel centres) - 0.5 px) * resolution`` with an exact Euclidean distance
  transform (OpenCV DIST_L2 + DIST_MASK_PRECISE); the same measure the simulator uses for
  its collision disc, so "clearance >= radius" means "the disc does not touch a wall".
- **lethal** bool[H, W]: clearance < ``robot_radius_m + lethal_margin_m`` (the occupied pixels
  dilated by the robot radius), plus unknown pixels when ``unknown == "lethal"``. A passage
  whose free width is at least ``2 * (radius + lethal_margin)`` keeps a non-lethal centre line
  at any alignment.
- **inflation** f4[H, W] in [0, 1]: ``exp(-cost_scaling_factor * (clearance - lethal_m))`` for
  clearance below ``inflation_radius_m``, else 0 (Nav2's inflation layer, with 1 = inscribed
  instead of 253). The search prices a move of length L between pixels u, v as
  ``L * (1 + cost_weight * (inflation[u] + inflation[v]) / 2)``: length plus weight x
  inflation; this keeps paths in the middle of corridors when there is room.
- **labels** i4[H, W]: 4-connected components of the non-lethal pixels (an 8-connected path
  without corner cutting is also 4-connected), so an unreachable goal is answered at once;
  computed on first use after a change.

Clearance is stored up to ``max_clearance_m`` (values beyond are clipped: nothing uses them),
so a local map change only changes the costmap within that distance: ``update_costmap``
recomputes just a window around the changed pixels (the result equals a full build).

Unknown pixels (``unknown == "free"``, the thesis's choice) are free and cost nothing: goals in
the unexplored part of the building are planned through and approached as the map grows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

UNKNOWN_MODES = ("free", "lethal")


@dataclass(frozen=True)
class CostmapOptions:
    """Costmap parameters (Nav2 inflation_layer names where they exist)."""

    robot_radius_m: float = 0.20  # robot disc radius [m]
    lethal_margin_m: float = 0.02  # lethal clearance on top of the radius [m] (pose noise, rasterisation)
    inflation_radius_m: float = 0.70  # inflation cost reaches 0 at this clearance [m]
    cost_scaling_factor: float = 6.0  # exponential decay of the inflation cost [1/m]
    cost_weight: float = 3.0  # weight of the inflation cost against length (0 = shortest path)
    occupied_threshold: int = 65  # occupancy >= this [0..100] is an obstacle (ROS occupied_thresh 0.65)
    unknown: str = "free"  # free (the thesis: unknown = free) | lethal
    max_clearance_m: float = 1.0  # clearance is clipped here [m] (>= inflation radius; local updates)

    def __post_init__(self) -> None:
        for name in ("robot_radius_m", "lethal_margin_m", "inflation_radius_m", "cost_scaling_factor",
                     "cost_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not 0 < self.occupied_threshold <= 100:
            raise ValueError(f"occupied_threshold must be within 1..100, got {self.occupied_threshold}")
        if self.unknown not in UNKNOWN_MODES:
            raise ValueError(f"unknown must be one of {', '.join(UNKNOWN_MODES)}, got {self.unknown!r}")
        if not self.max_clearance_m >= max(self.inflation_radius_m, self.lethal_m + 0.3):
            raise ValueError("max_clearance_m must be >= inflation_radius_m and >= the lethal clearance + 0.3 m")

    @property
    def lethal_m(self) -> float:
        """Clearance below which a pixel is lethal [m]."""
        return self.robot_radius_m + self.lethal_margin_m


@dataclass
class Costmap:
    """A costmap over the map frame (row 0 = lowest y); see the module docstring.

    resolution [m/px]; origin_x, origin_y: map-frame corner of pixel (0, 0) [m];
    cell_cost f8[H, W]: ``cost_weight * inflation`` (0 on lethal pixels, never used there);
    known bool[H, W]: pixel observed in the map (not unknown, not padding); occupied bool[H, W].
    Arrays are updated in place by ``update_costmap``.
    """

    lethal: np.ndarray
    inflation: np.ndarray
    cell_cost: np.ndarray
    clearance_m: np.ndarray
    known: np.ndarray
    occupied: np.ndarray
    resolution: float
    origin_x: float
    origin_y: float
    options: CostmapOptions
    _labels: np.ndarray | None = None

    @property
    def labels(self) -> np.ndarray:
        """i4[H, W] 4-connected components of non-lethal pixels (0 = lethal); computed on demand."""
        if self._labels is None:
            _n, self._labels = cv2.connectedComponents((~self.lethal).astype(np.uint8), connectivity=4,
                                                       ltype=cv2.CV_32S)
        return self._labels

    @property
    def height(self) -> int:
        return int(self.lethal.shape[0])

    @property
    def width(self) -> int:
        return int(self.lethal.shape[1])

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """Map-frame metres -> (row, col) pixel (may lie outside the grid)."""
        return (int(math.floor((y - self.origin_y) / self.resolution)),
                int(math.floor((x - self.origin_x) / self.resolution)))

    def cell_to_world(self, row, col):
        """(row, col) -> map-frame metres of the pixel centre (arrays accepted)."""
        return (self.origin_x + (np.asarray(col) + 0.5) * self.resolution,
                self.origin_y + (np.asarray(row) + 0.5) * self.resolution)

    def contains(self, row: int, col: int) -> bool:
        return 0 <= row < self.height and 0 <= col < self.width

    def clearance_at(self, x, y) -> np.ndarray:
        """Clearance [m] at map-frame points (their pixel); 0 outside the grid."""
        r = np.floor((np.asarray(y, dtype=float) - self.origin_y) / self.resolution)
        c = np.floor((np.asarray(x, dtype=float) - self.origin_x) / self.resolution)
        h, w = self.lethal.shape
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(np.shape(r), dtype=np.float32)
        out[inside] = self.clearance_m[r[inside].astype(np.int64), c[inside].astype(np.int64)]
        return out

    def segment_clear(self, x0: float, y0: float, x1: float, y1: float, clearance_m: float) -> bool:
        """True when every point of the segment (sampled every 0.2 pixel) keeps ``clearance_m``."""
        length = math.hypot(x1 - x0, y1 - y0)
        n = max(2, int(math.ceil(length / (0.2 * self.resolution))) + 1)
        t = np.linspace(0.0, 1.0, n)
        return bool(np.all(self.clearance_at(x0 + t * (x1 - x0), y0 + t * (y1 - y0)) >= clearance_m))

    def nearest_free(self, row: int, col: int, max_cells: int) -> tuple[int, int] | None:
        """The non-lethal pixel nearest (Euclidean, ties row-major) to (row, col) within
        ``max_cells`` pixels, or None. Searches a window, not the whole grid."""
        r0, r1 = max(0, row - max_cells), min(self.height, row + max_cells + 1)
        c0, c1 = max(0, col - max_cells), min(self.width, col + max_cells + 1)
        if r0 >= r1 or c0 >= c1:
            return None
        rows, cols = np.nonzero(~self.lethal[r0:r1, c0:c1])
        if rows.size == 0:
            return None
        d2 = (rows + r0 - row) ** 2 + (cols + c0 - col) ** 2
        i = int(np.argmin(d2))
        if d2[i] > max_cells * max_cells:
            return None
        return int(rows[i] + r0), int(cols[i] + c0)

    def to_cell_grid(self, stamp: float, max_cells: int = 1_000_000):
        """The planner's view for the TUI (schemas.CellGrid): lethal = occupied, unknown, free.

        Grids above ``max_cells`` are max-pooled by a whole factor (a block with any lethal
        pixel is occupied) so the message stays small.
        """
        from schemas import CellGrid

        k = 1
        while (self.height // k) * (self.width // k) > max_cells:
            k += 1
        h, w = self.height // k * k, self.width // k * k
        lethal = self.lethal[:h, :w].reshape(h // k, k, w // k, k).any(axis=(1, 3))
        known = self.known[:h, :w].reshape(h // k, k, w // k, k).any(axis=(1, 3))
        data = np.where(lethal, CellGrid.OCCUPIED, np.where(known, CellGrid.FREE, CellGrid.UNKNOWN)).astype(np.uint8)
        return CellGrid(stamp=float(stamp), resolution=self.resolution * k, width=w // k, height=h // k,
                        origin_x=self.origin_x, origin_y=self.origin_y, data=data)

    def reachable(self, a: tuple[int, int], b: tuple[int, int]) -> bool:
        """Both pixels non-lethal and in the same connected component."""
        la = self.labels[a]
        return bool(la > 0 and la == self.labels[b])


def planning_area(data_shape: tuple[int, int], resolution: float, origin_x: float, origin_y: float,
                  points: list[tuple[float, float]], margin_m: float, map_margin_m: float):
    """Pixel box (r0, c0, H, W) in map-pixel indices covering the map (+ ``map_margin_m``) and
    every point (+ ``margin_m``); r0/c0 may be negative (area below/left of the map)."""
    h, w = data_shape
    x_lo, y_lo = origin_x - map_margin_m, origin_y - map_margin_m
    x_hi, y_hi = origin_x + w * resolution + map_margin_m, origin_y + h * resolution + map_margin_m
    for px, py in points:
        x_lo, y_lo = min(x_lo, px - margin_m), min(y_lo, py - margin_m)
        x_hi, y_hi = max(x_hi, px + margin_m), max(y_hi, py + margin_m)
    c0 = math.floor((x_lo - origin_x) / resolution)
    r0 = math.floor((y_lo - origin_y) / resolution)
    c1 = math.ceil((x_hi - origin_x) / resolution)
    r1 = math.ceil((y_hi - origin_y) / resolution)
    return r0, c0, r1 - r0, c1 - c0


def _masks(data: np.ndarray, area, threshold: int):
    """(occupied, known) bool[H, W] of the planning area (padding = unknown)."""
    h_px, w_px = data.shape
    r0, c0, H, W = area
    occ = np.zeros((H, W), dtype=bool)
    known = np.zeros((H, W), dtype=bool)
    rs, cs = max(0, -r0), max(0, -c0)  # area pixel where map pixel (r0+rs) lands
    mr0, mc0 = max(0, r0), max(0, c0)
    mr1, mc1 = min(h_px, r0 + H), min(w_px, c0 + W)
    if mr1 > mr0 and mc1 > mc0:
        tile = data[mr0:mr1, mc0:mc1]
        occ[rs:rs + (mr1 - mr0), cs:cs + (mc1 - mc0)] = tile >= threshold
        known[rs:rs + (mr1 - mr0), cs:cs + (mc1 - mc0)] = tile >= 0
    return occ, known


def _layers(occ: np.ndarray, known: np.ndarray, resolution: float, options: CostmapOptions):
    """(clearance, lethal, inflation, cell_cost) of an occupied mask (any window of it)."""
    clip = np.float32(options.max_clearance_m)
    if occ.any():
        dist_px = cv2.distanceTransform(np.where(occ, 0, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        # the exact distance is sqrt(integer): snap to it, so a window and a full build agree bit for bit
        dist_px = np.sqrt(np.rint(np.square(dist_px, dtype=np.float64)))
        clearance = np.minimum(np.maximum(dist_px - 0.5, 0.0) * resolution, clip).astype(np.float32)
    else:
        clearance = np.full(occ.shape, clip, dtype=np.float32)
    lethal_m = options.lethal_m
    lethal = clearance < lethal_m
    if options.unknown == "lethal":
        lethal |= ~known & ~occ
    near = (clearance < options.inflation_radius_m) & ~lethal
    infl = np.zeros(occ.shape, dtype=np.float32)
    infl[near] = np.minimum(np.exp(-np.float32(options.cost_scaling_factor) * (clearance[near] - np.float32(lethal_m))),
                            np.float32(1.0))
    cell_cost = infl.astype(np.float64) * options.cost_weight
    return clearance, lethal, infl, cell_cost


def build_costmap(data: np.ndarray, resolution: float, origin_x: float, origin_y: float,
                  options: CostmapOptions = CostmapOptions(), *,
                  area: tuple[int, int, int, int] | None = None) -> Costmap:
    """Costmap of an occupancy grid (see the module docstring).

    area: (r0, c0, H, W) map-pixel box to build over (``planning_area``); default the map.
    Vectorised: one distance transform, one exp (connected components on first use).
    """
    data = np.asarray(data)
    if data.ndim != 2 or not (math.isfinite(resolution) and resolution > 0):
        raise ValueError("data must be a 2-D occupancy grid with resolution > 0")
    h_px, w_px = data.shape
    area = area if area is not None else (0, 0, h_px, w_px)
    r0, c0, H, W = area
    if H <= 0 or W <= 0:
        raise ValueError("planning area is empty")
    occ, known = _masks(data, area, options.occupied_threshold)
    clearance, lethal, infl, cell_cost = _layers(occ, known, resolution, options)
    return Costmap(lethal=lethal, inflation=infl, cell_cost=cell_cost, clearance_m=clearance, known=known,
                   occupied=occ, resolution=float(resolution), origin_x=origin_x + c0 * resolution,
                   origin_y=origin_y + r0 * resolution, options=options)


def update_costmap(cm: Costmap, data: np.ndarray, area: tuple[int, int, int, int],
                   max_window_share: float = 0.25):
    """Bring ``cm`` (built over the same ``area`` with the same options) up to date with ``data``
    in place, recomputing only a window around the pixels whose occupancy changed.

    Returns (rows, cols, old_lethal, old_cell_cost) of the pixels whose lethal flag or cost
    changed (possibly empty), or None when a local update does not apply (unknown = lethal,
    or a change so spread out that a full build is as cheap): the caller builds afresh.
    The result equals ``build_costmap`` (the clearance clip bounds every change's reach).
    """
    o = cm.options
    if o.unknown != "free":
        return None
    occ, known = _masks(np.asarray(data), area, o.occupied_threshold)
    cm.known[...] = known
    diff = occ != cm.occupied
    if not diff.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0)
    rows, cols = np.nonzero(diff)
    H, W = occ.shape
    reach = int(math.ceil(o.max_clearance_m / cm.resolution)) + 2
    w0, w1 = max(0, rows.min() - reach), min(H, rows.max() + reach + 1)  # output window
    v0, v1 = max(0, cols.min() - reach), min(W, cols.max() + reach + 1)
    if (w1 - w0) * (v1 - v0) > max_window_share * H * W:
        return None
    i0, i1 = max(0, w0 - reach), min(H, w1 + reach)  # input window
    j0, j1 = max(0, v0 - reach), min(W, v1 + reach)
    clearance, lethal, infl, cost = _layers(occ[i0:i1, j0:j1], known[i0:i1, j0:j1], cm.resolution, o)
    out = (slice(w0 - i0, w1 - i0), slice(v0 - j0, v1 - j0))
    win = (slice(w0, w1), slice(v0, v1))
    changed = (cm.lethal[win] != lethal[out]) | (cm.cell_cost[win] != cost[out])
    cr, cc = np.nonzero(changed)
    old_lethal = cm.lethal[win][cr, cc].copy()
    old_cost = cm.cell_cost[win][cr, cc].copy()
    cm.occupied[...] = occ
    cm.clearance_m[win] = clearance[out]
    cm.lethal[win] = lethal[out]
    cm.inflation[win] = infl[out]
    cm.cell_cost[win] = cost[out]
    if len(cr):
        cm._labels = None
    return cr + w0, cc + v0, old_lethal, old_cost
