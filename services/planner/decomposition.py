"""Approximate cell decomposition ("enrejado de celdas") of an occupancy grid.

The thesis's decomposition (section 2.2 and 3.2.1): the map is cut into square cells
of side ``safety_distance_m``; a cell is occupied when the share of occupied map pixels
in it reaches ``perc_occupancy`` %, counting *partially* occupied pixels (occupancy
between the free and occupied thresholds) as occupied, conservatively; cells whose
pixels are all unknown are unknown, and count as free until seen; the outermost ring
of cells (the map border) is occupied, since an indoor robot cannot leave the map.

On top of that, a cell is *traversable* for a robot of radius ``robot_radius_m`` only
when its centre keeps ``required_clearance_m`` from every occupied pixel: moving between
the centres of two adjacent traversable cells then keeps the whole disc off the
obstacles (see ``required_clearance_m``). A* runs on ``traversable``; the published
CellGrid shows non-traversable cells as occupied, since that is what the planner avoids.

Cells are aligned to multiples of the cell size in the map frame, so the grid does not
shift when SLAM's map grows. Everything is vectorised (block reshape + sum, OpenCV
distance transform); no Python loop over pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from schemas import CellGrid

FREE, OCCUPIED, UNKNOWN = CellGrid.FREE, CellGrid.OCCUPIED, CellGrid.UNKNOWN


@dataclass(frozen=True)
class DecompositionOptions:
    """Cell decomposition parameters (thesis table names kept)."""

    safety_distance_m: float = 0.20  # cell side [m]; rounded to a whole number of map pixels
    perc_occupancy: float = 25.0  # % of blocked pixels at which a cell is occupied (> 0 px always needed)
    occupied_threshold: int = 65  # pixel occupancy >= this [0..100] is occupied (ROS occupied_thresh 0.65)
    free_threshold: int = 50  # pixel occupancy <= this is free (evidence says free, p <= 0.5); in between = partial
    robot_radius_m: float = 0.20  # robot disc radius [m]; 0 = the thesis's point robot
    clearance_margin_m: float = 0.05  # extra clearance on top of the geometric minimum [m]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.safety_distance_m) and self.safety_distance_m > 0):
            raise ValueError(f"safety_distance_m must be > 0, got {self.safety_distance_m}")
        if not (0.0 <= self.perc_occupancy <= 100.0):
            raise ValueError(f"perc_occupancy must be within 0..100 %, got {self.perc_occupancy}")
        if not (0 <= self.free_threshold < self.occupied_threshold <= 100):
            raise ValueError("thresholds must satisfy 0 <= free_threshold < occupied_threshold <= 100")
        if self.robot_radius_m < 0 or self.clearance_margin_m < 0:
            raise ValueError("robot_radius_m and clearance_margin_m must be >= 0")

    def required_clearance_m(self, cell_m: float) -> float:
        """Clearance a cell centre needs [m]: hypot(radius, cell/2) + margin, or 0 for a point robot.

        An obstacle within ``radius`` of a point on the segment between two adjacent
        cell centres is within hypot(radius, cell/2) of one of them (the worst case is
        a point beside the segment's middle), so that bound keeps the disc clear along
        straight moves, and diagonal moves (which need both side cells) too.
        """
        if self.robot_radius_m <= 0:
            return 0.0
        return math.hypot(self.robot_radius_m, cell_m / 2.0) + self.clearance_margin_m


@dataclass(frozen=True)
class Decomposition:
    """A cell grid over the map frame (row 0 = lowest y), plus the pixel clearance field.

    state: u1[h, w] thesis semantics (FREE / OCCUPIED / UNKNOWN), border occupied.
    traversable: bool[h, w] what A* may use (not occupied and centre clearance ok).
    cell_clearance_m: f4[h, w] distance from each cell centre to the nearest occupied pixel [m].
    cell_m: cell side [m]; origin_x, origin_y: map-frame corner of cell (0, 0) [m].
    pixel_clearance_m: f4[H, W] distance of each pixel centre to the nearest occupied
        pixel [m] on the padded pixel grid (``px_per_cell`` pixels per cell side,
        resolution ``cell_m / px_per_cell``, same origin); the grid edge counts as blocked.
    """

    state: np.ndarray
    traversable: np.ndarray
    cell_clearance_m: np.ndarray
    cell_m: float
    origin_x: float
    origin_y: float
    px_per_cell: int
    pixel_clearance_m: np.ndarray

    @property
    def height(self) -> int:
        return int(self.state.shape[0])

    @property
    def width(self) -> int:
        return int(self.state.shape[1])

    @property
    def resolution(self) -> float:
        """Pixel size of ``pixel_clearance_m`` [m]."""
        return self.cell_m / self.px_per_cell

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """Map-frame metres -> (row, col) cell index (may lie outside the grid)."""
        return (int(math.floor((y - self.origin_y) / self.cell_m)), int(math.floor((x - self.origin_x) / self.cell_m)))

    def cell_to_world(self, row, col):
        """(row, col) -> map-frame metres of the cell centre (arrays accepted)."""
        return (self.origin_x + (np.asarray(col) + 0.5) * self.cell_m,
                self.origin_y + (np.asarray(row) + 0.5) * self.cell_m)

    def contains(self, row: int, col: int) -> bool:
        return 0 <= row < self.height and 0 <= col < self.width

    def clearance_at(self, x, y) -> np.ndarray:
        """Clearance [m] at map-frame points (nearest pixel); 0 outside the grid."""
        res = self.resolution
        r = np.floor((np.asarray(y, dtype=float) - self.origin_y) / res).astype(np.int64)
        c = np.floor((np.asarray(x, dtype=float) - self.origin_x) / res).astype(np.int64)
        h, w = self.pixel_clearance_m.shape
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(np.shape(r), dtype=np.float32)
        out[inside] = self.pixel_clearance_m[r[inside], c[inside]]
        return out

    def segment_clear(self, x0: float, y0: float, x1: float, y1: float, clearance_m: float) -> bool:
        """True when every point of the segment (sampled at half a pixel) keeps ``clearance_m``."""
        length = math.hypot(x1 - x0, y1 - y0)
        n = max(2, int(math.ceil(length / (0.5 * self.resolution))) + 1)
        t = np.linspace(0.0, 1.0, n)
        return bool(np.all(self.clearance_at(x0 + t * (x1 - x0), y0 + t * (y1 - y0)) >= clearance_m))

    def nearest_traversable(self, row: int, col: int, max_cells: int | None = None) -> tuple[int, int] | None:
        """The traversable cell closest (Euclidean, ties by row-major order) to (row, col), or None."""
        rows, cols = np.nonzero(self.traversable)
        if rows.size == 0:
            return None
        d2 = (rows - row) ** 2 + (cols - col) ** 2
        i = int(np.argmin(d2))
        if max_cells is not None and d2[i] > max_cells * max_cells:
            return None
        return int(rows[i]), int(cols[i])

    def to_cell_grid(self, stamp: float) -> CellGrid:
        """The planner's view for the TUI: non-traversable cells reported as occupied."""
        data = self.state.copy()
        data[~self.traversable] = OCCUPIED
        return CellGrid(stamp=float(stamp), resolution=self.cell_m, width=self.width, height=self.height,
                        origin_x=self.origin_x, origin_y=self.origin_y, data=data)


def _axis_cells(lo: float, hi: float, origin: float, resolution: float, k: int) -> tuple[int, int]:
    """First pixel index (relative to the map's pixel 0) and number of cells covering [lo, hi]."""
    phase = int(round(-origin / resolution)) % k
    m0 = math.floor(((lo - origin) / resolution - phase) / k + 1e-9)
    m1 = math.ceil(((hi - origin) / resolution - phase) / k - 1e-9)
    return phase + m0 * k, max(1, m1 - m0)


def decompose(
    data: np.ndarray,
    resolution: float,
    origin_x: float,
    origin_y: float,
    options: DecompositionOptions = DecompositionOptions(),
    *,
    cover: tuple[float, float, float, float] | None = None,
) -> Decomposition:
    """Decompose an occupancy grid (i1/int [H, W], row 0 = lowest y, -1 unknown, 0..100).

    resolution [m/px]; origin_x/y: map-frame corner of pixel (0, 0) [m].
    cover: optional map-frame box (x_lo, y_lo, x_hi, y_hi) [m] the cell grid must cover
    too (robot, goal, a margin around a growing SLAM map); the added area is unknown (free).
    """
    data = np.asarray(data)
    if data.ndim != 2 or resolution <= 0:
        raise ValueError("data must be a 2-D occupancy grid with resolution > 0")
    k = max(1, int(round(options.safety_distance_m / resolution)))
    cell_m = k * resolution
    h_px, w_px = data.shape

    # world box to cover: the map, plus the requested box
    x_lo, y_lo = origin_x, origin_y
    x_hi, y_hi = origin_x + w_px * resolution, origin_y + h_px * resolution
    if cover is not None:
        x_lo, y_lo = min(x_lo, cover[0]), min(y_lo, cover[1])
        x_hi, y_hi = max(x_hi, cover[2]), max(y_hi, cover[3])
    # cell boundaries fall on (the map pixel nearest to) multiples of cell_m in the map
    # frame, so the cells do not shift when the map grows; whole pixels per cell
    px_c0, ncols = _axis_cells(x_lo, x_hi, origin_x, resolution, k)
    px_r0, nrows = _axis_cells(y_lo, y_hi, origin_y, resolution, k)
    H, W = nrows * k, ncols * k
    grid = np.full((H, W), -1, dtype=np.int16)
    # paste the map
    dr, dc = -px_r0, -px_c0  # map pixel (0,0) lands at grid pixel (dr, dc)
    rs, cs = max(0, dr), max(0, dc)
    re, ce = min(H, dr + h_px), min(W, dc + w_px)
    if re > rs and ce > cs:
        grid[rs:re, cs:ce] = data[rs - dr:re - dr, cs - dc:ce - dc]
    g_origin_x = origin_x + px_c0 * resolution
    g_origin_y = origin_y + px_r0 * resolution

    blocked = grid > options.free_threshold  # occupied or partially occupied (conservative)
    known = grid >= 0
    blocks = blocked.reshape(nrows, k, ncols, k)
    n_blocked = blocks.sum(axis=(1, 3))
    n_known = known.reshape(nrows, k, ncols, k).sum(axis=(1, 3))
    share_pct = n_blocked * (100.0 / (k * k))
    occupied = (n_blocked > 0) & (share_pct >= options.perc_occupancy)
    state = np.where(occupied, OCCUPIED, np.where(n_known == 0, UNKNOWN, FREE)).astype(np.uint8)
    state[0, :] = OCCUPIED
    state[-1, :] = OCCUPIED
    state[:, 0] = OCCUPIED
    state[:, -1] = OCCUPIED

    # clearance field: distance to the nearest occupied pixel, grid edge counted as occupied.
    # Partially occupied pixels count in the share above but are not inflated: SLAM leaves
    # sparse ones along grazing rays, and inflating each would wall off the unexplored area.
    src = np.zeros((H + 2, W + 2), dtype=np.uint8)
    src[1:-1, 1:-1] = grid < options.occupied_threshold
    dist_px = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    pixel_clearance = np.maximum(dist_px - 0.5, 0.0).astype(np.float32) * np.float32(resolution)
    # a cell centre's clearance: min over the (1 or 2)x(1 or 2) pixels at the block centre
    lo = (k - 1) // 2
    hi = k // 2
    centre = pixel_clearance.reshape(nrows, k, ncols, k)[:, lo:hi + 1, :, lo:hi + 1].min(axis=(1, 3))
    need = options.required_clearance_m(cell_m)
    traversable = (state != OCCUPIED) & (centre >= need)
    return Decomposition(state=state, traversable=traversable, cell_clearance_m=centre.astype(np.float32),
                         cell_m=cell_m, origin_x=g_origin_x, origin_y=g_origin_y, px_per_cell=k,
                         pixel_clearance_m=pixel_clearance)


def decompose_grid(grid, options: DecompositionOptions = DecompositionOptions(), **kwargs) -> Decomposition:
    """``decompose`` for a schemas.OccupancyGrid (or anything with data/resolution/origin_x/origin_y)."""
    return decompose(grid.data, grid.resolution, grid.origin_x, grid.origin_y, options, **kwargs)


def mark_points(data: np.ndarray, resolution: float, origin_x: float, origin_y: float,
                points_xy: np.ndarray, value: int = 100, out: np.ndarray | None = None) -> np.ndarray:
    """Copy of an occupancy grid with map-frame points (f[N, 2], e.g. scan hits) set to ``value``.

    Points outside the grid are ignored. Used to force a replan around an obstacle the
    latest scan shows before the map has it. ``out``: an i1 array of the grid's shape to copy
    into (reused between calls: no new allocation); a new one when None or of another shape.
    """
    if out is None or out.shape != np.shape(data) or out.dtype != np.int8:
        out = np.array(data, dtype=np.int8, copy=True)
    else:
        np.copyto(out, data, casting="unsafe")
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    if pts.size == 0:
        return out
    c = np.floor((pts[:, 0] - origin_x) / resolution).astype(np.int64)
    r = np.floor((pts[:, 1] - origin_y) / resolution).astype(np.int64)
    ok = (r >= 0) & (r < out.shape[0]) & (c >= 0) & (c < out.shape[1])
    out[r[ok], c[ok]] = value
    return out
