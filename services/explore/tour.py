"""Tour ordering of frontiers: which one to visit first so that visiting all of them is short.

The greedy rules (nearest frontier, or distance against gain) look one goal ahead. On floor
plans that are trees of rooms this leaves a room with a frontier behind and comes back for it
later across the map. Following Kulich et al. ("Distance-based exploration ... using TSP",
2011) and the global tour of TARE / FUEL, the explorer orders the candidate frontiers as an
open travelling-salesman path that starts at the robot and is measured in path distances on
the costmap, and drives to the first frontier of that path; the rest of the tour is re-planned
at the next selection (receding horizon).

- ``path_matrix(traversable, cells)``: the grid path distance [cells] between every pair of
  cells (one Dijkstra per cell, 8-connected, no corner cutting, stopping as soon as every
  other cell is settled, numba when available), symmetrised by the minimum of both directions.
- ``open_tour(start, between)``: the order of the nodes minimising ``start[o0] + sum
  between[o_k, o_k+1]``: exact (Held-Karp dynamic programme) up to ``EXACT_MAX`` nodes, else
  nearest-neighbour construction improved by 2-opt and or-opt moves (deterministic: ties
  resolve to the lower index).
No zenoh, no printing.
"""

from __future__ import annotations

import heapq

import numpy as np

from services.jit import lazy_kernel

EXACT_MAX = 8  # open tours of up to this many nodes are solved exactly


def _targets_py(trav: np.ndarray, sr: int, sc: int, slot: np.ndarray, n_targets: int) -> np.ndarray:
    """Dijkstra [cells] over bool trav[H, W] from (sr, sc) until every cell with ``slot`` >= 0 is
    settled; returns f8[n_targets], the distance to target ``slot[r, c]`` (inf = unreachable)."""
    h, w = trav.shape
    out = np.full(n_targets, np.inf)
    dist = np.full((h, w), np.inf)
    dist[sr, sc] = 0.0
    heap = [(0.0, sr, sc)]
    d8 = 1.4142135623730951
    left = n_targets
    while heap and left > 0:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        k = slot[r, c]
        if k >= 0 and out[k] == np.inf:
            out[k] = d
            left -= 1
        for i in range(8):
            dr = (-1, 1, 0, 0, -1, -1, 1, 1)[i]
            dc = (0, 0, -1, 1, -1, 1, -1, 1)[i]
            nr, nc = r + dr, c + dc
            if nr < 0 or nr >= h or nc < 0 or nc >= w or not trav[nr, nc]:
                continue
            if dr != 0 and dc != 0:
                if not (trav[r + dr, c] and trav[r, c + dc]):
                    continue  # no corner cutting
                nd = d + d8
            else:
                nd = d + 1.0
            if nd < dist[nr, nc]:
                dist[nr, nc] = nd
                heapq.heappush(heap, (nd, nr, nc))
    return out


_kernel = lazy_kernel(_targets_py)


def path_matrix(traversable: np.ndarray, cells: list[tuple[int, int]], use_kernel: bool = True,
                sources: int | None = None) -> np.ndarray:
    """f8[S, N] grid path distance [cells] from the first S = ``sources`` (default all N) of the
    given (row, col) cells to every one of them over ``traversable`` (inf = not connected); the
    square part is symmetrised (minimum of both directions), zero diagonal. Each Dijkstra stops
    once every cell is settled. The cells themselves count as traversable."""
    n = len(cells)
    m = n if sources is None else max(0, min(int(sources), n))
    out = np.full((m, n), np.inf)
    if n == 0 or m == 0:
        return out
    trav = np.ascontiguousarray(traversable, dtype=np.bool_).copy()
    slot = np.full(trav.shape, -1, dtype=np.int64)
    first: dict[tuple[int, int], int] = {}  # duplicate cells share the first one's slot
    for k, (r, c) in enumerate(cells):
        trav[r, c] = True
        first.setdefault((int(r), int(c)), k)
    for (r, c), k in first.items():
        slot[r, c] = k
    kernel = _kernel() if use_kernel else None
    fn = kernel if kernel is not None else _targets_py
    cols = [first[(int(r), int(c))] for r, c in cells]
    for k in range(m):
        r, c = cells[k]
        row = fn(trav, int(r), int(c), slot, n)
        out[k] = row[cols]
    square = np.minimum(out[:, :m], out[:, :m].T)
    np.fill_diagonal(square, 0.0)
    out[:, :m] = square
    return out


def tour_length(start: np.ndarray, between: np.ndarray, order, end=None) -> float:
    """start[o0] + sum between[o_k, o_k+1] (+ end[o_last])."""
    if len(order) == 0:
        return 0.0
    total = float(start[order[0]])
    for a, b in zip(order[:-1], order[1:]):
        total += float(between[a, b])
    if end is not None:
        total += float(end[order[-1]])
    return total


def _held_karp(start: np.ndarray, between: np.ndarray, end: np.ndarray) -> list[int]:
    n = len(start)
    full = 1 << n
    cost = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int64)
    for j in range(n):
        cost[1 << j, j] = start[j]
    for mask in range(1, full):
        row = cost[mask]
        for j in range(n):
            cj = row[j]
            if not (mask >> j) & 1 or cj == np.inf:
                continue
            for k in range(n):
                if (mask >> k) & 1:
                    continue
                nm = mask | (1 << k)
                v = cj + between[j, k]
                if v < cost[nm, k]:
                    cost[nm, k] = v
                    parent[nm, k] = j
    mask = full - 1
    j = int(np.argmin(cost[mask] + end))
    order = []
    while j >= 0:
        order.append(j)
        pj = int(parent[mask, j])
        mask &= ~(1 << j)
        j = pj
    return order[::-1]


def _improve(start: np.ndarray, between: np.ndarray, order: list[int], end: np.ndarray) -> list[int]:
    """2-opt (reverse a stretch) and or-opt (move a run of 1-3 nodes, either way round) until no
    move shortens the path; O(1) length change per move on the path [S] + order + [E], where S is
    the start and E the end (``end``: distance from every node; zeros = a free end)."""
    n = len(order)
    a = np.zeros((n + 2, n + 2))
    a[1:n + 1, 1:n + 1] = between
    a[0, 1:n + 1] = a[1:n + 1, 0] = start
    a[1:n + 1, n + 1] = a[n + 1, 1:n + 1] = end
    a[0, n + 1] = a[n + 1, 0] = np.inf
    p = [0] + [k + 1 for k in order] + [n + 1]
    eps = 1e-9
    improved = True
    while improved:
        improved = False
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                d = a[p[i - 1], p[j]] + a[p[i], p[j + 1]] - a[p[i - 1], p[i]] - a[p[j], p[j + 1]]
                if d < -eps:
                    p[i:j + 1] = p[i:j + 1][::-1]
                    improved = True
        for size in (1, 2, 3):
            i = 1
            while i + size - 1 <= n:
                first, last = p[i], p[i + size - 1]
                prev, nxt = p[i - 1], p[i + size]
                gain = a[prev, first] + a[last, nxt] - a[prev, nxt]
                best, where, flip = -eps, -1, False
                for k in range(0, n + 1):  # insert between p[k] and p[k + 1], outside the run
                    if i - 1 <= k <= i + size - 1:
                        continue
                    u, v = p[k], p[k + 1]
                    for fl, (x, y) in ((False, (first, last)), (True, (last, first))):
                        d = a[u, x] + a[y, v] - a[u, v] - gain
                        if d < best:
                            best, where, flip = d, k, fl
                if where >= 0:
                    run = p[i:i + size]
                    if flip:
                        run = run[::-1]
                    rest = p[:i] + p[i + size:]
                    k = where if where < i else where - size
                    p = rest[:k + 1] + run + rest[k + 1:]
                    improved = True
                i += 1
    return [k - 1 for k in p[1:-1]]


def open_tour(start, between, end=None) -> list[int]:
    """Visiting order of N nodes for a path from a fixed start: ``start`` f8[N] distance start ->
    node, ``between`` f8[N, N] symmetric distances (inf = use start[i] + start[j], the way through
    the start), ``end`` f8[N] the distance from each node to where the path must end (None: it
    may end anywhere; inf = through the start). Exact up to EXACT_MAX nodes, else greedy +
    2-opt / or-opt."""
    start = np.asarray(start, dtype=np.float64)
    between = np.asarray(between, dtype=np.float64).copy()
    n = len(start)
    if end is None:
        end = np.zeros(n)
    else:
        end = np.asarray(end, dtype=np.float64)
        finite = np.isfinite(end)
        if not finite.all():  # i -> start -> j -> end bounds the way from i to the end
            through = float(np.min(start[finite] + end[finite])) if finite.any() else 0.0
            end = np.where(finite, end, start + through)
    if n <= 1:
        return list(range(n))
    via = start[:, None] + start[None, :]
    between = np.where(np.isfinite(between), np.minimum(between, via), via)
    if n <= EXACT_MAX:
        return _held_karp(start, between, end)
    order = [int(np.argmin(start))]
    left = set(range(n)) - {order[0]}
    while left:
        last = order[-1]
        nxt = min(left, key=lambda k: (between[last, k], k))
        order.append(nxt)
        left.remove(nxt)
    return _improve(start, between, order, end)


def warm_up() -> None:
    """Compile (or load from cache) the Dijkstra kernel now."""
    trav = np.ones((3, 3), dtype=bool)
    path_matrix(trav, [(0, 0), (2, 2)])


__all__ = ["EXACT_MAX", "open_tour", "path_matrix", "tour_length", "warm_up"]
