"""Viewpoints: where the robot must stand to see a frontier, not the frontier cell itself.

The lidar sees a frontier's unknown side from metres away; driving onto the frontier (what
Yamauchi's rule does) adds the last stretch to every goal and zig-zags to the walls of a
room. Following the viewpoints of FUEL (Zhou et al. 2021) and TARE (Cao et al. 2021), a
frontier's goal is the reachable cell nearest the robot by path distance, within
``view_m`` of the frontier's middle, from which a share of the frontier's *unknown edge*
(the unknown cells 8-adjacent to its cells) is visible by ray casting on the live map: a
straight line from the cell to the unknown cell crosses known-free cells only (walls and
unknown space block it).

``first_visible(free, cand_rows, cand_cols, tgt_rows, tgt_cols, need)``: the index of the first
candidate (the caller sorts them by path distance) that sees at least ``need`` of the targets,
-1 if none does; integer Bresenham lines, numba when available (services/jit.py), the same
Python code otherwise. ``unknown_edge(costmap, frontier, max_cells)``: the targets, an evenly
spaced deterministic subsample. No zenoh, no printing.
"""

from __future__ import annotations

import numpy as np

from services.jit import lazy_kernel


def _first_visible_py(free: np.ndarray, cand_rows: np.ndarray, cand_cols: np.ndarray, tgt_rows: np.ndarray,
                      tgt_cols: np.ndarray, need: int) -> int:
    n = len(tgt_rows)
    for k in range(len(cand_rows)):
        r0, c0 = cand_rows[k], cand_cols[k]
        seen = 0
        for j in range(n):
            if seen + (n - j) < need:
                break
            # walk the Bresenham line (inlined: numba compiles one function)
            r1, c1 = tgt_rows[j], tgt_cols[j]
            dr = abs(r1 - r0)
            dc = abs(c1 - c0)
            sr = 1 if r1 > r0 else -1
            sc = 1 if c1 > c0 else -1
            err = dr - dc
            r, c = r0, c0
            ok = True
            while not (r == r1 and c == c1):
                if not (r == r0 and c == c0) and not free[r, c]:
                    ok = False
                    break
                e2 = 2 * err
                if e2 > -dc:
                    err -= dc
                    r += sr
                if e2 < dr:
                    err += dr
                    c += sc
            if ok:
                seen += 1
                if seen >= need:
                    return k
    return -1


_kernel = lazy_kernel(_first_visible_py)


def first_visible(free: np.ndarray, cand_rows, cand_cols, tgt_rows, tgt_cols, need: int,
                  use_kernel: bool = True) -> int:
    """Index of the first candidate cell from which at least ``need`` target cells are visible
    over ``free`` (bool[H, W]; the cells strictly between must be free), -1 if none."""
    cand_rows = np.ascontiguousarray(cand_rows, dtype=np.int64)
    cand_cols = np.ascontiguousarray(cand_cols, dtype=np.int64)
    tgt_rows = np.ascontiguousarray(tgt_rows, dtype=np.int64)
    tgt_cols = np.ascontiguousarray(tgt_cols, dtype=np.int64)
    if len(cand_rows) == 0 or need > len(tgt_rows):
        return -1
    if need <= 0:
        return 0
    kernel = _kernel() if use_kernel else None
    fn = kernel if kernel is not None else _first_visible_py
    return int(fn(np.ascontiguousarray(free, dtype=np.bool_), cand_rows, cand_cols, tgt_rows, tgt_cols, int(need)))


def unknown_edge(unknown: np.ndarray, cells: np.ndarray, max_cells: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the unknown cells 8-adjacent to ``cells`` (i8[N, 2]), at most ``max_cells``
    of them, evenly spaced in (row, col) order (deterministic)."""
    h, w = unknown.shape
    offs = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], dtype=np.int64)
    nb = (cells[:, None, :] + offs[None, :, :]).reshape(-1, 2)
    inside = (nb[:, 0] >= 0) & (nb[:, 0] < h) & (nb[:, 1] >= 0) & (nb[:, 1] < w)
    nb = nb[inside]
    nb = nb[unknown[nb[:, 0], nb[:, 1]]]
    if len(nb) == 0:
        return nb[:, 0], nb[:, 1]
    nb = np.unique(nb, axis=0)
    if len(nb) > max_cells:
        nb = nb[np.linspace(0, len(nb) - 1, max_cells).round().astype(np.int64)]
    return nb[:, 0], nb[:, 1]


def warm_up() -> None:
    """Compile (or load from cache) the visibility kernel now."""
    free = np.ones((3, 3), dtype=bool)
    first_visible(free, [0], [0], [2], [2], 1)


__all__ = ["first_visible", "unknown_edge", "warm_up"]
