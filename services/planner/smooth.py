"""Path smoothing within clearance: greedy string pulling on the costmap's clearance field.

The A* path (pixel centres, 8-connected) zig-zags; from each kept waypoint the next one is
the farthest later path pixel whose straight segment (and its copies 0.3 px to either side)
keeps, at every sample (a fifth of a pixel
apart), a clearance of at least ``min(target_m, the smallest clearance of the path pixels it
replaces)``. So the smoothed path never runs closer to a wall than the A* path did at that
stretch, and where there is room it keeps ``target_m``; segments are capped at
``max_segment_px`` so the check stays linear in the path length. numba-compiled (plain
Python without numba).
"""

from __future__ import annotations

import math

import numpy as np

from services.jit import compile_kernel


def _smooth_kernel(cells, clearance, target, max_seg):
    """Indices (into cells) of the kept waypoints: first and last always kept."""
    n = cells.shape[0]
    keep = np.empty(n, dtype=np.int64)
    m = 0
    keep[m] = 0
    m += 1
    i = 0
    h = clearance.shape[0]
    w = clearance.shape[1]
    while i < n - 1:
        best = i + 1
        path_min = min(clearance[cells[i, 0], cells[i, 1]], clearance[cells[i + 1, 0], cells[i + 1, 1]])
        j = i + 2
        while j < n and j - i <= max_seg:
            cj = clearance[cells[j, 0], cells[j, 1]]
            if cj < path_min:
                path_min = cj
            need = target if target < path_min else path_min
            r0 = cells[i, 0] + 0.5
            c0 = cells[i, 1] + 0.5
            dr = cells[j, 0] - cells[i, 0]
            dc = cells[j, 1] - cells[i, 1]
            length = math.sqrt(dr * dr + dc * dc)
            k = int(math.ceil(length * 5.0)) + 1  # every 0.2 px: no pixel corner is skipped unseen
            nr = -dc / length * 0.3  # 0.3 px to either side: a segment grazing a pixel corner
            nc = dr / length * 0.3  # counts the pixels on both sides (a robot never tracks it exactly)
            ok = True
            for s in range(1, k):
                f = s / k
                for side in (-1.0, 0.0, 1.0):
                    r = int(math.floor(r0 + f * dr + side * nr))
                    c = int(math.floor(c0 + f * dc + side * nc))
                    if r < 0 or r >= h or c < 0 or c >= w or clearance[r, c] < need:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
            best = j
            j += 1
        keep[m] = best
        m += 1
        i = best
    return keep[:m]


_kernel = None


def _get_kernel():
    global _kernel
    if _kernel is None:
        _kernel = compile_kernel(_smooth_kernel) or _smooth_kernel
    return _kernel


def smooth_cells(cells: np.ndarray, clearance_m: np.ndarray, target_m: float, max_segment_px: int = 200) -> np.ndarray:
    """Kept waypoints (rows of ``cells``, i[M, 2]) of a pixel path; see the module docstring.

    cells: i[N, 2] (row, col) path pixels; clearance_m: f4[H, W] [m] (costmap.clearance_m);
    target_m: clearance to keep where there is room [m].
    """
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if len(cells) <= 2:
        return cells.copy()
    idx = _get_kernel()(cells, np.ascontiguousarray(clearance_m, dtype=np.float32), np.float32(target_m),
                        int(max_segment_px))
    return cells[idx]


def warm_up() -> None:
    """Compile / load the kernel now."""
    smooth_cells(np.array([[0, 0], [1, 1], [2, 2]]), np.ones((3, 3), np.float32), 0.5)
