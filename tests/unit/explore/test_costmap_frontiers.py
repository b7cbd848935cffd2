"""Costmap classification, grid path distances and frontier detection on hand-made grids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.explore import costmap as cm_mod
from services.explore.costmap import Costmap, CostmapOptions, geodesic_cells
from services.explore.frontiers import FrontierOptions, find_frontiers, frontier_mask

RES = 0.05


def room(h=60, w=80, known_cols=None):
    """A walled h x w grid; columns >= known_cols are unknown (-1)."""
    d = np.zeros((h, w), dtype=np.int8)
    d[:2, :] = d[-2:, :] = 100
    d[:, :2] = d[:, -2:] = 100
    if known_cols is not None:
        d[2:-2, known_cols:] = -1
    return d


def test_classification_and_clearance():
    d = room()
    d[10, 10] = 55  # in between: neither free nor wall
    d[20, 20] = -1
    c = Costmap.from_grid(d, RES, 1.0, 2.0)
    assert c.occupied[0, 0] and not c.free[0, 0]
    assert not c.free[10, 10] and not c.occupied[10, 10]
    assert c.unknown[20, 20] and not c.traversable[20, 20]
    # 0.25 m = 5 cells clearance needed from the walls (2 cells thick)
    assert not c.traversable[5, 40] and c.traversable[8, 40]
    assert c.cell_to_world(0, 0) == pytest.approx((1.025, 2.025))
    assert c.world_to_cell(1.026, 2.3) == (5, 0)
    assert c.known_free_area_m2() == pytest.approx(c.free.sum() * RES * RES)


def test_geodesic_distances_match_straight_and_diagonal_moves():
    trav = np.ones((30, 30), dtype=bool)
    dist = geodesic_cells(trav, 0, 0)
    assert dist[0, 10] == pytest.approx(10.0)
    assert dist[10, 10] == pytest.approx(10 * math.sqrt(2))
    trav[:, 15] = False  # a wall with a gap at row 29
    trav[29, 15] = True
    dist = geodesic_cells(trav, 0, 0)
    assert math.isfinite(dist[0, 20]) and dist[0, 20] > 29
    trav[29, 15] = False
    assert np.isinf(geodesic_cells(trav, 0, 0)[0, 20])


def test_numpy_fallback_equals_the_kernel():
    rng = np.random.default_rng(1)
    trav = rng.random((40, 50)) > 0.25
    trav[0, 0] = True
    a = geodesic_cells(trav, 0, 0)
    b = cm_mod._dijkstra_numpy(trav, 0, 0)
    assert np.array_equal(np.isinf(a), np.isinf(b))
    fin = np.isfinite(a)
    assert np.allclose(a[fin], b[fin])


def test_distances_from_a_blocked_robot_cell_use_the_nearest_free_cell():
    c = Costmap.from_grid(room(), RES, 0.0, 0.0, CostmapOptions(robot_radius_m=0.2))
    near_wall = c.distances_from(0.15, 1.5)  # 0.15 m from the x = 0.1 wall face: not traversable
    assert near_wall is not None and np.isfinite(near_wall).sum() > 100
    assert c.distances_from(-5.0, -5.0) is None  # far outside


def test_frontiers_are_free_cells_next_to_unknown_grouped_and_filtered():
    d = room(known_cols=50)
    c = Costmap.from_grid(d, RES, 0.0, 0.0)
    mask = frontier_mask(c)
    assert mask[2:-2, 49].all() and not mask[:, :49].any() and not mask[:, 50:].any()
    fs = find_frontiers(c, FrontierOptions(min_size_m=0.3, max_length_m=10.0))
    assert len(fs) == 1
    f = fs[0]
    assert f.size_m == pytest.approx(56 * RES)
    assert f.middle[0] == pytest.approx(49.5 * RES)
    assert f.gain_m2 > 1.0
    # a long frontier is cut into pieces of at most max_length_m
    pieces = find_frontiers(c, FrontierOptions(max_length_m=1.0))
    assert len(pieces) == 3 and all(p.size_m <= 1.0 + 1e-9 for p in pieces)
    # a speck of unknown gives a frontier smaller than min_size_m: dropped
    d2 = room()
    d2[30, 30] = -1
    assert find_frontiers(Costmap.from_grid(d2, RES, 0.0, 0.0), FrontierOptions(min_size_m=0.5)) == []
    assert len(find_frontiers(Costmap.from_grid(d2, RES, 0.0, 0.0), FrontierOptions(min_size_m=0.1))) == 1


def test_bad_options_are_refused():
    with pytest.raises(ValueError):
        CostmapOptions(free_threshold=80, occupied_threshold=65)
    with pytest.raises(ValueError):
        FrontierOptions(max_length_m=0.0)
    with pytest.raises(ValueError):
        Costmap.from_grid(np.zeros(10, np.int8), RES, 0, 0)
