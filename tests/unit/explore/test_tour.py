"""Tour ordering of frontiers (services/explore/tour.py) and the explorer's ``tour`` strategy."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from services.explore.costmap import geodesic_cells
from services.explore.explorer import Explorer, ExplorerOptions
from services.explore.tour import EXACT_MAX, open_tour, path_matrix, tour_length


def opts(**kw) -> ExplorerOptions:
    """ExplorerOptions for the hand-made grids: their unknown pockets (1-3 m^2) are smaller than the
    default ``min_pocket_m2``, so the rule is off unless a test sets it (it has its own test)."""
    return ExplorerOptions(**{"min_pocket_m2": 0.0, **kw})


RES = 0.05


def line(start_x, xs):
    """Distances of nodes on a line (a corridor): start -> node, node -> node."""
    xs = np.asarray(xs, dtype=float)
    return np.abs(xs - start_x), np.abs(xs[:, None] - xs[None, :])


def brute_force(start, between):
    return min(tour_length(start, between, list(p)) for p in itertools.permutations(range(len(start))))


def test_a_closet_behind_the_robot_is_visited_first_though_not_the_nearest():
    # the robot at 0; a closet 1.0 m behind it; five frontiers ahead, the first only 0.9 m away.
    # Nearest first: 0.9 + 4.1 + 6 = 11 m; the tour takes the closet first: 1 + 1.9 + 4.1 = 7 m
    start, between = line(0.0, [0.9, 2.0, 3.0, 4.0, 5.0, -1.0])
    order = open_tour(start, between)
    assert order == [5, 0, 1, 2, 3, 4]
    assert tour_length(start, between, order) == pytest.approx(7.0)


def test_exact_up_to_exact_max_nodes_matches_brute_force():
    rng = np.random.default_rng(3)
    for n in range(1, EXACT_MAX + 1):
        for _ in range(3):
            pts = rng.uniform(0.0, 10.0, (n, 2))
            robot = rng.uniform(0.0, 10.0, 2)
            start = np.linalg.norm(pts - robot, axis=1)
            between = np.linalg.norm(pts[:, None] - pts[None], axis=2)
            order = open_tour(start, between)
            assert sorted(order) == list(range(n))
            assert tour_length(start, between, order) == pytest.approx(brute_force(start, between))


def test_many_nodes_the_heuristic_beats_nearest_neighbour_and_solves_a_corridor():
    start, between = line(0.0, [-0.6, 0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5, 10.5])
    order = open_tour(start, between)
    assert tour_length(start, between, order) == pytest.approx(0.6 * 2 + 10.5)  # the optimum
    assert order[0] == 0
    rng = np.random.default_rng(11)
    for _ in range(5):
        pts = rng.uniform(0.0, 20.0, (16, 2))
        start = np.linalg.norm(pts, axis=1)
        between = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        greedy = [int(np.argmin(start))]
        while len(greedy) < 16:
            greedy.append(min(set(range(16)) - set(greedy), key=lambda k: between[greedy[-1], k]))
        order = open_tour(start, between)
        assert sorted(order) == list(range(16))
        assert tour_length(start, between, order) <= tour_length(start, between, greedy) + 1e-9
        assert order == open_tour(start, between)  # deterministic


def test_unconnected_pairs_go_through_the_start():
    start = np.array([1.0, 2.0])
    between = np.array([[0.0, np.inf], [np.inf, 0.0]])
    order = open_tour(start, between)
    assert order == [0, 1]


def test_path_matrix_is_the_grid_path_distance_both_ways():
    trav = np.ones((40, 60), dtype=bool)
    trav[20, :55] = False  # a wall with a gap at the right end
    cells = [(5, 5), (35, 5), (30, 50), (5, 5)]
    m = path_matrix(trav, cells)
    for k, (r, c) in enumerate(cells):
        ref = geodesic_cells(trav, r, c)
        assert np.allclose(m[k], [ref[cell] for cell in cells])
    assert np.allclose(m, m.T) and m[0, 3] == 0.0
    assert m[0, 1] > 90  # round the wall's end, not through it
    assert np.allclose(path_matrix(trav, cells, use_kernel=False), m)
    cut = trav.copy()
    cut[20, :] = False
    assert np.isinf(path_matrix(cut, cells)[0, 1])


def corridor_with_notch():
    """10 x 3 m walled corridor; unknown at both ends (x < 1 m, x > 9 m) and a notch of unknown in
    the top wall at x 6.3-6.7 m: frontiers at 3 m (left), 2.5 m (notch) and 5 m (right) from (4, 1.5)."""
    d = np.zeros((60, 200), dtype=np.int8)
    d[:2, :] = d[-2:, :] = 100
    d[:, :2] = d[:, -2:] = 100
    d[2:-2, 2:20] = -1
    d[2:-2, 180:198] = -1
    d[40:58, 126:134] = -1
    return d


@pytest.mark.parametrize("radius", [2.0, 0.0])
def test_tour_strategy_goes_to_the_far_end_first_when_that_saves_the_way_back(radius):
    # radius 2 m: left (3 m) and notch (2.5 m) are ordered, the tour ending towards the right end
    # (5 m, outside the region); radius 0: all three ordered
    grid = corridor_with_notch()
    firsts = {}
    for strategy in ("nearest", "tour"):
        ex = Explorer(opts(strategy=strategy, switch_on_vanish=strategy != "nearest", tour_radius_m=radius))
        ex.set_pose(4.0, 1.5, 0.0, 0.0)
        ex.set_map(grid, RES, 0.0, 0.0, 0.0)
        assert ex.start(0.0)
        firsts[strategy] = ex.update(0.1).goal
        if strategy == "tour":
            assert ex.tour[0].goal == firsts["tour"]
            assert 6.0 < ex.tour[1].goal[0] < 7.0  # then the notch
            if radius == 0.0:
                assert len(ex.tour) == ex.frontiers_left == 3
                assert ex.tour[-1].goal[0] > 8.5  # the right end last
            else:
                assert len(ex.tour) == 2 and ex.frontiers_left == 3
    assert 6.0 < firsts["nearest"][0] < 7.0  # the notch, 2.5 m away
    assert firsts["tour"][0] < 1.5  # the left end: then notch and right end on the way


def test_open_tour_with_an_end_finishes_next_to_it():
    # nodes at -1 and +1 from the robot, the rest of the world beyond +3: -1 first, then +1
    start, between = line(0.0, [1.0, -1.0])
    end = np.array([2.0, 4.0])
    assert open_tour(start, between, end) == [1, 0]
    assert open_tour(start, between, np.array([4.0, 2.0])) == [0, 1]  # the rest beyond -3
    # +1 has no way to the end: through the start (1 + 1 + 4 = 6 m), so the tour ends at -1
    assert open_tour(start, between, np.array([np.inf, 4.0])) == [0, 1]


@pytest.mark.parametrize("hysteresis, first_x", [(1.0, (0.0, 1.5)), (3.0, (6.0, 7.0))])
def test_hysteresis_keeps_the_previous_tours_next_frontier_unless_the_new_tour_is_shorter(hysteresis, first_x):
    # from (4, 1.5) the best tour is left, notch, right (11 m); starting with the notch, as a
    # previous tour planned, costs 2 m more: kept with a 3 m hysteresis, not with 1 m
    grid = corridor_with_notch()
    options = opts(tour_radius_m=0.0, tour_hysteresis_m=hysteresis)
    probe = Explorer(options)
    probe.set_pose(4.0, 1.5, 0.0, 0.0)
    probe.set_map(grid, RES, 0.0, 0.0, 0.0)
    probe.start(0.0)
    probe.update(0.1)
    notch = next(c for c in probe.tour if 6.0 < c.goal[0] < 7.0)
    ex = Explorer(options)
    ex.set_pose(4.0, 1.5, 0.0, 0.0)
    ex.set_map(grid, RES, 0.0, 0.0, 0.0)
    ex.start(0.0)
    ex._plan = [notch.frontier.middle]  # what the previous selection planned next
    goal = ex.update(0.1).goal
    assert first_x[0] < goal[0] < first_x[1]
