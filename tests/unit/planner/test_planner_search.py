"""Costmap A* (search.py): exact against Dijkstra on random costmaps, also when the search is reused."""

from __future__ import annotations

import heapq
import math
from typing import NamedTuple

import numpy as np
import pytest

from services.planner.astar import astar
from services.planner.search import GoalSearch, PaddedGrid, Workspace, path_cost

SQRT2 = math.sqrt(2.0)
MOVES = [(-1, 0), (0, 1), (1, 0), (0, -1), (-1, -1), (-1, 1), (1, 1), (1, -1)]


def dijkstra(free: np.ndarray, cost: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """Independent reference: cost-to-source of every pixel (8-connected, no corner cutting,
    move cost L * (1 + (c_u + c_v) / 2))."""
    h, w = free.shape
    dist = np.full((h, w), np.inf)
    dist[source] = 0.0
    heap = [(0.0, source)]
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr, dc in MOVES:
            vr, vc = r + dr, c + dc
            if not (0 <= vr < h and 0 <= vc < w) or not free[vr, vc]:
                continue
            diagonal = dr != 0 and dc != 0
            if diagonal and not (free[r + dr, c] and free[r, c + dc]):
                continue
            nd = d + (SQRT2 if diagonal else 1.0) * (1.0 + 0.5 * (cost[r, c] + cost[vr, vc]))
            if nd < dist[vr, vc]:
                dist[vr, vc] = nd
                heapq.heappush(heap, (nd, (vr, vc)))
    return dist


def _valid_path(cells: np.ndarray, free: np.ndarray) -> bool:
    d = np.abs(np.diff(cells.astype(int), axis=0))
    if not (np.all(d <= 1) and np.all(d.sum(axis=1) >= 1)):
        return False
    if not np.all(free[cells[:, 0], cells[:, 1]]):
        return False
    for (r, c), (r2, c2) in zip(cells[:-1], cells[1:]):
        if r != r2 and c != c2 and not (free[r2, c] and free[r, c2]):
            return False  # corner cut
    return True


def _assert_answers_match_dijkstra(search, free, cost, goal, cells, rng, queries):
    """``queries`` answers of ``search`` from random starts among ``cells``: each the Dijkstra
    optimum for ``free`` / ``cost`` (None where unreachable), along a valid path costing that."""
    costs = np.where(free, cost, 0.0)
    ref = dijkstra(free, costs, goal)
    for _ in range(queries):
        start = tuple(int(v) for v in cells[rng.integers(len(cells))])
        found = search.path_from(start)
        if not np.isfinite(ref[start]):
            assert found is None
        else:
            assert found is not None and found[1] == pytest.approx(ref[start], abs=1e-9)
            assert _valid_path(found[0], free)
            assert path_cost(found[0], costs) == pytest.approx(found[1], abs=1e-9)



@pytest.mark.parametrize("seed", range(40))
def test_exact_against_dijkstra_on_random_costmaps_with_reuse(seed):
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(4, 40, 2))
    free = rng.random((h, w)) > rng.uniform(0.1, 0.45)
    cost = rng.random((h, w)) * rng.choice([0.0, 1.0, 5.0, 20.0])
    if rng.random() < 0.3:
        cost = np.round(cost)  # many exact ties
    cells = np.argwhere(free)
    if len(cells) < 2:
        pytest.skip("degenerate grid")
    goal = tuple(cells[rng.integers(len(cells))])
    ref = dijkstra(free, cost, goal)
    search = GoalSearch(PaddedGrid(free, cost), goal)
    for _ in range(8):  # one search, many starts: resumed and re-keyed, must stay exact
        start = tuple(cells[rng.integers(len(cells))])
        found = search.path_from(start)
        if not np.isfinite(ref[start]):
            assert found is None
            continue
        assert found is not None
        path, c = found
        assert c == pytest.approx(ref[start], abs=1e-9)
        assert tuple(path[0]) == start and tuple(path[-1]) == goal
        assert _valid_path(path, free)
        assert path_cost(path, cost) == pytest.approx(c, abs=1e-9)


def test_zero_cost_equals_plain_astar_and_blocked_cells_are_refused():
    rng = np.random.default_rng(7)
    free = rng.random((60, 70)) > 0.3
    cells = np.argwhere(free)
    for _ in range(10):
        s, g = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
        plain = astar(free, s, g)
        found = GoalSearch(PaddedGrid(free), g).path_from(s)
        assert (plain is None) == (found is None)
        if plain is not None:
            assert found[1] == pytest.approx(plain.cost, abs=1e-9)
    blocked = tuple(int(v) for v in np.argwhere(~free)[0])
    assert GoalSearch(PaddedGrid(free), blocked).path_from(tuple(cells[0])) is None
    assert GoalSearch(PaddedGrid(free), tuple(cells[0])).path_from(blocked) is None
    assert GoalSearch(PaddedGrid(free), tuple(cells[0])).path_from((-1, 5)) is None


def test_workspace_reuse_voids_the_previous_search_and_bad_costs_are_refused():
    free = np.ones((10, 10), bool)
    ws = Workspace(PaddedGrid(free).size)
    a = GoalSearch(PaddedGrid(free), (9, 9), ws)
    assert a.path_from((0, 0))[1] == pytest.approx(9 * SQRT2)
    b = GoalSearch(PaddedGrid(free), (0, 9), ws)
    assert b.path_from((0, 0))[1] == pytest.approx(9.0)
    with pytest.raises(RuntimeError):
        a.path_from((1, 1))
    with pytest.raises(ValueError):
        PaddedGrid(free, np.full((10, 10), np.nan))
    with pytest.raises(ValueError):
        PaddedGrid(free, -np.ones((10, 10)))


class SearchedWorld(NamedTuple):
    rng: np.random.Generator
    free: np.ndarray
    cost: np.ndarray
    cells: np.ndarray
    goal: tuple[int, int]
    grid: PaddedGrid
    search: GoalSearch


def random_cell(cells: np.ndarray, rng: np.random.Generator) -> tuple[int, int]:
    return tuple(int(v) for v in cells[rng.integers(len(cells))])


def searched_world(seed: int, h: int, w: int, blocked: float, max_cost: float, searches: int) -> SearchedWorld:
    """A seeded random costmap (``blocked`` of it lethal, costs 0..``max_cost``), a GoalSearch to a
    random free goal on it, and ``searches`` searches from random free cells."""
    rng = np.random.default_rng(seed)
    free = rng.random((h, w)) > blocked
    cost = rng.random((h, w)) * max_cost
    cells = np.argwhere(free)
    goal = random_cell(cells, rng)
    grid = PaddedGrid(free, cost)
    search = GoalSearch(grid, goal)
    for _ in range(searches):
        search.path_from(random_cell(cells, rng))
    return SearchedWorld(rng, free, cost, cells, goal, grid, search)


@pytest.mark.parametrize("seed", range(15))
def test_search_kept_after_costs_rise_where_it_never_reached_stays_exact(seed):
    """The rule CostmapPlanner._keep_search relies on: raising the cost of (or blocking) pixels the
    search has not touched, in place, keeps every later answer optimal for the new costs."""
    rng, free, cost, cells, goal, grid, search = searched_world(100 + seed, 30, 40, 0.2, 4.0, searches=1)
    rows, cols = np.nonzero(free)
    untouched = ~search.touched(grid.flat_many(rows, cols))
    pick = rng.random(len(rows)) < 0.3
    rr, cc = rows[untouched & pick], cols[untouched & pick]
    new_free, new_cost = free.copy(), cost.copy()
    block = rng.random(len(rr)) < 0.3
    new_free[rr[block], cc[block]] = False
    new_cost[rr, cc] += rng.random(len(rr)) * 5.0
    grid.update(rr, cc, new_free[rr, cc], new_cost[rr, cc])
    _assert_answers_match_dijkstra(search, new_free, new_cost, goal, cells, rng, 10)


@pytest.mark.parametrize("seed", range(25))
def test_repaired_search_after_costs_rise_where_it_went_stays_exact(seed):
    """GoalSearch.repair: pixels the search DID reach get dearer (or blocked), three times with
    searches in between (nodes reopened by one repair depend on the next); every later answer
    is still optimal for the new costs (Dijkstra)."""
    rng, free, cost, cells, goal, grid, search = searched_world(500 + seed, 35, 45, 0.15, 3.0, searches=2)
    new_free, new_cost = free.copy(), cost.copy()
    for _round in range(3):
        rows, cols = np.nonzero(new_free)
        touched = search.touched(grid.flat_many(rows, cols))
        near_goal = (np.abs(rows - goal[0]) <= 1) & (np.abs(cols - goal[1]) <= 1)  # the root must stay
        pick = touched & (rng.random(len(rows)) < 0.05) & ~near_goal
        rr, cc = rows[pick], cols[pick]
        block = rng.random(len(rr)) < 0.3
        new_free[rr[block], cc[block]] = False
        new_cost[rr, cc] += rng.random(len(rr)) * 4.0
        grid.update(rr, cc, new_free[rr, cc], new_cost[rr, cc])
        assert search.repair(grid.flat_many(rr, cc))
        search.path_from(random_cell(cells, rng))  # partly re-expands
    _assert_answers_match_dijkstra(search, new_free, new_cost, goal, cells, rng, 10)


@pytest.mark.parametrize("seed", range(25))
def test_search_after_costs_fall_and_rise_stays_exact(seed):
    """GoalSearch.relax (pixels got cheaper or freed) together with repair (dearer or blocked),
    three rounds with searches in between: every later answer is optimal for the new costs
    (Dijkstra), and the path's own cost equals the answer."""
    rng, free, cost, cells, goal, grid, search = searched_world(900 + seed, 30, 40, 0.25, 4.0, searches=2)
    h, w = free.shape
    new_free, new_cost = free.copy(), cost.copy()
    near_goal = np.zeros((h, w), bool)
    near_goal[max(0, goal[0] - 1):goal[0] + 2, max(0, goal[1] - 1):goal[1] + 2] = True
    for _round in range(3):
        pick = (rng.random((h, w)) < 0.06) & ~near_goal
        freed = pick & ~new_free & (rng.random((h, w)) < 0.7)
        cheaper = pick & new_free & (rng.random((h, w)) < 0.5)
        dearer = pick & new_free & ~cheaper
        blocked = dearer & (rng.random((h, w)) < 0.3)
        new_free[freed] = True
        new_cost[freed] = rng.random(int(freed.sum())) * 2.0
        new_cost[cheaper] *= rng.random(int(cheaper.sum()))
        new_cost[dearer] += rng.random(int(dearer.sum())) * 4.0
        new_free[blocked] = False
        up = dearer | blocked
        down = freed | cheaper
        rr, cc = np.nonzero(up | down)
        grid.update(rr, cc, new_free[rr, cc], new_cost[rr, cc])
        ur, uc = np.nonzero(up)
        touched = search.touched(grid.flat_many(ur, uc))
        if touched.any():
            assert search.repair(grid.flat_many(ur, uc)[touched])
        dr, dc = np.nonzero(down)
        assert search.relax(grid.flat_many(dr, dc))
        search.path_from(random_cell(cells, rng))
    _assert_answers_match_dijkstra(search, new_free, new_cost, goal, np.argwhere(new_free), rng, 12)
