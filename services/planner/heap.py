"""The binary heap every search kernel uses (astar.py, search.py, jps.py), written once.

A min-heap over three parallel arrays ``hf`` (f, f8), ``hg`` (g, f8) and ``hn`` (node, int)
holding ``size`` entries, ordered by the unique key ``(f, -g, node)``: among equal f the entry
farther from the start (larger g) first, then the lower flat index. The kernels use lazy
deletion (a node may sit in the heap more than once; stale entries are skipped on pop), so
there is no decrease-key.

With numba these are compiled ``inline="always"`` into each kernel (no call overhead); without
it they run as plain Python in the fallback kernels. Kernel modules call them through their
own globals ``_hpush`` / ``_hpop`` / ``_hsift``, bound to the compiled versions by
:func:`bind` before the kernel compiles (numba resolves globals at compile time).

Note on numba's on-disk cache: a kernel's cache is keyed on its own source file; after
editing this file, delete ``services/planner/__pycache__/*.nb[ic]``.
"""

from __future__ import annotations


def _before(fa, ga, na, fb, gb, nb):
    """True when entry a comes before entry b."""
    return fa < fb or (fa == fb and (ga > gb or (ga == gb and na < nb)))


def heap_push(hf, hg, hn, size, f, g, node):
    """Insert (f, g, node); the caller checked the capacity. Returns the new size."""
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if _before(f, g, node, hf[p], hg[p], hn[p]):
            hf[i] = hf[p]
            hg[i] = hg[p]
            hn[i] = hn[p]
            i = p
        else:
            break
    hf[i] = f
    hg[i] = g
    hn[i] = node
    return size + 1


def heap_sift(hf, hg, hn, size, i):
    """Move entry i down to its place (entries below i form heaps)."""
    lf = hf[i]
    lg = hg[i]
    ln = hn[i]
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        c2 = c + 1
        if c2 < size and _before(hf[c2], hg[c2], hn[c2], hf[c], hg[c], hn[c]):
            c = c2
        if _before(hf[c], hg[c], hn[c], lf, lg, ln):
            hf[i] = hf[c]
            hg[i] = hg[c]
            hn[i] = hn[c]
            i = c
        else:
            break
    hf[i] = lf
    hg[i] = lg
    hn[i] = ln


def heap_pop(hf, hg, hn, size):
    """Remove the top entry (read hf[0], hg[0], hn[0] first). Returns the new size."""
    size -= 1
    if size > 0:
        hf[0] = hf[size]
        hg[0] = hg[size]
        hn[0] = hn[size]
        heap_sift(hf, hg, hn, size, 0)
    return size


def heapify(hf, hg, hn, size):
    """Floyd's bottom-up heap construction over the first ``size`` entries."""
    for start in range(size // 2 - 1, -1, -1):
        heap_sift(hf, hg, hn, size, start)


_compiled = None


def compiled():
    """(push, pop, sift, heapify) as numba ``inline="always"`` functions, or None without numba."""
    global _compiled
    if _compiled is None:
        try:
            import numba  # noqa: PLC0415 - optional, heavy import kept lazy
        except ImportError:
            return None
        inline = numba.njit(inline="always")
        before = inline(_before)
        g = globals()
        g["_before"] = before  # the helpers below call the compiled comparison
        sift = inline(heap_sift)
        g["heap_sift"] = sift
        _compiled = (inline(heap_push), inline(heap_pop), sift, inline(heapify))
    return _compiled


def bind(module_globals: dict) -> None:
    """Point ``_hpush`` / ``_hpop`` / ``_hsift`` / ``_hheapify`` in a kernel module at the compiled
    helpers (call before compiling its kernels; a no-op without numba)."""
    c = compiled()
    if c is not None:
        module_globals["_hpush"], module_globals["_hpop"], module_globals["_hsift"], module_globals["_hheapify"] = c
