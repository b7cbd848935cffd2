"""A* against an independent Dijkstra reference, no corner cutting, no-path, kernels agree."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from services.planner.astar import HEURISTICS, astar, available_kernels, path_cost

SQRT2 = math.sqrt(2.0)
KERNELS = available_kernels()


def dijkstra(free: np.ndarray, start, goal, connectivity: int) -> float | None:
    """Reference shortest-path cost (straight 1, diagonal sqrt 2, no corner cutting)."""
    h, w = free.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    moves = [(-1, 0, 1.0), (0, 1, 1.0), (1, 0, 1.0), (0, -1, 1.0)]
    if connectivity == 8:
        moves += [(-1, -1, SQRT2), (-1, 1, SQRT2), (1, 1, SQRT2), (1, -1, SQRT2)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) == goal:
            return d
        if d > dist[(r, c)]:
            continue
        for dr, dc, cost in moves:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < h and 0 <= nc < w) or not free[nr, nc]:
                continue
            if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                continue
            nd = d + cost
            if nd < dist.get((nr, nc), math.inf):
                dist[(nr, nc)] = nd
                heapq.heappush(heap, (nd, (nr, nc)))
    return None


def random_case(seed: int):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(4, 24, size=2)
    free = rng.random((h, w)) > rng.uniform(0.1, 0.45)
    cells = np.argwhere(free)
    if len(cells) < 2:
        free[0, 0] = free[-1, -1] = True
        cells = np.argwhere(free)
    i, j = rng.choice(len(cells), size=2, replace=False)
    return free, tuple(int(v) for v in cells[i]), tuple(int(v) for v in cells[j])


def check_valid(free, start, goal, cells, connectivity):
    assert tuple(cells[0]) == start and tuple(cells[-1]) == goal
    assert free[cells[:, 0], cells[:, 1]].all()
    d = np.abs(np.diff(cells.astype(int), axis=0))
    assert (d.max(axis=1) == 1).all()
    if connectivity == 4:
        assert (d.sum(axis=1) == 1).all()
    for (r0, c0), (r1, c1) in zip(cells[:-1], cells[1:]):
        if r0 != r1 and c0 != c1:  # diagonal: both side cells free (no corner cutting)
            assert free[r1, c0] and free[r0, c1]


CASES = [random_case(seed) for seed in range(200)]
REFS = {conn: [dijkstra(f, s, g, conn) for f, s, g in CASES] for conn in (4, 8)}


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("heuristic", HEURISTICS)
def test_cost_equals_dijkstra_on_200_random_grids(kernel, connectivity, heuristic):
    admissible = not (connectivity == 8 and heuristic == "manhattan")
    for (free, start, goal), ref in zip(CASES, REFS[connectivity]):
        res = astar(free, start, goal, connectivity=connectivity, heuristic=heuristic, kernel=kernel)
        if ref is None:
            assert res is None
            continue
        assert res is not None
        check_valid(free, start, goal, res.cells, connectivity)
        assert res.cost == pytest.approx(path_cost(res.cells), abs=1e-9)
        if admissible:
            assert res.cost == pytest.approx(ref, abs=1e-9)
        else:  # documented: manhattan overestimates diagonals on 8-connected grids
            assert ref - 1e-9 <= res.cost <= SQRT2 * ref + 1e-9


@pytest.mark.skipif("numba" not in KERNELS, reason="numba not installed")
@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("heuristic", HEURISTICS)
def test_kernels_return_identical_paths(connectivity, heuristic):
    for free, start, goal in CASES[:60]:
        a = astar(free, start, goal, connectivity=connectivity, heuristic=heuristic, kernel="python")
        b = astar(free, start, goal, connectivity=connectivity, heuristic=heuristic, kernel="numba")
        assert (a is None) == (b is None)
        if a is not None:
            assert np.array_equal(a.cells, b.cells) and a.cost == b.cost and a.expanded == b.expanded


@pytest.mark.parametrize("kernel", KERNELS)
def test_no_corner_cutting(kernel):
    free = np.array([[1, 0], [0, 1]], dtype=bool)  # only a corner-touching diagonal
    assert astar(free, (0, 0), (1, 1), connectivity=8, kernel=kernel) is None
    free = np.array([[1, 1], [0, 1]], dtype=bool)
    res = astar(free, (0, 0), (1, 1), connectivity=8, kernel=kernel)
    assert res is not None and len(res.cells) == 3 and res.cost == pytest.approx(2.0)
    free = np.ones((2, 2), dtype=bool)
    res = astar(free, (0, 0), (1, 1), connectivity=8, kernel=kernel)
    assert len(res.cells) == 2 and res.cost == pytest.approx(SQRT2)


@pytest.mark.parametrize("kernel", KERNELS)
def test_no_path_returns_none_never_a_fake_path(kernel):
    free = np.ones((7, 7), dtype=bool)
    free[:, 3] = False
    assert astar(free, (0, 0), (6, 6), kernel=kernel) is None
    assert astar(free, (0, 0), (0, 3), kernel=kernel) is None  # goal blocked
    assert astar(free, (0, 3), (0, 0), kernel=kernel) is None  # start blocked
    assert astar(free, (0, 0), (9, 9), kernel=kernel) is None  # outside
    assert astar(free, (-1, 0), (0, 0), kernel=kernel) is None


@pytest.mark.parametrize("kernel", KERNELS)
def test_start_equals_goal_and_deterministic(kernel):
    free = np.ones((5, 5), dtype=bool)
    res = astar(free, (2, 2), (2, 2), kernel=kernel)
    assert res.cost == 0.0 and res.cells.tolist() == [[2, 2]]
    a = astar(free, (0, 0), (4, 2), kernel=kernel)
    b = astar(free, (0, 0), (4, 2), kernel=kernel)
    assert np.array_equal(a.cells, b.cells)


def test_large_open_grid_octile_is_exact():
    free = np.ones((300, 200), dtype=bool)
    res = astar(free, (0, 0), (299, 150))
    assert res.cost == pytest.approx(149 + 150 * SQRT2)


def test_bad_arguments():
    free = np.ones((3, 3), dtype=bool)
    with pytest.raises(ValueError):
        astar(free, (0, 0), (1, 1), connectivity=6)
    with pytest.raises(ValueError):
        astar(free, (0, 0), (1, 1), heuristic="chebyshev")
    with pytest.raises(ValueError):
        astar(free, (0, 0), (1, 1), kernel="cuda")
    with pytest.raises(ValueError):
        astar(np.ones(3, dtype=bool), (0, 0), (1, 1))


@pytest.mark.parametrize("grid", [np.ones((4, 4), dtype=np.int64), np.full((4, 4), np.inf),
                                  np.full((4, 4), np.nan), -np.ones((4, 4)), np.ones((4, 4), dtype=np.uint8)])
def test_non_boolean_grids_are_refused_with_a_clear_error(grid):
    with pytest.raises(ValueError, match="boolean grid"):
        astar(grid, (0, 0), (3, 3))


@pytest.mark.parametrize("cell", [(0.5, 1), (1.2, 0.0), (float("nan"), 0), (float("inf"), 0), ("1", 2), (1,),
                                  (True, 1), 3])
def test_non_integer_cells_are_refused_with_a_clear_error(cell):
    free = np.ones((4, 4), dtype=bool)
    with pytest.raises(ValueError, match="integers"):
        astar(free, cell, (3, 3))
    with pytest.raises(ValueError, match="integers"):
        astar(free, (0, 0), cell)


def test_integral_numpy_and_float_cells_are_accepted():
    free = np.ones((4, 4), dtype=bool)
    assert astar(free, (np.int64(0), np.int32(0)), (3.0, 3.0)).cost == pytest.approx(3 * math.sqrt(2))


@pytest.mark.skipif("numba" not in available_kernels(), reason="jump point search needs numba")
@pytest.mark.parametrize("heuristic", ["octile", "euclidean"])
def test_jump_point_search_is_exact_and_never_cuts_corners(heuristic):
    rng = np.random.default_rng(21)
    for _ in range(150):
        h, w = (int(v) for v in rng.integers(3, 40, 2))
        free = rng.random((h, w)) > rng.uniform(0.05, 0.5)
        cells = np.argwhere(free)
        if len(cells) < 2:
            continue
        for _ in range(3):
            s, g = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
            a = astar(free, s, g, heuristic=heuristic, kernel="numba")
            b = astar(free, s, g, heuristic=heuristic, kernel="jps")
            assert (a is None) == (b is None)
            if b is None:
                continue
            assert b.cost == pytest.approx(a.cost, abs=1e-9)
            c = b.cells.astype(int)
            assert tuple(c[0]) == s and tuple(c[-1]) == g and free[c[:, 0], c[:, 1]].all()
            assert path_cost(c) == pytest.approx(b.cost)
            for (r, cc), (r2, c2) in zip(c[:-1], c[1:]):
                assert max(abs(r2 - r), abs(c2 - cc)) == 1
                if r != r2 and cc != c2:
                    assert free[r2, cc] and free[r, c2]
    with pytest.raises(ValueError):
        astar(np.ones((3, 3), bool), (0, 0), (2, 2), connectivity=4, kernel="jps")


@pytest.mark.skipif("numba" not in available_kernels(), reason="jump point search needs numba")
def test_jump_point_search_is_exact_across_bitboard_words():
    """Rows and columns longer than one 64-cell word: scans cross word borders both ways."""
    from services.planner.bench import maze_grid

    rng = np.random.default_rng(5)
    grids = [maze_grid(150, seed=3), maze_grid(131, corridor=2, seed=4)]
    for _ in range(6):
        h, w = (int(v) for v in rng.integers(60, 200, 2))
        grids.append(rng.random((h, w)) > rng.uniform(0.05, 0.45))
    for free in grids:
        cells = np.argwhere(free)
        for _ in range(8):
            s, g = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
            a = astar(free, s, g, kernel="numba")
            b = astar(free, s, g, kernel="jps")
            assert (a is None) == (b is None)
            if b is not None:
                assert b.cost == pytest.approx(a.cost, abs=1e-9)
                c = b.cells.astype(int)
                assert free[c[:, 0], c[:, 1]].all() and path_cost(c) == pytest.approx(b.cost)
