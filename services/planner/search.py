"""Exact, resumable A* on a costmap (8-connected, octile, no corner cutting), numba-compiled.

Move cost between pixels u and v (step L = 1 or sqrt 2 pixel sides):
``L * (1 + (cell_cost[u] + cell_cost[v]) / 2)`` -- length plus weight x inflation (costmap.py).
The cost is symmetric and >= L, so the octile distance is an admissible and *consistent*
heuristic: every node is expanded at most once (closed set) and the result is optimal for
that cost (tested against Dijkstra on random costmaps).

Replanning reuses the previous search (the idea of "Repeated A*" with a moving start, as in
Koenig & Likhachev's adaptive/fringe-retrieving variants, kept simple): the search runs
BACKWARD, from the goal towards the robot. While the costmap and goal stay the same, the
g-values of closed pixels are exact cost-to-goal; a replan from a new robot pixel that is
already closed is a walk along parent pointers (microseconds), and one that is not resumes
the search after re-keying the open list with the heuristic towards the new pixel
(consistent heuristics keep the result exact). A costmap change where pixels only got dearer
is repaired (``GoalSearch.repair``: the nodes whose parent chain runs through them are reset,
their valid neighbours reopened); a cheaper pixel or a new goal starts afresh.
Unreachable goals are answered before searching, from the costmap's connected components.

No Python loop over pixels outside the kernel; without numba the same kernel runs as
Python (slow; the Raspberry Pi never plans).
"""

from __future__ import annotations

import math

import numpy as np

from services.jit import compile_kernel, lazy, numba_error

from . import heap

_hpush, _hpop, _hsift, _hheapify = heap.heap_push, heap.heap_pop, heap.heap_sift, heap.heapify

SQRT2 = math.sqrt(2.0)
# neighbour order: N E S W (row-1, col+1, row+1, col-1), then NW NE SE SW
D_ROW = np.array([-1, 0, 1, 0, -1, -1, 1, 1], dtype=np.int64)
D_COL = np.array([0, 1, 0, -1, -1, 1, 1, -1], dtype=np.int64)

FOUND, UNREACHABLE, HEAP_FULL = 1, 0, -2


def _search_kernel(free, cost, wp, target, tr, tc, g, parent, seen, closed, hf, hg, hn, size, sid, rekey, offsets,
                   settle):
    """Run (or resume) the search until ``target`` is closed.

    free: u1[n] padded grid (1 = traversable; a blocked 1-pixel frame, no bounds checks);
    cost: f8[n] cell_cost; wp: padded width; target: flat index of the pixel to reach, (tr, tc)
    its padded row/col; g f8[n] and parent i4[n] (valid where seen i4[n] == sid: no reset
    between searches), closed i4[n] (== sid when closed in this search), hf/hg/hn: heap of
    (f, g, node) (heap.py), ``size`` entries used; rekey: recompute f for the new target and
    heapify first; settle: some
    closed g may still fall (after ``GoalSearch.relax``): a closed target is only final once no
    open entry can beat it (f >= g[target]), and a closed node whose g falls is reopened.
    Returns (status, size, expanded): status FOUND (1),
    UNREACHABLE (0, open list exhausted) or HEAP_FULL (-2: grow the heap and call again,
    nothing was lost).
    """
    cap = hf.shape[0]
    s2m1 = math.sqrt(2.0) - 1.0
    sq2 = math.sqrt(2.0)
    if closed[target] == sid and not settle:
        return 1, size, 0
    if rekey:
        m = 0
        for i in range(size):
            v = hn[i]
            if closed[v] == sid or seen[v] != sid or hg[i] > g[v]:  # closed, reset by a repair, or stale
                continue
            r = v // wp
            dr = abs(r - tr)
            dc = abs(v - r * wp - tc)
            if dr > dc:
                hv = dr + s2m1 * dc
            else:
                hv = dc + s2m1 * dr
            hf[m] = hg[i] + hv
            hg[m] = hg[i]
            hn[m] = v
            m += 1
        size = m
        _hheapify(hf, hg, hn, size)
    expanded = 0
    while size > 0:
        if size + 8 > cap:
            return -2, size, expanded
        if closed[target] == sid and hf[0] >= g[target]:
            return 1, size, expanded  # nothing open can improve the closed target
        u = hn[0]
        gu = hg[0]
        if u == target and gu <= g[u] and closed[u] != sid:
            return 1, size, expanded  # left on the heap unexpanded: a resumed search expands it
        size = _hpop(hf, hg, hn, size)
        if closed[u] == sid or gu > g[u]:
            continue
        closed[u] = sid
        expanded += 1
        cu = cost[u]
        o0 = free[u + offsets[0]] != 0
        o1 = free[u + offsets[1]] != 0
        o2 = free[u + offsets[2]] != 0
        o3 = free[u + offsets[3]] != 0
        for k in range(8):
            if k == 0:
                ok = o0
            elif k == 1:
                ok = o1
            elif k == 2:
                ok = o2
            elif k == 3:
                ok = o3
            elif k == 4:
                ok = o0 and o3
            elif k == 5:
                ok = o0 and o1
            elif k == 6:
                ok = o2 and o1
            else:
                ok = o2 and o3
            if not ok:
                continue
            v = u + offsets[k]
            if k >= 4 and free[v] == 0:
                continue
            if closed[v] == sid and not settle:
                continue
            step = 1.0 if k < 4 else sq2
            ng = gu + step * (1.0 + 0.5 * (cu + cost[v]))
            if seen[v] != sid or ng < g[v]:
                if closed[v] == sid:
                    closed[v] = sid - 1  # reopened: its g fell (after a relax)
                seen[v] = sid
                g[v] = ng
                parent[v] = u
                r = v // wp
                dr = abs(r - tr)
                dc = abs(v - r * wp - tc)
                if dr > dc:
                    hv = dr + s2m1 * dc
                else:
                    hv = dc + s2m1 * dr
                size = _hpush(hf, hg, hn, size, ng + hv, ng, v)
    return (1 if closed[target] == sid else 0), size, expanded


def _repair_kernel(offsets, parent, seen, closed, changed, n_changed, sid, root, queue, inv, max_reset):
    """Reset every node whose parent chain (towards the goal) runs through a changed pixel
    (``changed[:n_changed]``, padded flat indices), after some pixels got dearer.

    The nodes below a pixel in the search tree are found from it alone: a node's children are
    those of its 8 neighbours whose parent it is, so a breadth-first walk from the changed
    pixels visits exactly the reset set (no pass over the whole search). Reset nodes become
    unseen (their heap entries are dropped by the re-keying filter). Valid nodes keep exact g:
    their optimal paths did not change and every other path only got dearer; the valid closed
    nodes next to the reset region are un-closed, for the caller to reopen. Returns (m, b):
    ``queue`` (i4[n]) holds the m reset nodes, then the b boundary nodes; m = -1 when the goal
    itself changed or more than ``max_reset`` nodes depend on the change (start afresh: cheaper
    than resetting most of the search). ``inv`` (u1[n], all 0) is left all 0.
    """
    for i in range(n_changed):
        if changed[i] == root:
            return -1, 0
    m = 0
    for i in range(n_changed):
        u = changed[i]
        if seen[u] == sid and inv[u] == 0:
            inv[u] = 1
            queue[m] = u
            m += 1
    head = 0
    while head < m:
        u = queue[head]
        head += 1
        for k in range(8):
            v = u + offsets[k]
            if inv[v] == 0 and seen[v] == sid and parent[v] == u:
                inv[v] = 1
                queue[m] = v
                m += 1
        if m > max_reset:
            for i in range(m):
                inv[queue[i]] = 0
            return -1, 0
    for i in range(m):
        u = queue[i]
        seen[u] = sid - 1
        closed[u] = sid - 1
    # the valid closed nodes next to the reset region, listed after it (reopened by the caller)
    nb = m
    for i in range(m):
        u = queue[i]
        for k in range(8):
            v = u + offsets[k]
            if inv[v] == 0 and seen[v] == sid and closed[v] == sid:
                closed[v] = sid - 1
                queue[nb] = v
                nb += 1
    for i in range(m):
        inv[queue[i]] = 0
    return m, nb - m


def _walk_kernel(parent, start, root):
    """Flat indices from ``start`` along parent pointers to ``root`` inclusive."""
    m = 1
    u = start
    while u != root:
        u = parent[u]
        m += 1
        if m > parent.shape[0]:
            raise RuntimeError("parent pointers form a cycle")
    out = np.empty(m, dtype=np.int64)
    u = start
    for j in range(m):
        out[j] = u
        u = parent[u]
    return out


def _compile_kernels():
    """(search, walk, repair) compiled with numba, or the plain Python functions without it."""
    heap.bind(globals())  # the kernels call the compiled heap helpers
    s = compile_kernel(_search_kernel)
    w = compile_kernel(_walk_kernel)
    r = compile_kernel(_repair_kernel)
    return (s, w, r) if s is not None else (_search_kernel, _walk_kernel, _repair_kernel)


kernels = lazy(_compile_kernels)  # (search, walk, repair), compiled at the first call


def compiled() -> bool:
    """True when the numba kernels are in use."""
    return kernels()[0] is not _search_kernel


class PaddedGrid:
    """A traversability/cost grid in the kernels' layout, built once per costmap.

    free: bool[H, W] traversable; cell_cost: f8[H, W] >= 0 (ignored where not free).
    """

    def __init__(self, free: np.ndarray, cell_cost: np.ndarray | None = None):
        free = np.asarray(free)
        if free.ndim != 2:
            raise ValueError(f"free must be a 2-D grid, got shape {free.shape}")
        h, w = free.shape
        self.shape = (h, w)
        self.wp = w + 2
        fp = np.zeros((h + 2, self.wp), dtype=np.uint8)
        fp[1:-1, 1:-1] = free
        cp = np.zeros((h + 2, self.wp), dtype=np.float64)
        if cell_cost is not None:
            cell_cost = np.asarray(cell_cost, dtype=np.float64)
            if cell_cost.shape != free.shape:
                raise ValueError("free and cell_cost must have the same shape")
            if not np.all(np.isfinite(cell_cost[free.astype(bool)])) or np.any(cell_cost < 0):
                raise ValueError("cell_cost must be finite and >= 0 on free cells")
            cp[1:-1, 1:-1] = cell_cost
        self.free = fp.ravel()
        self.cost = cp.ravel()
        self.offsets = D_ROW * self.wp + D_COL

    @property
    def size(self) -> int:
        return int(self.free.shape[0])

    def flat(self, row: int, col: int) -> int:
        return (row + 1) * self.wp + col + 1

    def flat_many(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (np.asarray(rows, dtype=np.int64) + 1) * self.wp + np.asarray(cols, dtype=np.int64) + 1

    def update(self, rows: np.ndarray, cols: np.ndarray, free: np.ndarray, cost: np.ndarray) -> None:
        """Change some pixels in place (only safe for pixels no live search has touched)."""
        idx = self.flat_many(rows, cols)
        self.free[idx] = np.asarray(free, dtype=np.uint8)
        self.cost[idx] = np.where(np.asarray(free, bool), np.asarray(cost, dtype=np.float64), 0.0)

    def is_free(self, row: int, col: int) -> bool:
        h, w = self.shape
        return 0 <= row < h and 0 <= col < w and bool(self.free[self.flat(row, col)])


class Workspace:
    """Search arrays reused across searches of one grid size (no per-search reset: stamps)."""

    def __init__(self, n: int):
        self.n = n
        self.g = np.empty(n)
        self.parent = np.empty(n, dtype=np.int32)
        self.seen = np.zeros(n, dtype=np.int32)
        self.closed = np.zeros(n, dtype=np.int32)
        self.queue = np.empty(n, dtype=np.int32)  # scratch: nodes reset by a repair
        self.inv = np.zeros(n, dtype=np.uint8)  # scratch of the repair (left all 0)
        cap = max(1024, min(n, 1 << 16))
        self.hf = np.empty(cap)
        self.hg = np.empty(cap)
        self.hn = np.empty(cap, dtype=np.int32)
        self.sid = 0
        self.owner = None

    def grow_heap(self) -> None:
        cap = self.hf.shape[0] * 2
        for name in ("hf", "hg", "hn"):
            old = getattr(self, name)
            new = np.empty(cap, dtype=old.dtype)
            new[:old.shape[0]] = old
            setattr(self, name, new)

    def claim(self, owner) -> int:
        """A fresh search id for ``owner`` (any earlier owner's search is void)."""
        self.sid += 1
        if self.sid >= 2**31 - 1:
            self.seen[:] = 0
            self.closed[:] = 0
            self.sid = 1
        self.owner = owner
        return self.sid


class GoalSearch:
    """A backward search rooted at one goal pixel over one PaddedGrid.

    ``path_from(start)`` returns (cells i4[N, 2] start..goal, cost) or None; later calls reuse
    the search. Make a new GoalSearch when the grid or the goal changes; a Workspace passed in
    is reused (its previous owner becomes void).
    """

    def __init__(self, grid: PaddedGrid, goal: tuple[int, int], workspace: Workspace | None = None):
        self.grid = grid
        if workspace is None or workspace.n != grid.size:
            workspace = Workspace(grid.size)
        self.ws = workspace
        self.sid = workspace.claim(self)
        self.goal = (int(goal[0]), int(goal[1]))
        self.valid = grid.is_free(*self.goal)
        self._root = grid.flat(*self.goal)
        self._size = 0
        self._target = -1
        if self.valid:
            ws = self.ws
            ws.g[self._root] = 0.0
            ws.parent[self._root] = self._root
            ws.seen[self._root] = self.sid
            ws.hf[0] = 0.0
            ws.hg[0] = 0.0
            ws.hn[0] = self._root
            self._size = 1
        self._settle = False  # True once a relax may have left closed g-values too high
        self.expanded = 0  # total nodes expanded over all calls
        self.last_expanded = 0  # by the last path_from

    def repair(self, flat: np.ndarray) -> bool:
        """After the pixels at padded flat indices ``flat`` got dearer or blocked (grid already
        updated): reset what depended on them and keep the rest (exact). False: start afresh.

        A blocked pixel also marks its 8 neighbours: it may be the side cell of a diagonal move
        between two of them, which is no longer allowed."""
        if self.ws.owner is not self or not self.valid:
            return False
        _s, _w, repair = kernels()
        ws = self.ws
        flat = np.asarray(flat, dtype=np.int64)
        blocked = flat[self.grid.free[flat] == 0]
        if len(blocked):
            flat = np.unique(np.concatenate([flat, (blocked[:, None] + self.grid.offsets[None, :]).ravel()]))
        flat = np.unique(flat)
        n_reset, n_bound = repair(self.grid.offsets, ws.parent, ws.seen, ws.closed, flat, len(flat), self.sid,
                                  self._root, ws.queue, ws.inv, max(4096, self.expanded // 4))
        if n_reset < 0:
            return False
        if n_bound:  # reopen the valid closed nodes next to the reset region (expanded again towards it)
            self._push(ws.queue[n_reset:n_reset + n_bound].astype(np.int64))
        self._target = -1  # re-key on the next query
        self.last_reset = int(n_reset)
        return True

    def _push(self, nodes: np.ndarray) -> None:
        """Reopen ``nodes`` (seen by this search): expanded again with their g (re-keyed before use)."""
        ws = self.ws
        if len(nodes) == 0:
            return
        while self._size + len(nodes) + 8 > ws.hf.shape[0]:
            ws.grow_heap()
        ws.closed[nodes] = self.sid - 1
        k = self._size
        ws.hf[k:k + len(nodes)] = ws.g[nodes]
        ws.hg[k:k + len(nodes)] = ws.g[nodes]
        ws.hn[k:k + len(nodes)] = nodes
        self._size = k + len(nodes)

    def relax(self, flat: np.ndarray) -> bool:
        """After the pixels at padded flat indices ``flat`` got cheaper or freed (grid already
        updated): reopen every reached pixel in their 3 x 3 neighbourhoods (the end points of
        every edge that got cheaper, diagonals whose side cell was freed included), so the next
        queries propagate the lower costs; closed g-values that fall are reopened (exact, as
        LPA*: an open entry stands for every edge that may still improve a g). False: start
        afresh (the workspace went to another search)."""
        if self.ws.owner is not self or not self.valid:
            return False
        ws = self.ws
        flat = np.asarray(flat, dtype=np.int64)
        around = np.unique((flat[:, None] + np.concatenate([[0], self.grid.offsets])[None, :]).ravel())
        around = around[ws.seen[around] == self.sid]
        if len(around) == 0:
            return True
        self._push(around)
        self._target = -1  # re-key on the next query
        self._settle = True
        self.last_relaxed = int(len(around))
        return True

    def touched(self, flat: np.ndarray) -> np.ndarray:
        """bool per padded flat index: reached (seen or closed) by this search."""
        return self.ws.seen[flat] == self.sid

    def path_from(self, start: tuple[int, int]) -> tuple[np.ndarray, float] | None:
        """Optimal path from ``start`` (row, col) to the goal, or None (blocked or unreachable)."""
        if self.ws.owner is not self:
            raise RuntimeError("this search's workspace was reused by another search")
        sr, sc = int(start[0]), int(start[1])
        if not self.valid or not self.grid.is_free(sr, sc):
            return None
        gr = self.grid
        ws = self.ws
        t = gr.flat(sr, sc)
        search, walk, _repair = kernels()
        rekey = t != self._target
        self._target = t
        self.last_expanded = 0
        while True:
            status, self._size, exp = search(
                gr.free, gr.cost, gr.wp, t, sr + 1, sc + 1, ws.g, ws.parent, ws.seen, ws.closed, ws.hf, ws.hg,
                ws.hn, self._size, self.sid, rekey, gr.offsets, self._settle)
            self.last_expanded += int(exp)
            rekey = False
            if status != HEAP_FULL:
                break
            ws.grow_heap()
        self.expanded += self.last_expanded
        if status != FOUND:
            return None
        idx = walk(ws.parent, t, self._root)
        cells = np.stack([idx // gr.wp - 1, idx % gr.wp - 1], axis=1).astype(np.int32)
        return cells, float(ws.g[t])


def warm_up() -> None:
    """Compile / load the kernels now (the first call otherwise pays the compile)."""
    GoalSearch(PaddedGrid(np.ones((3, 3), bool), np.zeros((3, 3))), (2, 2)).path_from((0, 0))


def kernel_error() -> str | None:
    """Why the numba kernels are not used (None when they are)."""
    kernels()
    return numba_error()


def path_cost(cells: np.ndarray, cell_cost: np.ndarray) -> float:
    """Cost of a cell path under the move cost above (for tests and benches)."""
    c = np.asarray(cells, dtype=np.int64)
    if len(c) < 2:
        return 0.0
    d = np.abs(np.diff(c, axis=0))
    step = np.where((d[:, 0] == 1) & (d[:, 1] == 1), SQRT2, 1.0)
    cc = np.asarray(cell_cost, dtype=np.float64)[c[:, 0], c[:, 1]]
    return float(np.sum(step * (1.0 + 0.5 * (cc[:-1] + cc[1:]))))
