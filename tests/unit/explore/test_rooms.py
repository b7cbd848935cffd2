"""Rooms (services/explore/rooms.py) and how the explorer uses them."""

from __future__ import annotations

import numpy as np
import pytest

from services.explore.costmap import Costmap
from services.explore.explorer import Explorer, ExplorerOptions
from services.explore.rooms import room_labels

RES = 0.05


def opts(**kw) -> ExplorerOptions:
    """ExplorerOptions for the hand-made grids: their unknown pockets (1-3 m^2) are smaller than the
    default ``min_pocket_m2``, so the rule is off unless a test sets it (it has its own test)."""
    return ExplorerOptions(**{"min_pocket_m2": 0.0, **kw})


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
    ex = Explorer(opts(**options))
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
