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
is filled in (straight or diagonal runs). Uniform cost only: the costmap planner uses
search.py. numba-compiled; no pure-Python twin (the A* kernels are the fallback).
"""

from __future__ import annotations

import math

import numpy as np

from services.jit import compile_kernel


def _jps_kernel(free, wp, s, t, hcode, cap):
    """free: u1[n] padded (blocked 1-cell frame); s, t: padded flat indices. Returns (jump points
    s..t as flat indices, expanded) or an empty array when unreachable; cost -2 on heap overflow."""
    n = free.shape[0]
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.uint8)
    hf = np.empty(cap)
    hg = np.empty(cap)
    hn = np.empty(cap, dtype=np.int64)
    s2m1 = math.sqrt(2.0) - 1.0
    sq2 = math.sqrt(2.0)
    tr = t // wp
    tc = t - tr * wp
    g[s] = 0.0
    parent[s] = s
    hf[0] = 0.0
    hg[0] = 0.0
    hn[0] = s
    size = 1
    expanded = 0
    found = False
    ndr = np.empty(8, dtype=np.int64)
    ndc = np.empty(8, dtype=np.int64)
    while size > 0:
        u = hn[0]
        gu = hg[0]
        size -= 1
        if size > 0:
            lf = hf[size]; lg = hg[size]; ln = hn[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                c2 = c + 1
                if c2 < size and (hf[c2] < hf[c] or (hf[c2] == hf[c] and hg[c2] > hg[c])):
                    c = c2
                if hf[c] < lf or (hf[c] == lf and hg[c] > lg):
                    hf[i] = hf[c]; hg[i] = hg[c]; hn[i] = hn[c]; i = c
                else:
                    break
            hf[i] = lf; hg[i] = lg; hn[i] = ln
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
            p = parent[u]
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
            # jump from u in direction (dr, dc); first step
            v = u + dr * wp + dc
            jp = -1
            steps = 0
            if dr != 0 and dc != 0:
                if not (free[u + dr * wp] != 0 and free[u + dc] != 0):
                    continue
            while True:
                if free[v] == 0:
                    break
                steps += 1
                if v == t:
                    jp = v
                    break
                if dr != 0 and dc != 0:
                    # straight jumps along the row (dc) and the column (dr) from v
                    hit = False
                    for axis in range(2):
                        sdr = 0 if axis == 0 else dr
                        sdc = dc if axis == 0 else 0
                        w = v + sdr * wp + sdc
                        while free[w] != 0:
                            if w == t:
                                hit = True
                                break
                            if sdc != 0:
                                if (free[w + wp] != 0 and free[w - sdc + wp] == 0) or \
                                        (free[w - wp] != 0 and free[w - sdc - wp] == 0):
                                    hit = True
                                    break
                            else:
                                if (free[w + 1] != 0 and free[w - sdr * wp + 1] == 0) or \
                                        (free[w - 1] != 0 and free[w - sdr * wp - 1] == 0):
                                    hit = True
                                    break
                            w += sdr * wp + sdc
                        if hit:
                            break
                    if hit:
                        jp = v
                        break
                    if free[v + dr * wp] != 0 and free[v + dc] != 0:
                        v += dr * wp + dc
                        continue
                    break
                else:
                    if dc != 0:
                        if (free[v + wp] != 0 and free[v - dc + wp] == 0) or \
                                (free[v - wp] != 0 and free[v - dc - wp] == 0):
                            jp = v
                            break
                    else:
                        if (free[v + 1] != 0 and free[v - dr * wp + 1] == 0) or \
                                (free[v - 1] != 0 and free[v - dr * wp - 1] == 0):
                            jp = v
                            break
                    v += dr * wp + dc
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
                fv = ng + hv
                if size == cap:
                    return np.empty(0, dtype=np.int64), -2.0, expanded
                i = size
                size += 1
                while i > 0:
                    q = (i - 1) // 2
                    if fv < hf[q] or (fv == hf[q] and ng > hg[q]):
                        hf[i] = hf[q]; hg[i] = hg[q]; hn[i] = hn[q]; i = q
                    else:
                        break
                hf[i] = fv; hg[i] = ng; hn[i] = jp
    if not found:
        return np.empty(0, dtype=np.int64), -1.0, expanded
    cnt = 1
    u = t
    while u != s:
        u = parent[u]
        cnt += 1
    out = np.empty(cnt, dtype=np.int64)
    u = t
    for j in range(cnt - 1, -1, -1):
        out[j] = u
        u = parent[u]
    return out, g[t], expanded


_kernel = None


def kernel():
    """The compiled kernel, or None without numba."""
    global _kernel
    if _kernel is None:
        _kernel = compile_kernel(_jps_kernel, error_model="numpy")
    return _kernel


def fill_cells(jump_rows: np.ndarray, jump_cols: np.ndarray) -> np.ndarray:
    """i4[N, 2] every cell between consecutive jump points (straight or diagonal runs)."""
    parts = [np.array([[jump_rows[0], jump_cols[0]]])]
    for (r0, c0, r1, c1) in zip(jump_rows[:-1], jump_cols[:-1], jump_rows[1:], jump_cols[1:]):
        k = max(abs(r1 - r0), abs(c1 - c0))
        steps = np.arange(1, k + 1)
        parts.append(np.stack([r0 + np.sign(r1 - r0) * steps, c0 + np.sign(c1 - c0) * steps], axis=1))
    return np.concatenate(parts).astype(np.int32)
