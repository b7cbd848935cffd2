"""A costmap at the map's own resolution: lethal footprint + inflation (Nav2 costmap_2d style).

Built from an occupancy grid (i1[H, W], row 0 = lowest y, -1 unknown, 0..100) padded to a
planning area (robot, goal, margins; the added area is unknown):

- **clearance** f4[H, W] [m]: exact distance from each pixel centre to the nearest occupied
  pixel square (``square_distance_px``: an exact Euclidean distance transform, OpenCV DIST_L2 +
  DIST_MASK_PRECISE, on the half-pixel lattice); the same measure the simulator uses for its
  collision disc, so "clearance >= radius" means "the disc centred there does not touch a wall".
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
    lethal_margin_m: float = 0.01  # lethal clearance on top of the radius [m] (pose noise, rasterisation)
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
    _data: np.ndarray | None = None  # the occupancy grid last applied (update_costmap compares against it)
    _flood: tuple | None = None  # scratch arrays of reachable_now
    version: int = 0  # incremented by every update_costmap that changed a pixel
    split: int = 1  # costmap pixels per map pixel side (set by the planner that split them)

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
        pixel is occupied) so the message stays small; split pixels (``split``) always are.
        """
        from schemas import CellGrid

        k = self.split  # split pixels pooled back: the view is at the map's resolution (or coarser)
        while (self.height // k) * (self.width // k) > max_cells:
            k += self.split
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

    def reachable_now(self, a: tuple[int, int], b: tuple[int, int], budget_px: int = 50_000) -> bool | None:
        """``reachable`` without relabelling the whole grid after a change: from the labels when
        they are current; otherwise two 4-connected floods, from a and from b in turn, each of
        at most ``budget_px`` pixels: True when they meet, False when one runs out of pixels
        (its whole component is known and the other pixel is not in it), None when both hit the
        budget (undecided: the caller's search will tell). Exact whenever it answers."""
        if self.lethal[a] or self.lethal[b]:
            return False
        if self._labels is not None:
            return self.reachable(a, b)
        if self._flood is None:
            n = self.lethal.size
            self._flood = (np.zeros(n, np.uint8), np.empty(budget_px + 4, np.int32), np.empty(budget_px + 4, np.int32))
        mark, qa, qb = self._flood
        if qa.shape[0] < budget_px + 4:
            qa = np.empty(budget_px + 4, np.int32)
            qb = np.empty(budget_px + 4, np.int32)
            self._flood = (mark, qa, qb)
        w = self.width
        res = _meet()(self.lethal.reshape(-1), w, a[0] * w + a[1], b[0] * w + b[1], int(budget_px), mark, qa, qb)
        return None if res < 0 else bool(res)


def _meet_kernel(lethal, w, a, b, budget, mark, qa, qb):
    """Bidirectional bounded flood (see Costmap.reachable_now): 1 met, 0 one side exhausted,
    -1 both over budget. ``mark`` (u1, all 0) is left all 0."""
    n = lethal.shape[0]
    if a == b:
        return 1
    mark[a] = 1
    mark[b] = 2
    qa[0] = a
    qb[0] = b
    ha = 0
    ta = 1
    hb = 0
    tb = 1
    result = -1
    while True:
        progressed = False
        for side in range(2):
            if side == 0:
                if ha >= ta:
                    result = 0
                    break
                if ta >= budget:
                    continue
                u = qa[ha]
                ha += 1
            else:
                if hb >= tb:
                    result = 0
                    break
                if tb >= budget:
                    continue
                u = qb[hb]
                hb += 1
            progressed = True
            me = 1 if side == 0 else 2
            r = u // w
            c = u - r * w
            for k in range(4):
                if k == 0:
                    if r == 0:
                        continue
                    v = u - w
                elif k == 1:
                    if c + 1 >= w:
                        continue
                    v = u + 1
                elif k == 2:
                    if u + w >= n:
                        continue
                    v = u + w
                else:
                    if c == 0:
                        continue
                    v = u - 1
                if lethal[v]:
                    continue
                m = mark[v]
                if m == me:
                    continue
                if m != 0:
                    result = 1
                    break
                mark[v] = me
                if side == 0:
                    qa[ta] = v
                    ta += 1
                else:
                    qb[tb] = v
                    tb += 1
            if result == 1:
                break
        if result >= 0 or not progressed:
            break
    for i in range(ta):
        mark[qa[i]] = 0
    for i in range(tb):
        mark[qb[i]] = 0
    return result


_meet_fn = None


def _meet():
    """The flood kernel, numba-compiled when available (plain Python otherwise)."""
    global _meet_fn
    if _meet_fn is None:
        from services.jit import compile_kernel

        _meet_fn = compile_kernel(_meet_kernel) or _meet_kernel
    return _meet_fn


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


def square_distance_px(occ: np.ndarray) -> np.ndarray:
    """f8[H, W]: exact distance [px] from each pixel centre to the nearest occupied pixel SQUARE
    (0 on occupied pixels), as the simulator's collision disc measures it.

    The nearest point of a square to a pixel centre has integer or half-integer coordinates
    (the centre's coordinates clamped to the square), so an exact Euclidean distance transform
    on the half-pixel lattice, where every occupied square marks its 3 x 3 lattice points,
    gives it exactly (halved) at the lattice points of the pixel centres.
    """
    h, w = occ.shape
    lattice = np.zeros((2 * h + 1, 2 * w + 1), dtype=np.uint8)
    lattice[1::2, 1::2] = occ
    lattice = cv2.dilate(lattice, np.ones((3, 3), np.uint8))
    dist = cv2.distanceTransform(1 - lattice, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1::2, 1::2]
    # the exact distance is sqrt(integer): snap to it, so a window and a full build agree bit for bit
    return np.sqrt(np.rint(np.square(dist, dtype=np.float64))) * 0.5


def _layers(occ: np.ndarray, known: np.ndarray, resolution: float, options: CostmapOptions):
    """(clearance, lethal, inflation, cell_cost) of an occupied mask (any window of it)."""
    clip = np.float32(options.max_clearance_m)
    if occ.any():
        clearance = np.minimum(square_distance_px(occ) * resolution, clip).astype(np.float32)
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
                   origin_y=origin_y + r0 * resolution, options=options, _data=data.copy())


def update_costmap(cm: Costmap, data: np.ndarray, area: tuple[int, int, int, int],
                   max_window_share: float = 0.25, tile_px: int = 64):
    """Bring ``cm`` (built over the same ``area`` with the same options) up to date with ``data``
    in place, recomputing only windows around the pixels whose occupancy changed.

    Changed pixels are grouped by ``tile_px`` tiles (tiles closer than the clearance reach
    form one group); each group's window is its changed pixels' bounding box plus the reach
    (``max_clearance_m``: the clip bounds how far a change acts), computed from that window
    plus the reach again. Returns (rows, cols, old_lethal, old_cell_cost) of the pixels whose
    lethal flag or cost changed (possibly empty), or None when a local update does not apply
    (unknown = lethal, another map shape, or changes so spread out that a full build is as
    cheap): the caller builds afresh. The result equals ``build_costmap`` (tested).
    """
    o = cm.options
    if o.unknown != "free":
        return None
    data = np.asarray(data)
    prev = cm._data
    H, W = cm.lethal.shape
    r0, c0 = area[0], area[1]
    if prev is None or prev.shape != data.shape or prev.dtype != data.dtype:
        occ, known = _masks(data, area, o.occupied_threshold)
        cm.known[...] = known
        diff = occ != cm.occupied
        rows, cols = np.nonzero(diff)
    else:  # only map pixels whose value changed can change a mask (one pass over the raw grid)
        flat = _changed_flat(data, prev)
        prev.reshape(-1)[flat] = data.reshape(-1)[flat]
        mr, mc = np.divmod(flat, data.shape[1])
        rows, cols = mr - r0, mc - c0
        inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
        rows, cols = rows[inside], cols[inside]
        vals = data[mr[inside], mc[inside]]
        cm.known[rows, cols] = vals >= 0
        new_occ = vals >= o.occupied_threshold
        keep = new_occ != cm.occupied[rows, cols]
        rows, cols = rows[keep], cols[keep]
        cm.occupied[rows, cols] = new_occ[keep]
        occ = cm.occupied
    if prev is None or prev.shape != data.shape or prev.dtype != data.dtype:
        cm._data = data.copy()
    if len(rows) == 0:
        cm.occupied[...] = occ
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0)
    cm.occupied[...] = occ
    reach = int(math.ceil(o.max_clearance_m / cm.resolution)) + 2
    windows = _change_windows(rows, cols, H, W, reach, tile_px)
    if sum((w1 - w0) * (v1 - v0) for w0, w1, v0, v1 in windows) > max_window_share * H * W:
        return None
    out_r, out_c, out_l, out_k = [], [], [], []
    for w0, w1, v0, v1 in windows:
        i0, i1 = max(0, w0 - reach), min(H, w1 + reach)  # input window
        j0, j1 = max(0, v0 - reach), min(W, v1 + reach)
        clearance, lethal, infl, cost = _layers(occ[i0:i1, j0:j1], cm.known[i0:i1, j0:j1], cm.resolution, o)
        out = (slice(w0 - i0, w1 - i0), slice(v0 - j0, v1 - j0))
        win = (slice(w0, w1), slice(v0, v1))
        changed = (cm.lethal[win] != lethal[out]) | (cm.cell_cost[win] != cost[out])
        cr, cc = np.nonzero(changed)
        out_r.append(cr + w0)
        out_c.append(cc + v0)
        out_l.append(cm.lethal[win][cr, cc].copy())
        out_k.append(cm.cell_cost[win][cr, cc].copy())
        cm.clearance_m[win] = clearance[out]
        cm.lethal[win] = lethal[out]
        cm.inflation[win] = infl[out]
        cm.cell_cost[win] = cost[out]
    cr = np.concatenate(out_r)
    if len(cr):
        cm._labels = None
        cm.version += 1
    return cr, np.concatenate(out_c), np.concatenate(out_l), np.concatenate(out_k)


def _changed_flat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Flat indices where two same-shape int8 grids differ: compared 8 pixels at a time (u8
    words), then only the differing words pixel by pixel."""
    a1 = np.ascontiguousarray(a).reshape(-1)
    b1 = np.ascontiguousarray(b).reshape(-1)
    if a1.dtype.itemsize != 1:
        return np.flatnonzero(a1 != b1)
    m = a1.shape[0] // 8 * 8
    words = np.flatnonzero(a1[:m].view(np.uint64) != b1[:m].view(np.uint64))
    idx = (words[:, None] * 8 + np.arange(8)).ravel()
    idx = idx[a1[idx] != b1[idx]]
    tail = m + np.flatnonzero(a1[m:] != b1[m:])
    return np.concatenate([idx, tail]) if len(tail) else idx


def _change_windows(rows: np.ndarray, cols: np.ndarray, H: int, W: int, reach: int, tile_px: int):
    """Output windows (w0, w1, v0, v1): changed pixels grouped by tiles (tiles within the reach
    of each other in one group), each group's bounding box grown by ``reach``, clipped."""
    tr, tc = rows // tile_px, cols // tile_px
    th, tw = (H + tile_px - 1) // tile_px, (W + tile_px - 1) // tile_px
    hit = np.zeros((th, tw), np.uint8)
    hit[tr, tc] = 1
    k = 2 * (reach // tile_px + 1) + 1  # tiles whose grown boxes may touch join one group
    grown = cv2.dilate(hit, np.ones((k, k), np.uint8))
    _n, lab = cv2.connectedComponents(grown, connectivity=8)
    g = lab[tr, tc]
    order = np.argsort(g, kind="stable")
    g_sorted = g[order]
    cut = np.flatnonzero(np.diff(g_sorted)) + 1
    out = []
    for idx in np.split(order, cut):
        rr, cc = rows[idx], cols[idx]
        out.append((max(0, int(rr.min()) - reach), min(H, int(rr.max()) + reach + 1),
                    max(0, int(cc.min()) - reach), min(W, int(cc.max()) + reach + 1)))
    return out
