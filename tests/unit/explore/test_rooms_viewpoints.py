"""Rooms (services/explore/rooms.py), viewpoints (viewpoint.py) and how the explorer uses them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.explore.costmap import Costmap
from services.explore.explorer import Explorer, ExplorerOptions
from services.explore.rooms import room_labels
from services.explore.viewpoint import first_visible, unknown_edge

RES = 0.05


def two_rooms(door_rows=(25, 43)):
    """6 x 3 m, a wall at x = 2.9-3.1 m with a 0.9 m door; all known free."""
    d = np.zeros((60, 120), dtype=np.int8)
    d[:2, :] = d[-2:, :] = 100
    d[:, :2] = d[:, -2:] = 100
    d[:, 58:62] = 100
    d[door_rows[0]:door_rows[1], 58:62] = 0
    return d


def test_a_door_splits_two_rooms_and_cells_by_a_wall_belong_to_their_own_side():
    labels = room_labels(Costmap.from_grid(two_rooms(), RES, 0.0, 0.0))
    left, right = labels[30, 20], labels[30, 100]
    assert left > 0 and right > 0 and left != right
    assert labels[5, 56] == left and labels[5, 63] == right  # 0.1 m from the wall, either side
    assert set(np.unique(labels)) == {left, right}
    wide = room_labels(Costmap.from_grid(two_rooms(door_rows=(5, 55)), RES, 0.0, 0.0))  # a 2.5 m opening
    assert len(np.unique(wide)) == 1


def explore_once(grid, pose, **options):
    ex = Explorer(ExplorerOptions(**options))
    ex.set_pose(*pose, 0.0)
    ex.set_map(grid, RES, 0.0, 0.0, 0.0)
    assert ex.start(0.0)
    out = ex.update(0.1)
    assert out.goal is not None
    return ex, out.goal


@pytest.mark.parametrize("penalty", [8.0, 0.0])
def test_the_room_is_finished_before_a_nearer_frontier_behind_the_door(penalty):
    grid = two_rooms()
    grid[2:58, 2:8] = -1  # the far end of the robot's room, 2.3 m of path away
    grid[2:12, 64:76] = -1  # a corner just through the door, about 1.5 m away
    ex, goal = explore_once(grid, (2.6, 1.6, 0.0), room_penalty_m=penalty)
    nearest = min(ex.candidates, key=lambda c: c.path_m)
    assert nearest.goal[0] > 3.0  # the one behind the door is the nearest by path
    if penalty > 0:
        assert goal[0] < 1.0  # our room first
    else:
        assert goal == nearest.goal


def test_first_visible_casts_rays_over_free_cells_only():
    free = np.ones((10, 10), dtype=bool)
    free[5, :8] = False  # a wall with a gap at columns 8, 9
    # (0, 0) -> (9, 0) crosses the wall; (9, 9) -> (9, 0) runs along row 9
    for kernel in (True, False):
        assert first_visible(free, [0, 9], [0, 9], [9], [0], 1, use_kernel=kernel) == 1
        assert first_visible(free, [0], [0], [9], [0], 1, use_kernel=kernel) == -1
        assert first_visible(free, [0], [0], [9, 4], [0, 0], 1, use_kernel=kernel) == 0  # (4, 0) is visible
        assert first_visible(free, [0], [0], [9, 4], [0, 0], 2, use_kernel=kernel) == -1


def test_unknown_edge_is_the_unknown_neighbours_subsampled():
    unknown = np.zeros((10, 10), dtype=bool)
    unknown[:, 7:] = True
    rows, cols = unknown_edge(unknown, np.array([[3, 6], [4, 6]]))
    assert list(zip(rows, cols)) == [(2, 7), (3, 7), (4, 7), (5, 7)]
    rows, cols = unknown_edge(unknown, np.array([[r, 6] for r in range(10)]), max_cells=4)
    assert len(rows) == 4 and rows[0] == 0 and rows[-1] == 9


def test_a_viewpoint_sees_round_the_corner_and_is_nearer_than_the_frontier():
    d = np.zeros((60, 120), dtype=np.int8)
    d[:2, :] = d[-2:, :] = 100
    d[:, :2] = d[:, -2:] = 100
    d[15:58, 58:62] = 100  # a wall from the top, a 0.65 m gap at the bottom
    d[30:58, 62:90] = -1  # unknown right of the wall, top: only seen from the right side
    pose = (1.0, 2.5, 0.0)
    ex0, _goal0 = explore_once(d, pose, view_m=0.0, room_penalty_m=0.0)
    ex1, goal1 = explore_once(d, pose, view_m=1.5, room_penalty_m=0.0)
    c1 = ex1.tour[0]
    assert goal1[0] > 3.1  # on the far side of the wall, where the unknown edge is visible
    assert math.dist(goal1, c1.frontier.middle) <= 1.5 + 1e-9
    same = min(ex0.candidates, key=lambda c: math.dist(c.frontier.middle, c1.frontier.middle))
    assert c1.path_m < same.path_m  # nearer than driving onto the frontier
