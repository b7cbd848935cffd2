"""Cell decomposition semantics: perc_occupancy, partial pixels, unknown as free, border, clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import CellGrid
from services.planner.decomposition import (FREE, OCCUPIED, UNKNOWN, DecompositionOptions, decompose,
                                            mark_points)

RES = 0.05  # 4 px per 0.2 m cell
POINT = dict(robot_radius_m=0.0)  # the thesis's point robot: pure share semantics


def grid(rows=6, cols=6, fill=0):
    return np.full((rows * 4, cols * 4), fill, dtype=np.int8)


def test_perc_occupancy_threshold():
    data = grid()
    data[8:10, 8] = 100  # 2 of 16 px of cell (2, 2) = 12.5 %
    d10 = decompose(data, RES, 0.0, 0.0, DecompositionOptions(perc_occupancy=10, **POINT))
    d15 = decompose(data, RES, 0.0, 0.0, DecompositionOptions(perc_occupancy=15, **POINT))
    d125 = decompose(data, RES, 0.0, 0.0, DecompositionOptions(perc_occupancy=12.5, **POINT))
    assert d10.state[2, 2] == OCCUPIED and d125.state[2, 2] == OCCUPIED  # "reaches" the share
    assert d15.state[2, 2] == FREE and d15.traversable[2, 2]
    # perc 0 does not make an empty cell occupied
    d0 = decompose(data, RES, 0.0, 0.0, DecompositionOptions(perc_occupancy=0, **POINT))
    assert d0.state[3, 3] == FREE


def test_partially_occupied_pixels_count_conservatively():
    data = grid()
    data[8:12, 8:12] = 55  # between free (50) and occupied (65) thresholds
    data[12:16, 12:16] = 40  # p < 0.5: free (e.g. seen free by a single SLAM scan)
    d = decompose(data, RES, 0.0, 0.0, DecompositionOptions(perc_occupancy=50, **POINT))
    assert d.state[2, 2] == OCCUPIED
    assert d.state[3, 3] == FREE


def test_unknown_cells_are_unknown_but_traversable():
    data = grid()
    data[8:12, 8:12] = -1
    data[12:16, 12:14] = -1  # half unknown, half free: known -> free
    d = decompose(data, RES, 0.0, 0.0, DecompositionOptions(**POINT))
    assert d.state[2, 2] == UNKNOWN and d.traversable[2, 2]
    assert d.state[3, 3] == FREE
    assert d.to_cell_grid(1.0).data[2, 2] == CellGrid.UNKNOWN


def test_border_is_occupied():
    d = decompose(grid(), RES, 0.0, 0.0, DecompositionOptions(**POINT))
    assert d.state.shape == (6, 6)
    ring = np.ones((6, 6), dtype=bool)
    ring[1:-1, 1:-1] = False
    assert (d.state[ring] == OCCUPIED).all() and (d.state[~ring] == FREE).all()
    assert not d.traversable[ring].any()


def test_cell_size_geometry_and_alignment():
    d = decompose(grid(), RES, 0.0, 0.0, DecompositionOptions(safety_distance_m=0.3, **POINT))
    assert d.px_per_cell == 6 and d.cell_m == pytest.approx(0.3)
    # a map whose origin is off the cell lattice: the cell corners stay on multiples of the cell
    d = decompose(grid(), RES, 0.13, -0.27, DecompositionOptions(**POINT))
    assert d.origin_x / 0.2 == pytest.approx(round(d.origin_x / 0.2), abs=0.26)
    assert (d.origin_x - 0.13) / RES == pytest.approx(round((d.origin_x - 0.13) / RES))
    assert d.origin_x <= 0.13 and d.origin_y <= -0.27
    # the same map moved by a whole cell yields the same cells, shifted
    a = decompose(grid(), RES, 0.0, 0.0, DecompositionOptions(**POINT))
    b = decompose(grid(), RES, 0.2, 0.4, DecompositionOptions(**POINT))
    assert (b.origin_x, b.origin_y) == pytest.approx((0.2, 0.4))
    assert np.array_equal(a.state, b.state)
    r, c = a.world_to_cell(0.5, 0.3)
    assert (r, c) == (1, 2)
    x, y = a.cell_to_world(r, c)
    assert (float(x), float(y)) == pytest.approx((0.5, 0.3))


def test_clearance_makes_cells_near_walls_not_traversable():
    data = grid(10, 10)
    data[:, 20] = 100  # a wall at x = 1.0 m (pixel column 20)
    opts = DecompositionOptions(robot_radius_m=0.2, clearance_margin_m=0.05)
    d = decompose(data, RES, 0.0, 0.0, opts)
    need = opts.required_clearance_m(0.2)
    assert need == pytest.approx(math.hypot(0.2, 0.1) + 0.05)
    for col in range(1, 9):
        x = float(d.cell_to_world(5, col)[0])
        dist = abs(x - 1.025) - 0.025  # distance from the cell centre to the wall pixel's edge
        if dist < need - 0.03:
            assert not d.traversable[5, col]
        elif dist > need + 0.03:
            assert d.traversable[5, col]
    assert d.state[5, 3] == FREE  # thesis state free, but too close for the robot
    assert d.to_cell_grid(0.0).data[5, 4] == CellGrid.OCCUPIED


def test_cover_box_extends_the_grid_with_unknown_cells():
    d = decompose(grid(), RES, 0.0, 0.0, DecompositionOptions(**POINT), cover=(0.0, 0.1, 3.4, 0.9))
    assert d.width * d.cell_m >= 3.4 - 1e-9
    r, c = d.world_to_cell(3.0, 0.5)
    assert d.state[r, c] == UNKNOWN and d.traversable[r, c]
    assert d.state[r, 5] == FREE  # the old map edge is no longer the border
    assert d.state[r, 6] == UNKNOWN  # beyond the original map: unknown (free until seen)


def test_segment_clear_and_nearest_traversable():
    data = grid(10, 10)
    data[16:24, 16:24] = 100  # a box at (0.8..1.2, 0.8..1.2)
    d = decompose(data, RES, 0.0, 0.0, DecompositionOptions(robot_radius_m=0.2))
    assert not d.segment_clear(0.3, 1.0, 1.7, 1.0, 0.2)
    assert d.segment_clear(0.3, 0.3, 1.7, 0.3, 0.2)
    r, c = d.world_to_cell(1.0, 1.0)
    near = d.nearest_traversable(r, c)
    assert near is not None and d.traversable[near]
    assert d.nearest_traversable(r, c, max_cells=1) is None


def test_mark_points():
    data = grid()
    out = mark_points(data, RES, 0.0, 0.0, np.array([[0.51, 0.52], [-5.0, 0.0]]))
    assert out[10, 10] == 100 and out.sum() == 100 and data.sum() == 0


def test_bad_options():
    with pytest.raises(ValueError):
        DecompositionOptions(safety_distance_m=0)
    with pytest.raises(ValueError):
        DecompositionOptions(perc_occupancy=120)
    with pytest.raises(ValueError):
        DecompositionOptions(free_threshold=70, occupied_threshold=65)
