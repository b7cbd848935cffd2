"""Jump point search (Harabor & Grastien, AAAI 2011) for 8-connected grids without corner cutting.

Same problem as ``astar.astar`` with 8-connectivity (straight 1, diagonal sqrt 2, a diagonal
needs both side cells free) and the same optimal cost, found with far fewer heap operations on
uniform-cost grids: from each expanded node the search *jumps* along straight and diagonal
rays, skipping the nodes every optimal path can bypass (symmetric paths), and only pushes
"jump points" (nodes with a forced neighbour, or the goal). Neighbour pruning and forced
neighbours follow the no-corner-cutting rules (as PathFinding.js ``JPFMoveDiagonallyIfNoObstacles``):
moving straight, a node is a jump point when a side cell is free while the cell behind it on
that side is blocked; moving diagonally, when a straight jump from it finds one. The cost is
exact (tested against Dijkstra and our A* on random grids); the cell path between jump points
is filled in (straight or diagonal runs, vectorised). Straight jumps scan 64 cells a step on
row / column bitboards (``boards``, ``_scan``: the first blocked, forced or target cell from a
trailing / leading zero count). Uniform cost only: the costmap planner uses search.py.
numba-compiled; no pure-Python twin (the A* kernels are the fallback).
"""

from __future__ import annotations

import math

import numpy as np

from services.jit import bind_compiled, compile_kernel, lazy

from . import heap

try:  # count trailing / leading zeros of a u8 word (one instruction); numba only
    from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros
except ImportError:  # pragma: no cover - no numba: the kernel is not used
    leading_zeros = trailing_zeros = None

_hpush, _hpop, _hsift, _hheapify = heap.heap_push, heap.heap_pop, heap.heap_sift, heap.heapify


def _scan(board, line, p0, d, tp):
    """Straight jump along one line of a bitboard: the first stop position from ``p0`` (inclusive)
    in direction ``d`` (+1 / -1), or -1 when a blocked cell comes first.

    board: u8[L, nw] (bit p % 64 of word p // 64 = cell p of the line is free); lines ``line - 1``
    and ``line + 1`` are its two sides. A stop is the target position ``tp`` (-1: none on this
    line) or a forced neighbour: a side cell free while the side cell one step back is blocked.
    64 cells per step (trailing / leading zero counts); the blocked frame ends every scan.
    """
    nw = board.shape[1]
    one = np.uint64(1)
    s63 = np.uint64(63)
    full = ~np.uint64(0)
    k = p0 >> 6
    b = np.uint64(p0 & 63)
    a = line - 1
    c = line + 1
    first = True
    if d > 0:
        while k < nw:
            rw = board[line, k]
            uw = board[a, k]
            dw = board[c, k]
            up = uw << one
            dp = dw << one
            if k > 0:
                up |= board[a, k - 1] >> s63
                dp |= board[c, k - 1] >> s63
            stop = ~rw | (uw & ~up) | (dw & ~dp)
            if tp >= 0 and (tp >> 6) == k:
                stop |= one << np.uint64(tp & 63)
            if first:
                stop &= full << b
                first = False
            if stop != 0:
                x = np.int64(trailing_zeros(stop))
                if (rw >> np.uint64(x)) & one:
                    return (k << 6) + x
                return -1
            k += 1
        return -1
    while k >= 0:
        rw = board[line, k]
        uw = board[a, k]
        dw = board[c, k]
        un = uw >> one
        dn = dw >> one
        if k + 1 < nw:
            un |= (board[a, k + 1] & one) << s63
            dn |= (board[c, k + 1] & one) << s63
        stop = ~rw | (uw & ~un) | (dw & ~dn)
        if tp >= 0 and (tp >> 6) == k:
            stop |= one << np.uint64(tp & 63)
        if first:
            stop &= full >> (s63 - b)
            first = False
        if stop != 0:
            x = 63 - np.int64(leading_zeros(stop))
            if (rw >> np.uint64(x)) & one:
                return (k << 6) + x
            return -1
        k -= 1
    return -1


def _jps_kernel(free, wp, rows, cols, s, t, hcode, cap):
    """free: u1[n] padded (blocked 1-cell frame); rows / cols: its bitboards (``boards``); s, t:
    padded flat indices. Returns (jump points s..t as flat indices, cost, expanded): an empty
    array and cost -1 when unreachable, cost -2 on heap overflow (retry with a larger cap)."""
    n = free.shape[0]
    g = np.full(n, np.inf)
    parent = np.empty(n, dtype=np.int32)
    closed = np.zeros(n, dtype=np.uint8)
    hf = np.empty(cap)
    hg = np.empty(cap)
    hn = np.empty(cap, dtype=np.int32)
    s2m1 = math.sqrt(2.0) - 1.0
    sq2 = math.sqrt(2.0)
    tr = t // wp
    tc = t - tr * wp
    g[s] = 0.0
    parent[s] = s
    size = _hpush(hf, hg, hn, 0, 0.0, 0.0, s)
    expanded = 0
    found = False
    ndr = np.empty(8, dtype=np.int64)
    ndc = np.empty(8, dtype=np.int64)
    while size > 0:
        u = np.int64(hn[0])
        gu = hg[0]
        size = _hpop(hf, hg, hn, size)
        if closed[u] != 0 or gu > g[u]:
            continue
        closed[u] = 1
        expanded += 1
        if u == t:
            found = True
            break
        ur = u // wp
        uc = u - ur * wp
        # pruned neighbour directions (row delta, col delta)
        m = 0
        if u == s:
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    if dr != 0 or dc != 0:
                        ndr[m] = dr; ndc[m] = dc; m += 1
        else:
            p = np.int64(parent[u])
            pr = p // wp
            pc = p - pr * wp
            dr = 0 if ur == pr else (1 if ur > pr else -1)
            dc = 0 if uc == pc else (1 if uc > pc else -1)
            if dr != 0 and dc != 0:
                a = free[u + dr * wp] != 0
                b = free[u + dc] != 0
                if a:
                    ndr[m] = dr; ndc[m] = 0; m += 1
                if b:
                    ndr[m] = 0; ndc[m] = dc; m += 1
                if a and b:
                    ndr[m] = dr; ndc[m] = dc; m += 1
            elif dc != 0:  # moving along a row
                nxt = free[u + dc] != 0
                up = free[u + wp] != 0
                dn = free[u - wp] != 0
                if nxt:
                    ndr[m] = 0; ndc[m] = dc; m += 1
                    if up:
                        ndr[m] = 1; ndc[m] = dc; m += 1
                    if dn:
                        ndr[m] = -1; ndc[m] = dc; m += 1
                if up:
                    ndr[m] = 1; ndc[m] = 0; m += 1
                if dn:
                    ndr[m] = -1; ndc[m] = 0; m += 1
            else:  # moving along a column
                nxt = free[u + dr * wp] != 0
                rt = free[u + 1] != 0
                lt = free[u - 1] != 0
                if nxt:
                    ndr[m] = dr; ndc[m] = 0; m += 1
                    if rt:
                        ndr[m] = dr; ndc[m] = 1; m += 1
                    if lt:
                        ndr[m] = dr; ndc[m] = -1; m += 1
                if rt:
                    ndr[m] = 0; ndc[m] = 1; m += 1
                if lt:
                    ndr[m] = 0; ndc[m] = -1; m += 1
        for k in range(m):
            dr = ndr[k]
            dc = ndc[k]
            jp = -1
            steps = 0
            if dr == 0:  # along the row: one bitboard scan
                x = _scan(rows, ur, uc + dc, dc, tc if tr == ur else -1)
                if x >= 0:
                    jp = ur * wp + x
                    steps = abs(x - uc)
            elif dc == 0:  # along the column
                y = _scan(cols, uc, ur + dr, dr, tr if tc == uc else -1)
                if y >= 0:
                    jp = y * wp + uc
                    steps = abs(y - ur)
            else:
                if not (free[u + dr * wp] != 0 and free[u + dc] != 0):
                    continue
                vr = ur + dr
                vc = uc + dc
                v = u + dr * wp + dc
                while free[v] != 0:
                    steps += 1
                    if v == t:
                        jp = v
                        break
                    # straight jumps along the row (dc) and the column (dr) from v
                    if _scan(rows, vr, vc + dc, dc, tc if tr == vr else -1) >= 0 or \
                            _scan(cols, vc, vr + dr, dr, tr if tc == vc else -1) >= 0:
                        jp = v
                        break
                    if not (free[v + dr * wp] != 0 and free[v + dc] != 0):
                        break
                    v += dr * wp + dc
                    vr += dr
                    vc += dc
            if jp < 0 or closed[jp] != 0:
                continue
            step_cost = steps * (sq2 if (dr != 0 and dc != 0) else 1.0)
            ng = gu + step_cost
            if ng < g[jp]:
                g[jp] = ng
                parent[jp] = u
                jr = jp // wp
                er = abs(jr - tr)
                ec = abs(jp - jr * wp - tc)
                if hcode == 1:
                    hv = math.sqrt(er * er + ec * ec)
                elif er > ec:
                    hv = er + s2m1 * ec
                else:
                    hv = ec + s2m1 * er
                if size == cap:
                    return np.empty(0, dtype=np.int64), -2.0, expanded
                size = _hpush(hf, hg, hn, size, ng + hv, ng, jp)
    if not found:
        return np.empty(0, dtype=np.int64), -1.0, expanded
    cnt = 1
    u = t
    while u != s:
        u = np.int64(parent[u])
        cnt += 1
    out = np.empty(cnt, dtype=np.int64)
    u = t
    for j in range(cnt - 1, -1, -1):
        out[j] = u
        u = np.int64(parent[u])
    return out, g[t], expanded


def boards(pad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column bitboards (u8[L, nw]) of a padded u1[H+2, W+2] grid, for ``_scan``."""
    out = []
    for a in (pad, pad.T):
        bits = np.packbits(a.astype(bool), axis=1, bitorder="little")
        nw = (a.shape[1] + 63) // 64
        buf = np.zeros((a.shape[0], nw * 8), dtype=np.uint8)
        buf[:, :bits.shape[1]] = bits
        out.append(np.ascontiguousarray(buf.view("<u8").astype(np.uint64)))
    return out[0], out[1]


def _compile_kernel():
    """The compiled kernel, or None without numba."""
    if not bind_compiled(globals(), {"_scan": _scan}, error_model="numpy"):  # the kernel calls the compiled scan
        return None
    heap.bind(globals())
    return compile_kernel(_jps_kernel, error_model="numpy")


kernel = lazy(_compile_kernel)  # the compiled kernel (at the first call), or None without numba


def fill_cells(jump_rows: np.ndarray, jump_cols: np.ndarray) -> np.ndarray:
    """i4[N, 2] every cell between consecutive jump points (straight or diagonal runs), vectorised."""
    r = np.asarray(jump_rows, dtype=np.int64)
    c = np.asarray(jump_cols, dtype=np.int64)
    dr = np.diff(r)
    dc = np.diff(c)
    k = np.maximum(np.abs(dr), np.abs(dc))
    total = int(k.sum())
    seg = np.repeat(np.arange(len(k)), k)  # segment of every filled cell
    first = np.cumsum(k) - k  # index of each segment's first filled cell
    step = np.arange(total) - first[seg] + 1  # 1..k within its segment
    out = np.empty((total + 1, 2), dtype=np.int32)
    out[0] = (r[0], c[0])
    out[1:, 0] = r[seg] + np.sign(dr)[seg] * step
    out[1:, 1] = c[seg] + np.sign(dc)[seg] * step
    return out
