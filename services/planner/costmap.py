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
  without corner cutting is also 4-connected), so an unreachable goal is answered at once.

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

    @property
    def lethal_m(self) -> float:
        """Clearance below which a pixel is lethal [m]."""
        return self.robot_radius_m + self.lethal_margin_m


@dataclass(frozen=True)
class Costmap:
    """A costmap over the map frame (row 0 = lowest y); see the module docstring.

    resolution [m/px]; origin_x, origin_y: map-frame corner of pixel (0, 0) [m];
    cell_cost f8[H, W]: ``cost_weight * inflation`` (0 on lethal pixels, never used there);
    known bool[H, W]: pixel observed in the map (not unknown, not padding).
    """

    lethal: np.ndarray
    inflation: np.ndarray
    cell_cost: np.ndarray
    clearance_m: np.ndarray
    labels: np.ndarray
    known: np.ndarray
    resolution: float
    origin_x: float
    origin_y: float
    options: CostmapOptions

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
        """True when every point of the segment (sampled every half pixel) keeps ``clearance_m``."""
        length = math.hypot(x1 - x0, y1 - y0)
        n = max(2, int(math.ceil(length / (0.5 * self.resolution))) + 1)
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


def build_costmap(data: np.ndarray, resolution: float, origin_x: float, origin_y: float,
                  options: CostmapOptions = CostmapOptions(), *,
                  area: tuple[int, int, int, int] | None = None) -> Costmap:
    """Costmap of an occupancy grid (see the module docstring).

    area: (r0, c0, H, W) map-pixel box to build over (``planning_area``); default the map.
    Vectorised: one distance transform, one exp, one connected-components pass.
    """
    data = np.asarray(data)
    if data.ndim != 2 or not (math.isfinite(resolution) and resolution > 0):
        raise ValueError("data must be a 2-D occupancy grid with resolution > 0")
    h_px, w_px = data.shape
    r0, c0, H, W = area if area is not None else (0, 0, h_px, w_px)
    if H <= 0 or W <= 0:
        raise ValueError("planning area is empty")
    # occupied / unknown masks on the planning area (padding = unknown)
    occ = np.zeros((H, W), dtype=bool)
    known = np.zeros((H, W), dtype=bool)
    rs, cs = max(0, -r0), max(0, -c0)  # area pixel where map pixel (r0+rs) lands
    mr0, mc0 = max(0, r0), max(0, c0)
    mr1, mc1 = min(h_px, r0 + H), min(w_px, c0 + W)
    if mr1 > mr0 and mc1 > mc0:
        tile = data[mr0:mr1, mc0:mc1]
        occ[rs:rs + (mr1 - mr0), cs:cs + (mc1 - mc0)] = tile >= options.occupied_threshold
        known[rs:rs + (mr1 - mr0), cs:cs + (mc1 - mc0)] = tile >= 0
    src = np.where(occ, 0, 1).astype(np.uint8)
    if occ.any():
        dist_px = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    else:
        dist_px = np.full((H, W), float(H + W), dtype=np.float32)
    clearance = np.maximum(dist_px - np.float32(0.5), np.float32(0.0)) * np.float32(resolution)
    lethal_m = options.lethal_m
    lethal = clearance < lethal_m
    if options.unknown == "lethal":
        lethal |= ~known & ~occ
    infl = np.exp(-np.float32(options.cost_scaling_factor) * (clearance - np.float32(lethal_m)))
    infl = np.where((clearance < options.inflation_radius_m) & ~lethal, np.minimum(infl, 1.0), 0.0)
    infl = infl.astype(np.float32)
    cell_cost = (infl.astype(np.float64) * options.cost_weight)
    _n, labels = cv2.connectedComponents((~lethal).astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    return Costmap(lethal=lethal, inflation=infl, cell_cost=cell_cost, clearance_m=clearance, labels=labels,
                   known=known, resolution=float(resolution), origin_x=origin_x + c0 * resolution,
                   origin_y=origin_y + r0 * resolution, options=options)
