"""A* over a boolean occupancy grid (Hart, Nilsson & Raphael 1968).

Pure function, no I/O: ``astar(free, start, goal, connectivity=8, heuristic="octile")``
returns an :class:`AStarResult` (cell path and its cost) or ``None`` when the goal
cannot be reached -- never a fake path.

Grid and moves
--------------
``free`` is ``bool[H, W]`` indexed ``[row, col]``; cells are nodes. A straight move
costs 1 (one cell side), a diagonal move ``sqrt(2)``. With 8-connectivity a
diagonal move needs both side cells free (no corner cutting), so a path never
squeezes between two cells that touch only at a corner.

Heuristics (``HEURISTICS``), admissibility per connectivity
-----------------------------------------------------------
- ``manhattan`` ``|dr| + |dc|``: exact lower bound on 4-connected grids (the
  thesis's default). On 8-connected grids it OVERESTIMATES diagonal stretches
  (2 vs sqrt 2), so it is *not* admissible there: the search is faster and
  greedier but the cost may exceed the optimum (bounded by sqrt(2) x optimal).
- ``euclidean`` ``hypot(dr, dc)``: admissible and consistent for both.
- ``octile`` ``max + (sqrt2 - 1) * min``: the exact free-space distance on an
  8-connected grid, admissible and consistent for both; the best choice for 8.

Tie-breaking is deterministic: open nodes are ordered by ``(f, -g, flat cell
index)``, i.e. among equal ``f`` the node farther from the start (closer to the goal)
wins, then the lower row-major index. The key is unique, so both kernels pop nodes in
the same order and return the same path. Nodes whose ``g`` improves are reopened, so results stay optimal for
admissible heuristics even when the heuristic is not consistent.

Kernels
-------
The search loop runs in a numba-compiled kernel when numba is importable (same
algorithm, same tie-breaking, same result as the pure-Python kernel), because a
heap-based A* in CPython is ~50x slower than compiled code and misses the
planner's speed target on large grids (see docs/planner.md). The pure-Python
kernel is the fallback (e.g. a Raspberry Pi without numba) and the reference
the tests compare against. ``LASERNAV_ASTAR_KERNEL=python|numba|auto`` forces one.
"""

from __future__ import annotations

import heapq
import math
import os
from dataclasses import dataclass

import numpy as np

from services.jit import compile_kernel, numba_error

from . import heap

_hpush, _hpop, _hsift, _hheapify = heap.heap_push, heap.heap_pop, heap.heap_sift, heap.heapify

HEURISTICS = ("manhattan", "euclidean", "octile")
CONNECTIVITIES = (4, 8)
SQRT2 = math.sqrt(2.0)

# neighbour order (row, col offsets): straight moves first, then diagonals.
_D_ROW = np.array([-1, 0, 1, 0, -1, -1, 1, 1], dtype=np.int64)
_D_COL = np.array([0, 1, 0, -1, -1, 1, 1, -1], dtype=np.int64)
_D_COST = np.array([1.0, 1.0, 1.0, 1.0, SQRT2, SQRT2, SQRT2, SQRT2])
# for diagonal k (index 4..7): indices of the two straight moves that flank it
_SIDE_A = np.array([0, 0, 0, 0, 0, 0, 2, 2], dtype=np.int64)
_SIDE_B = np.array([0, 0, 0, 0, 3, 1, 1, 3], dtype=np.int64)
_SIDE_A_L = _SIDE_A.tolist()
_SIDE_B_L = _SIDE_B.tolist()


@dataclass(frozen=True)
class AStarResult:
    """A found path.

    cells: int32[N, 2] (row, col) from start to goal inclusive.
    cost: path cost in cell sides (straight 1, diagonal sqrt 2).
    expanded: nodes expanded (popped, not stale) during the search.
    """

    cells: np.ndarray
    cost: float
    expanded: int


def heuristic_code(name: str) -> int:
    """Index of a heuristic name in ``HEURISTICS`` (ValueError on unknown)."""
    try:
        return HEURISTICS.index(name)
    except ValueError:
        raise ValueError(f"heuristic {name!r} unknown; use one of {', '.join(HEURISTICS)}") from None


def heuristic_value(code: int, dr: float, dc: float) -> float:
    """Heuristic distance in cell sides for a displacement (dr, dc)."""
    dr = abs(dr)
    dc = abs(dc)
    if code == 0:
        return dr + dc
    if code == 1:
        return math.sqrt(dr * dr + dc * dc)
    return max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)


# --------------------------------------------------------------------------- python kernel


def _astar_python(free, start, goal, connectivity, hcode):
    """Reference kernel: heapq on flat lists, same order as the array kernel.

    Returns (parent, cost, expanded) or None.
    """
    h_, w_ = free.shape
    flat = free.ravel().tolist()
    n = h_ * w_
    g = [math.inf] * n
    parent = [-1] * n
    s = start[0] * w_ + start[1]
    t = goal[0] * w_ + goal[1]
    gr, gc = goal
    drs = _D_ROW.tolist()
    dcs = _D_COL.tolist()
    costs = _D_COST.tolist()
    hv = heuristic_value
    g[s] = 0.0
    heap = [(hv(hcode, start[0] - gr, start[1] - gc), -0.0, s)]
    expanded = 0
    pop = heapq.heappop
    push = heapq.heappush
    while heap:
        _, neg_g, u = pop(heap)
        gu = -neg_g
        if gu > g[u]:
            continue  # stale entry
        expanded += 1
        if u == t:
            return parent, g[t], expanded
        ur, uc = divmod(u, w_)
        ok = [False] * 4
        for k in range(4):
            vr, vc = ur + drs[k], uc + dcs[k]
            ok[k] = 0 <= vr < h_ and 0 <= vc < w_ and flat[vr * w_ + vc]
        for k in range(connectivity):
            if k < 4:
                if not ok[k]:
                    continue
            elif not (ok[_SIDE_A_L[k]] and ok[_SIDE_B_L[k]]):
                continue
            vr, vc = ur + drs[k], uc + dcs[k]
            v = vr * w_ + vc
            if k >= 4 and not flat[v]:
                continue
            ng = gu + costs[k]
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                push(heap, (ng + hv(hcode, vr - gr, vc - gc), -ng, v))
    return None


# --------------------------------------------------------------------------- numba kernel


def _astar_array_kernel(free_pad, wp, s, t, tr, tc, connectivity, hcode, offsets, d_row, d_col, d_cost, cap):
    """Array kernel (numba-compiled). Binary heap (heap.py) on unique (f, -g, node) keys, lazy deletion.

    free_pad: bool[(H+2)*(W+2)] row-major with a blocked 1-cell frame (no bounds
    checks); s, t: padded flat indices; tr, tc: goal (row, col) in the padded grid;
    offsets: flat index deltas of the moves; cap: heap capacity (arrays are never
    reallocated inside the loop, which would cost numba refcounting on every access).
    An entry whose g is above the node's best g is stale and skipped (no closed set:
    a node reopens when its g improves). Returns (path of padded flat indices from s
    to t, cost, expanded); an empty path and cost -1 when unreachable, cost -2 when
    the heap overflowed (retry with a larger cap).
    """
    n = free_pad.shape[0]
    g = np.full(n, np.inf)
    parent = np.empty(n, dtype=np.int64)
    hf = np.empty(cap)
    hg = np.empty(cap)
    hn = np.empty(cap, dtype=np.int64)
    sqrt2m1 = math.sqrt(2.0) - 1.0
    g[s] = 0.0
    parent[s] = s
    dr0 = abs(s // wp - tr); dc0 = abs(s % wp - tc)
    if hcode == 0: h0 = dr0 + dc0 + 0.0
    elif hcode == 1: h0 = math.sqrt(dr0 * dr0 + dc0 * dc0)
    else: h0 = max(dr0, dc0) + sqrt2m1 * min(dr0, dc0)
    size = _hpush(hf, hg, hn, 0, h0, 0.0, s)
    expanded = 0; found = False
    while size > 0:
        u = hn[0]; gu = hg[0]
        size = _hpop(hf, hg, hn, size)
        if gu > g[u]:
            continue
        expanded += 1
        if u == t:
            found = True; break
        ur = u // wp; uc = u - ur * wp
        o0 = free_pad[u + offsets[0]]; o1 = free_pad[u + offsets[1]]
        o2 = free_pad[u + offsets[2]]; o3 = free_pad[u + offsets[3]]
        for k in range(connectivity):
            if k == 0:
                if not o0: continue
            elif k == 1:
                if not o1: continue
            elif k == 2:
                if not o2: continue
            elif k == 3:
                if not o3: continue
            elif k == 4:
                if not (o0 and o3): continue
            elif k == 5:
                if not (o0 and o1): continue
            elif k == 6:
                if not (o2 and o1): continue
            else:
                if not (o2 and o3): continue
            v = u + offsets[k]
            if k >= 4 and not free_pad[v]: continue
            ng = gu + d_cost[k]
            if ng < g[v]:
                g[v] = ng; parent[v] = u
                dr = abs(ur + d_row[k] - tr); dc = abs(uc + d_col[k] - tc)
                if hcode == 0: hv = dr + dc + 0.0
                elif hcode == 1: hv = math.sqrt(dr * dr + dc * dc)
                else: hv = max(dr, dc) + sqrt2m1 * min(dr, dc)
                fv = ng + hv
                if size == cap:
                    return np.empty(0, dtype=np.int64), -2.0, expanded
                size = _hpush(hf, hg, hn, size, fv, ng, v)
    if not found:
        return np.empty(0, dtype=np.int64), -1.0, expanded
    m = 1; u = t
    while u != s:
        u = parent[u]; m += 1
    path = np.empty(m, dtype=np.int64); u = t
    for j in range(m - 1, -1, -1):
        path[j] = u; u = parent[u]
    return path, g[t], expanded


_numba_kernel = None


def _get_numba_kernel():
    """Compile (or load from numba's on-disk cache) the array kernel; None if numba is missing."""
    global _numba_kernel
    if _numba_kernel is None and numba_error() is None:
        heap.bind(globals())  # the kernel calls the compiled heap helpers
        _numba_kernel = compile_kernel(_astar_array_kernel)
    return _numba_kernel


def available_kernels() -> tuple[str, ...]:
    """Kernels usable in this interpreter: always "python", plus "numba" if installed."""
    return ("python", "numba") if _get_numba_kernel() is not None else ("python",)


def default_kernel() -> str:
    """The kernel ``kernel="auto"`` resolves to (env ``LASERNAV_ASTAR_KERNEL`` may force one)."""
    forced = os.environ.get("LASERNAV_ASTAR_KERNEL", "auto").strip().lower()
    if forced in ("python", "numba"):
        return forced
    return "numba" if _get_numba_kernel() is not None else "python"


def warm_up(kernel: str = "auto") -> None:
    """Compile/load the numba kernels now (first call otherwise pays ~1-3 s, or ~0.1 s cached)."""
    grid = np.ones((3, 3), dtype=bool)
    for conn in CONNECTIVITIES:
        astar(grid, (0, 0), (2, 2), connectivity=conn, kernel=kernel)
    if kernel in ("auto", "numba") and _get_numba_kernel() is not None:
        astar(grid, (0, 0), (2, 2), connectivity=8, heuristic="manhattan")  # the plain numba kernel too


def _reconstruct(parent, s: int, t: int, w_: int) -> np.ndarray:
    out = [t]
    u = t
    while u != s:
        u = int(parent[u])
        out.append(u)
    out.reverse()
    idx = np.asarray(out, dtype=np.int64)
    return np.stack([idx // w_, idx % w_], axis=1).astype(np.int32)


def check_grid(free) -> np.ndarray:
    """``free`` as a 2-D bool array; ValueError naming the problem for anything else.

    Only dtype bool is accepted: 0/1 integer grids would be guesses (is 1 free or occupied?),
    and float grids may hold inf / nan / -1, which once planned straight through walls.
    """
    arr = np.asarray(free)
    if arr.dtype != np.bool_:
        raise ValueError(f"free must be a boolean grid (True = traversable), got dtype {arr.dtype}; "
                         "convert explicitly, e.g. grid == 0 or occupancy < 50")
    if arr.ndim != 2:
        raise ValueError(f"free must be a 2-D grid, got shape {arr.shape}")
    return arr


def check_cell(cell, name: str) -> tuple[int, int]:
    """(row, col) of integers (Python or numpy ints, or integral floats); ValueError otherwise."""
    try:
        seq = tuple(cell)
    except TypeError:
        raise ValueError(f"{name} must be a (row, col) pair of integers, got {cell!r}") from None
    if len(seq) != 2:
        raise ValueError(f"{name} must be a (row, col) pair of integers, got {cell!r}")
    out = []
    for v in seq:
        if isinstance(v, (bool, np.bool_)):
            raise ValueError(f"{name} must be a (row, col) pair of integers, got {cell!r}")
        if isinstance(v, (int, np.integer)):
            out.append(int(v))
            continue
        if isinstance(v, (float, np.floating)) and math.isfinite(v) and float(v).is_integer():
            out.append(int(v))
            continue
        raise ValueError(f"{name} cells must be integers (row, col), got {cell!r}: a float is not truncated "
                         "silently; convert world coordinates with floor() first")
    return out[0], out[1]


def astar(
    free: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    connectivity: int = 8,
    heuristic: str = "octile",
    kernel: str = "auto",
) -> AStarResult | None:
    """Shortest path between two cells of ``free`` (bool[H, W], True = traversable).

    start, goal: (row, col) integers. Returns None when either cell is outside the grid or
    blocked, or when no path exists. Raises ValueError for a bad connectivity,
    heuristic or kernel name, a grid that is not 2-D boolean, or cells that are not integers.
    """
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    hcode = heuristic_code(heuristic)
    free = check_grid(free)
    h_, w_ = free.shape
    sr, sc = check_cell(start, "start")
    tr, tc = check_cell(goal, "goal")
    for r, c in ((sr, sc), (tr, tc)):
        if not (0 <= r < h_ and 0 <= c < w_) or not free[r, c]:
            return None
    s = sr * w_ + sc
    t = tr * w_ + tc
    if s == t:
        return AStarResult(np.array([[sr, sc]], dtype=np.int32), 0.0, 0)
    if kernel == "auto":
        kernel = default_kernel()  # not jps: faster in mazes, slower in open rooms (docs/planner.md)
    if kernel == "jps":
        return _astar_jps(free, sr, sc, tr, tc, hcode, connectivity)
    if kernel == "numba":
        fn = _get_numba_kernel()
        if fn is None:
            raise ValueError(f"kernel 'numba' unavailable: {numba_error()}")
        wp = w_ + 2
        pad = np.zeros((h_ + 2, wp), dtype=np.bool_)
        pad[1:-1, 1:-1] = free
        offsets = _D_ROW * wp + _D_COL
        cap = max(4096, h_ * w_ // 2)
        while True:
            path, cost, expanded = fn(
                pad.ravel(), wp, (sr + 1) * wp + sc + 1, (tr + 1) * wp + tc + 1, tr + 1, tc + 1,
                connectivity, hcode, offsets, _D_ROW, _D_COL, _D_COST, cap,
            )
            if cost != -2.0:
                break
            cap *= 4
        if cost < 0:
            return None
        cells = np.stack([path // wp - 1, path % wp - 1], axis=1).astype(np.int32)
        return AStarResult(cells, float(cost), int(expanded))
    if kernel != "python":
        raise ValueError(f"kernel {kernel!r} unknown; use auto, python, numba or jps")
    found = _astar_python(free.astype(bool, copy=False), (sr, sc), (tr, tc), connectivity, hcode)
    if found is None:
        return None
    parent, cost, expanded = found
    return AStarResult(_reconstruct(parent, s, t, w_), float(cost), int(expanded))


def _jps_available() -> bool:
    from . import jps

    return jps.kernel() is not None


def _astar_jps(free, sr, sc, tr, tc, hcode, connectivity) -> AStarResult | None:
    """Jump point search (jps.py): same optimal cost, 8-connected only, octile/euclidean."""
    from . import jps

    if connectivity != 8 or hcode == 0:
        raise ValueError("kernel 'jps' needs connectivity 8 and an admissible heuristic (octile or euclidean)")
    fn = jps.kernel()
    if fn is None:
        raise ValueError(f"kernel 'jps' unavailable: {numba_error()}")
    h_, w_ = free.shape
    wp = w_ + 2
    pad = np.zeros((h_ + 2, wp), dtype=np.uint8)
    pad[1:-1, 1:-1] = free
    rows, cols = jps.boards(pad)
    cap = max(4096, h_ * w_ // 16)
    while True:
        pts, cost, expanded = fn(pad.ravel(), wp, rows, cols, (sr + 1) * wp + sc + 1, (tr + 1) * wp + tc + 1,
                                 hcode, cap)
        if cost != -2.0:
            break
        cap *= 4
    if cost < 0:
        return None
    cells = jps.fill_cells(pts // wp - 1, pts % wp - 1)
    return AStarResult(cells, path_cost(cells), int(expanded))


def path_cost(cells: np.ndarray) -> float:
    """Cost of a cell path (straight 1, diagonal sqrt 2), in cell sides."""
    cells = np.asarray(cells, dtype=np.int64)
    if len(cells) < 2:
        return 0.0
    d = np.abs(np.diff(cells, axis=0))
    diag = (d[:, 0] == 1) & (d[:, 1] == 1)
    return float(np.count_nonzero(~diag) + SQRT2 * np.count_nonzero(diag))
