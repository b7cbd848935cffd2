"""Where the robot can drive on a live SLAM map, and how far (along the grid) each cell is.

``Costmap.from_grid(data, resolution_m, origin_x_m, origin_y_m, options)`` classifies an
occupancy grid (``schemas.OccupancyGrid`` semantics: i1[H, W], row 0 at the lowest y, -1
unknown, 0..100 occupancy %):
- occupied: value >= ``occupied_threshold`` (65, ROS occupied_thresh 0.65);
- free: 0 <= value < ``free_threshold`` (50: the evidence says free; one lidar pass of the
  SLAM log-odds model gives 40);
- unknown: -1; values in between are neither (not driven through, not walls).
A cell is *traversable* when it is free and its centre keeps ``robot_radius_m +
clearance_margin_m`` from every occupied cell (an OpenCV distance transform). Unknown cells
are never traversable: exploration only plans over space it has seen, so a frontier that
looks close through unknown space does not look cheap.

``distances_from(x, y)`` runs one Dijkstra over the traversable cells (8-connected, steps of
1 and sqrt 2 cells, no corner cutting) from the robot's cell - or from the nearest
traversable cell within ``start_search_m`` when the robot's own cell reads blocked - and
returns the path distance [m] to every cell (inf = unreachable). The kernel is compiled with
numba when available (services/jit.py); a vectorised numpy relaxation is the fallback.
No zenoh, no printing.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.jit import lazy_kernel


@dataclass(frozen=True)
class CostmapOptions:
    """Traversability of a SLAM grid for a disc robot."""

    robot_radius_m: float = 0.20  # robot disc radius [m]
    clearance_margin_m: float = 0.05  # extra clearance on top of the radius [m]
    occupied_threshold: int = 65  # occupancy % at or above which a cell is a wall
    free_threshold: int = 50  # occupancy % below which a known cell is free
    start_search_m: float = 0.6  # a blocked robot cell plans from the nearest traversable cell this near [m]

    def __post_init__(self) -> None:
        if not (self.robot_radius_m >= 0 and self.clearance_margin_m >= 0):
            raise ValueError("costmap: robot_radius_m and clearance_margin_m must be >= 0")
        if not (0 < self.free_threshold <= self.occupied_threshold <= 100):
            raise ValueError("costmap: need 0 < free_threshold <= occupied_threshold <= 100")
        if not self.start_search_m >= 0:
            raise ValueError("costmap: start_search_m must be >= 0")


def _dijkstra_py(trav: np.ndarray, sr: int, sc: int) -> np.ndarray:
    """Dijkstra in cell units over bool trav[H, W] from (sr, sc); inf = unreachable."""
    h, w = trav.shape
    dist = np.full((h, w), np.inf)
    dist[sr, sc] = 0.0
    heap = [(0.0, sr, sc)]
    d8 = 1.4142135623730951
    steps = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
             (-1, -1, d8), (-1, 1, d8), (1, -1, d8), (1, 1, d8))
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr, dc, cost in steps:
            nr, nc = r + dr, c + dc
            if nr < 0 or nr >= h or nc < 0 or nc >= w or not trav[nr, nc]:
                continue
            if dr != 0 and dc != 0 and not (trav[r + dr, c] and trav[r, c + dc]):
                continue  # no corner cutting
            nd = d + cost
            if nd < dist[nr, nc]:
                dist[nr, nc] = nd
                heapq.heappush(heap, (nd, nr, nc))
    return dist


_kernel = lazy_kernel(_dijkstra_py)


def _dijkstra_numpy(trav: np.ndarray, sr: int, sc: int) -> np.ndarray:
    """The same distances by vectorised relaxation sweeps (fallback without numba)."""
    h, w = trav.shape
    dist = np.full((h + 2, w + 2), np.inf)
    ok = np.zeros((h + 2, w + 2), dtype=bool)
    ok[1:-1, 1:-1] = trav
    dist[sr + 1, sc + 1] = 0.0
    d8 = math.sqrt(2.0)
    inner = (slice(1, -1), slice(1, -1))
    while True:
        before = dist.copy()
        cand = dist[inner]
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            cand = np.minimum(cand, dist[1 + dr:h + 1 + dr, 1 + dc:w + 1 + dc] + 1.0)
        for dr, dc in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
            side = ok[1 + dr:h + 1 + dr, 1:-1] & ok[1:-1, 1 + dc:w + 1 + dc]
            step = np.where(side, dist[1 + dr:h + 1 + dr, 1 + dc:w + 1 + dc] + d8, np.inf)
            cand = np.minimum(cand, step)
        dist[inner] = np.where(trav, cand, np.inf)
        dist[sr + 1, sc + 1] = 0.0
        if np.array_equal(dist, before):
            return dist[inner]


def geodesic_cells(trav: np.ndarray, sr: int, sc: int) -> np.ndarray:
    """f8[H, W] path distance in cells from (sr, sc) over ``trav`` (8-connected, no corner cutting)."""
    trav = np.ascontiguousarray(trav, dtype=np.bool_)
    kernel = _kernel()
    if kernel is not None:
        return kernel(trav, int(sr), int(sc))
    return _dijkstra_numpy(trav, int(sr), int(sc))


def warm_up() -> None:
    """Compile (or load from cache) the Dijkstra kernel now, not on the first map."""
    geodesic_cells(np.ones((3, 3), dtype=bool), 1, 1)


@dataclass(frozen=True)
class Costmap:
    """A classified grid; all arrays i/bool/f[H, W], row 0 = lowest y (map frame)."""

    free: np.ndarray  # bool: known free
    occupied: np.ndarray  # bool: walls
    unknown: np.ndarray  # bool: never observed
    traversable: np.ndarray  # bool: free and clear of walls for the robot disc
    clearance_m: np.ndarray  # f4: distance from the cell centre to the nearest wall cell [m]
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    options: CostmapOptions

    @classmethod
    def from_grid(cls, data: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float,
                  options: CostmapOptions | None = None) -> "Costmap":
        o = options or CostmapOptions()
        d = np.asarray(data)
        if d.ndim != 2:
            raise ValueError(f"costmap: grid data must be 2-D (H, W), got shape {d.shape}")
        d = d.astype(np.int16)
        unknown = d < 0
        occupied = d >= o.occupied_threshold
        free = (d >= 0) & (d < o.free_threshold)
        if occupied.any():
            dist = cv2.distanceTransform((~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            clearance = np.maximum(dist - 0.5, 0.0).astype(np.float32) * float(resolution_m)
        else:
            clearance = np.full(d.shape, np.inf, dtype=np.float32)
        need = o.robot_radius_m + o.clearance_margin_m
        traversable = free & (clearance >= need)
        return cls(free, occupied, unknown, traversable, clearance, float(resolution_m), float(origin_x_m),
                   float(origin_y_m), o)

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """Map-frame (x, y) [m] -> (row, col) of the cell containing it (may lie outside)."""
        return (int(math.floor((y - self.origin_y_m) / self.resolution_m)),
                int(math.floor((x - self.origin_x_m) / self.resolution_m)))

    def cell_to_world(self, row, col):
        """(row, col) -> map-frame centre (x, y) [m]; scalars or arrays."""
        x = self.origin_x_m + (np.asarray(col, dtype=float) + 0.5) * self.resolution_m
        y = self.origin_y_m + (np.asarray(row, dtype=float) + 0.5) * self.resolution_m
        if np.ndim(x) == 0:
            return float(x), float(y)
        return x, y

    def contains(self, row: int, col: int) -> bool:
        h, w = self.shape
        return 0 <= row < h and 0 <= col < w

    def start_cell(self, x: float, y: float) -> tuple[int, int] | None:
        """The robot's cell, or the nearest traversable cell within ``start_search_m``; None if none."""
        r, c = self.world_to_cell(x, y)
        if self.contains(r, c) and self.traversable[r, c]:
            return r, c
        k = int(math.ceil(self.options.start_search_m / self.resolution_m))
        h, w = self.shape
        r0, r1 = max(0, r - k), min(h, r + k + 1)
        c0, c1 = max(0, c - k), min(w, c + k + 1)
        if r0 >= r1 or c0 >= c1:
            return None
        rows, cols = np.nonzero(self.traversable[r0:r1, c0:c1])
        if len(rows) == 0:
            return None
        d2 = (rows + r0 - r) ** 2 + (cols + c0 - c) ** 2
        i = int(np.argmin(d2))
        if d2[i] > k * k:
            return None
        return int(rows[i] + r0), int(cols[i] + c0)

    def distances_from(self, x: float, y: float) -> np.ndarray | None:
        """f8[H, W] path distance [m] from the robot at (x, y) to every cell (inf = unreachable);
        None when no traversable cell is near the robot."""
        start = self.start_cell(x, y)
        if start is None:
            return None
        return geodesic_cells(self.traversable, *start) * self.resolution_m

    def known_free_area_m2(self) -> float:
        """Known free area [m^2]."""
        return float(self.free.sum()) * self.resolution_m ** 2
