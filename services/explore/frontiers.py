"""Frontiers on a live SLAM map: free cells next to unknown space, grouped into regions.

A *frontier cell* (Yamauchi, "A Frontier-Based Approach for Autonomous Exploration", 1997) is a
known-free cell with at least one unknown cell among its 8 neighbours (``Costmap`` decides
free / unknown). Frontier cells are grouped into 8-connected components (OpenCV connected
components); a component smaller than ``min_size_m`` (cell count x resolution, i.e. its
length for a one-cell-wide frontier) is noise and dropped. A component longer than
``max_length_m`` is cut along its principal axis into equal pieces, so a long corridor edge
yields several goals instead of one centroid far from any of it.

Each ``Frontier`` carries its cells, its centroid, its *middle* (the member cell nearest the
centroid: a point that is on the frontier, unlike the centroid of a curved one) and its
*expected information gain*: the unknown area [m^2] within ``gain_radius_m`` (a square
window, from an integral image) of the middle - what a scan from there could reveal - and its
*pocket*: the area [m^2] of the largest 8-connected unknown region it borders. A small pocket is
unknown space enclosed by what is mapped around it (a lidar shadow behind a box, a sliver along
a wall): whatever the robot drives there for, it cannot see more than that.
Everything is vectorised; the only Python loop runs over components, not cells.
No zenoh, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .costmap import Costmap


@dataclass(frozen=True)
class FrontierOptions:
    """Frontier detection parameters."""

    min_size_m: float = 0.30  # smaller components (cells x resolution) are dropped [m]
    max_length_m: float = 3.0  # longer components are cut into pieces of at most this [m]
    gain_radius_m: float = 1.5  # half side of the window where unknown area counts as gain [m]

    def __post_init__(self) -> None:
        if not (self.min_size_m >= 0 and self.max_length_m > 0 and self.gain_radius_m >= 0):
            raise ValueError("frontiers: need min_size_m >= 0, max_length_m > 0, gain_radius_m >= 0")


@dataclass(frozen=True)
class Frontier:
    """One frontier region (map frame)."""

    cells: np.ndarray  # i8[N, 2] (row, col) of its cells
    size_m: float  # cells x resolution [m]
    centroid: tuple[float, float]  # mean of the cell centres (x, y) [m]
    middle: tuple[float, float]  # the member cell nearest the centroid (x, y) [m]
    middle_cell: tuple[int, int]  # its (row, col)
    gain_m2: float  # unknown area within gain_radius_m of the middle [m^2]
    pocket_m2: float = math.inf  # area of the largest connected unknown region it borders [m^2]


_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1])  # the 8 neighbours
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1])


def frontier_mask(costmap: Costmap) -> np.ndarray:
    """bool[H, W]: free cells with an unknown 8-neighbour (the grid edge does not count)."""
    unknown_near = cv2.dilate(costmap.unknown.astype(np.uint8), np.ones((3, 3), np.uint8),
                              borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return costmap.free & unknown_near


def _box_sum(integral: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int, shape) -> np.ndarray:
    h, w = shape
    r0 = np.clip(rows - k, 0, h)
    r1 = np.clip(rows + k + 1, 0, h)
    c0 = np.clip(cols - k, 0, w)
    c1 = np.clip(cols + k + 1, 0, w)
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def _pieces(rows: np.ndarray, cols: np.ndarray, max_cells: float) -> list[np.ndarray]:
    """Index arrays cutting one component into pieces along its principal axis."""
    n = len(rows)
    pts = np.stack([rows, cols], axis=1).astype(np.float64)
    centred = pts - pts.mean(axis=0)
    if n < 3:
        return [np.arange(n)]
    cov = centred.T @ centred / n
    _vals, vecs = np.linalg.eigh(cov)
    axis = vecs[:, -1]
    s = centred @ axis
    extent = float(s.max() - s.min())
    count = max(1, int(math.ceil(extent / max_cells)))
    if count == 1:
        return [np.arange(n)]
    bins = np.minimum(((s - s.min()) / (extent / count)).astype(np.int64), count - 1)
    order = np.argsort(bins, kind="stable")
    splits = np.searchsorted(bins[order], np.arange(1, count))
    return [part for part in np.split(order, splits) if len(part)]


def find_frontiers(costmap: Costmap, options: FrontierOptions | None = None) -> list[Frontier]:
    """Frontier regions of ``costmap``, largest first (see the module docstring)."""
    o = options or FrontierOptions()
    mask = frontier_mask(costmap)
    if not mask.any():
        return []
    res = costmap.resolution_m
    n, labels, stats, _centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    rows, cols = np.nonzero(mask)
    lab = labels[rows, cols]
    order = np.argsort(lab, kind="stable")
    rows, cols, lab = rows[order], cols[order], lab[order]
    bounds = np.searchsorted(lab, np.arange(1, n + 1))
    integral = cv2.integral(costmap.unknown.astype(np.uint8)).astype(np.int64)
    _n, unknown_labels, unknown_stats, _c = cv2.connectedComponentsWithStats(
        costmap.unknown.astype(np.uint8), connectivity=8)
    pocket_area = unknown_stats[:, cv2.CC_STAT_AREA].astype(np.float64) * res * res
    pocket_area[0] = 0.0  # label 0: known cells
    h, w = costmap.shape
    k = int(round(o.gain_radius_m / res))
    min_cells = o.min_size_m / res
    max_cells = max(1.0, o.max_length_m / res)
    out: list[Frontier] = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_cells:
            continue
        r_i, c_i = rows[bounds[i - 1]:bounds[i]], cols[bounds[i - 1]:bounds[i]]
        for part in _pieces(r_i, c_i, max_cells):
            if len(part) < min_cells:
                continue
            pr, pc = r_i[part], c_i[part]
            mr, mc = pr.mean(), pc.mean()
            j = int(np.argmin((pr - mr) ** 2 + (pc - mc) ** 2))
            cx, cy = costmap.cell_to_world(mc, mr)
            middle_cell = (int(pr[j]), int(pc[j]))
            mx, my = costmap.cell_to_world(middle_cell[0], middle_cell[1])
            gain = float(_box_sum(integral, np.array([middle_cell[0]]), np.array([middle_cell[1]]), k,
                                  costmap.shape)[0]) * res * res
            nr = np.clip(pr[:, None] + _DR[None, :], 0, h - 1)
            nc = np.clip(pc[:, None] + _DC[None, :], 0, w - 1)
            pocket = float(pocket_area[unknown_labels[nr, nc]].max())
            out.append(Frontier(cells=np.stack([pr, pc], axis=1).astype(np.int64), size_m=len(part) * res,
                                centroid=(float(cx), float(cy)), middle=(float(mx), float(my)),
                                middle_cell=middle_cell, gain_m2=gain, pocket_m2=pocket))
    out.sort(key=lambda f: -f.size_m)
    return out
