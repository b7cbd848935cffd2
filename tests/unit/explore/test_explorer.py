"""The explorer core on hand-made maps, with the planner's verdicts fed by hand (clock passed in)."""

from __future__ import annotations

import numpy as np
import pytest

from services.explore.explorer import Explorer, ExplorerOptions
from services.explore.loop import count_reselected

RES = 0.05


def opts(**kw) -> ExplorerOptions:
    """ExplorerOptions for the hand-made grids: their unknown pockets (1-3 m^2) are smaller than the
    default ``min_pocket_m2``, so the rule is off unless a test sets it (it has its own test)."""
    return ExplorerOptions(**{"min_pocket_m2": 0.0, **kw})


def two_pockets(left_unknown=True, right_unknown=True):
    """6 x 3 m walled room, known free in the middle; unknown pockets at both ends."""
    d = np.zeros((60, 120), dtype=np.int8)
    d[:2, :] = d[-2:, :] = 100
    d[:, :2] = d[:, -2:] = 100
    if left_unknown:
        d[2:-2, 2:12] = -1
    if right_unknown:
        d[2:-2, 100:118] = -1
    return d


def started(options=None, pose=(2.0, 1.5, 0.0), grid=None):
    ex = Explorer(options or opts())
    ex.set_pose(*pose, 0.0)
    ex.set_map(two_pockets() if grid is None else grid, RES, 0.0, 0.0, 0.0)
    assert ex.start(0.0)
    return ex


def verdict(ex, state, goal, t):
    """The planner's statuses for our goal: navigating first, then ``state``."""
    ex.set_nav_status("navigating", goal, t - 0.5)
    ex.set_nav_status(state, goal, t)


def test_nearest_picks_the_closer_frontier_and_reached_is_never_reselected():
    ex = started(opts(strategy="nearest", switch_on_vanish=False))
    out = ex.update(0.1)
    assert out.goal is not None and out.goal[0] < 1.0  # left pocket edge (x = 0.6), 1.4 m away
    assert ex.state == "exploring" and ex.frontiers_left == 2
    verdict(ex, "reached", out.goal, 5.0)
    ex.set_pose(out.goal[0], out.goal[1], 0.0, 5.0)
    ex.set_map(two_pockets(), RES, 0.0, 0.0, 5.0)  # left pocket still unknown (say, not observable)
    out2 = ex.update(5.1)
    assert out2.goal is not None and out2.goal[0] > 4.5  # the right one; left one excluded for good
    assert ex.frontiers_left == 1
    kinds = [e.kind for e in ex.events]
    assert kinds == ["selected", "reached", "selected"]
    assert count_reselected(ex.events, ex.options.visited_radius_m) == 0


def test_planner_failure_defers_then_blacklists_and_exploration_ends():
    ex = started(opts(max_no_path=2))
    first = ex.update(0.1).goal
    verdict(ex, "no_path", first, 1.0)
    second = ex.update(1.1).goal
    assert ex.events[1].kind == "deferred"
    assert second is not None and abs(second[0] - first[0]) > 2.0
    verdict(ex, "blocked", second, 2.0)
    out = ex.update(2.1)
    assert ex.events[3].kind == "blacklisted"
    assert out.goal is None and out.cancel
    for k in range(3):  # fresh maps, but a deferred frontier waits for its retry: not done
        ex.set_map(two_pockets(), RES, 0.0, 0.0, 3.0 + k)
        ex.update(3.1 + k)
    assert ex.state == "exploring" and "retrying" in ex.message
    retry = ex.update(1.0 + ex.options.retry_after_s + 0.1).goal
    assert retry == first  # tried again once
    verdict(ex, "no_path", first, 40.0)
    assert ex.update(40.1).goal is None
    finished = []
    for k in range(3):
        ex.set_map(two_pockets(), RES, 0.0, 0.0, 41.0 + k)
        finished.append(ex.update(41.1 + k).finished)
    assert ex.state == "done" and finished == [False, True, False]  # ends on the 2nd fresh empty map, once
    assert "2 unreachable or excluded" in ex.message
    assert [e.kind for e in ex.events].count("blacklisted") == 2
    assert count_reselected(ex.events, ex.options.visited_radius_m) == 0


def test_stale_verdict_before_navigating_is_ignored():
    ex = started()
    goal = ex.update(0.1).goal
    ex.set_nav_status("no_path", goal, 0.3)  # published before the planner got our goal
    assert ex.update(0.4).goal is None and ex.target is not None
    ex.set_nav_status("no_path", goal, 2.0)  # still no "navigating" after the grace time: believed
    ex.update(2.1)
    assert ex.events[1].kind == "deferred"


def test_status_of_another_goal_is_ignored():
    ex = started()
    goal = ex.update(0.1).goal
    verdict(ex, "no_path", (goal[0] + 1.0, goal[1]), 1.0)  # an old goal's verdict
    assert ex.update(1.1).goal is None and ex.target is not None


def test_stall_blacklists_and_cancels():
    ex = started(opts(stall_timeout_s=5.0))
    goal = ex.update(0.1).goal
    t = 0.1
    while t < 4.5:
        t += 0.5
        ex.set_pose(2.0, 1.5, 0.0, t)  # pushing against glass: no motion
        out = ex.update(t)
        assert out.goal is None
    t += 1.0
    out = ex.update(t)
    assert ex.events[1].kind == "blacklisted" and "no progress" in ex.events[1].reason
    assert out.goal is not None and out.goal != goal


def test_vanished_frontier_is_done_on_the_way():
    ex = started(opts(strategy="nearest", switch_on_vanish=True))
    goal = ex.update(0.1).goal
    ex.set_map(two_pockets(left_unknown=False), RES, 0.0, 0.0, 1.0)  # left pocket observed from afar
    out = ex.update(1.1)
    assert ex.events[1].kind == "observed" and ex.events[1].reason == "observed on the way"
    assert out.goal is not None and out.goal[0] > 4.5


@pytest.mark.parametrize("radius", [0.5, 0.0])
def test_an_observed_place_that_comes_back_is_not_selected_again(radius):
    # the observed left pocket's frontier comes back (cells at its edge flicker between free and
    # wall; here without the seen-cells memory, which alone would hide a re-rendered hole): with
    # the observed radius on it is the same place, not new space; off, it is selected again
    ex = started(opts(observed_radius_m=radius, remember_seen=False))
    first = ex.update(0.1).goal
    assert first[0] < 1.0
    ex.set_map(two_pockets(left_unknown=False), RES, 0.0, 0.0, 1.0)
    second = ex.update(1.1).goal
    assert ex.events[1].kind == "observed" and second[0] > 4.5
    ex.set_map(two_pockets(), RES, 0.0, 0.0, 2.0)  # the left pocket is back
    ex.update(2.1)
    verdict(ex, "reached", second, 3.0)
    ex.set_pose(second[0], second[1], 0.0, 3.0)
    ex.set_map(two_pockets(), RES, 0.0, 0.0, 3.0)
    third = ex.update(3.1).goal
    if radius > 0:
        assert third is None and ex.frontiers_left == 0
    else:
        assert third is not None and third[0] < 1.0


def test_cost_strategy_trades_distance_for_gain():
    grid = two_pockets()
    grid[2:-2, 2:10] = 0  # left pocket only 2 cells wide: little unknown around it
    grid[2:-2, 12:14] = -1
    near_small = opts(strategy="nearest", switch_on_vanish=False)
    ex = started(near_small, pose=(2.4, 1.5, 0.0), grid=grid)
    assert ex.update(0.1).goal[0] < 1.0
    ex = started(opts(strategy="cost", gain_weight=2.0, turn_weight_m=0.0), pose=(2.4, 1.5, 0.0), grid=grid)
    assert ex.update(0.1).goal[0] > 4.5


def test_area_bound_ignores_outside_frontiers():
    ex = started(opts(area=(1.0, 0.0, 6.0, 3.0)))
    out = ex.update(0.1)
    assert out.goal[0] > 4.5 and ex.frontiers_left == 1


def test_stop_and_restart():
    ex = started()
    assert ex.update(0.1).goal is not None
    assert ex.stop(1.0) and ex.state == "stopped"
    assert ex.update(1.1) == type(ex.update(1.1))()  # nothing to do
    assert not ex.stop(1.2)
    assert ex.start(2.0) and ex.state == "exploring"
    assert ex.update(2.1).goal is not None


def test_manual_override_stops_exploring():
    ex = started()
    goal = ex.update(0.1).goal
    verdict(ex, "canceled", goal, 1.0)
    ex.update(1.1)
    assert ex.state == "stopped" and "canceled" in ex.message


def test_return_to_start_then_done():
    grid = two_pockets(left_unknown=False, right_unknown=False)
    ex = started(opts(return_to_start=True, done_confirm_maps=1), pose=(3.0, 1.5, 0.0), grid=grid)
    ex.start_pose = (2.0, 1.5, 0.0)
    out = ex.update(0.1)
    assert ex.state == "returning" and out.goal == (2.0, 1.5)
    verdict(ex, "reached", (2.0, 1.5), 4.0)
    out = ex.update(4.1)
    assert ex.state == "done" and out.finished


def test_distance_driven_counts_while_active_only():
    ex = Explorer()
    ex.set_pose(0.0, 0.0, 0.0, 0.0)
    ex.set_pose(1.0, 0.0, 0.0, 1.0)
    assert ex.distance_m == 0.0
    ex.set_map(two_pockets(), RES, 0.0, 0.0, 1.0)
    ex.start(1.0)
    ex.set_pose(1.0, 1.0, 0.0, 2.0)
    ex.set_pose(9.0, 1.0, 0.0, 3.0)  # a jump (relocalisation) is not driving
    assert ex.distance_m == pytest.approx(1.0)


def test_bad_options():
    with pytest.raises(ValueError, match="strategy"):
        opts(strategy="random")
    with pytest.raises(ValueError, match="area"):
        opts(area=(1.0, 0.0, 0.0, 1.0))


def test_no_path_twice_from_one_spot_repositions_without_charging_the_frontiers():
    ex = started()
    first = ex.update(0.1).goal
    verdict(ex, "no_path", first, 1.0)
    second = ex.update(1.1).goal
    verdict(ex, "no_path", second, 2.0)  # again, robot has not moved: its spot is the problem
    move = ex.update(2.1).goal
    assert [e.kind for e in ex.events][-2:] == ["stuck", "reposition"]
    assert move is not None and move not in (first, second)
    assert ex.target.reposition and "roomier" in ex.message
    ex.set_pose(move[0], move[1], 0.0, 5.0)
    ex.update(5.1)  # arrived: back to the frontiers once their retry time comes
    assert ex.target is None
    assert not any(e.kind == "blacklisted" for e in ex.events)


def test_a_hole_reopened_in_explored_space_is_no_frontier_but_a_new_map_is():
    """SLAM's re-render after a loop closure (key frames only) can turn explored cells unknown
    again: remembered as seen, they make no frontier. A map that lost most of it is a new map."""
    explored = two_pockets(left_unknown=False, right_unknown=False)  # all known: nothing to explore
    holed = explored.copy()
    holed[20:40, 50:70] = -1  # a 1 x 1 m hole in the middle of the explored room
    for remember, frontiers in ((True, 0), (False, 1)):
        ex = started(opts(remember_seen=remember), grid=explored)
        ex.update(0.1)
        assert ex.frontiers_left == 0
        ex.set_map(holed, RES, 0.0, 0.0, 1.0)
        ex.update(1.1)
        assert ex.frontiers_left == frontiers, remember
    # the same room on a grid grown by 1 m to the left (new origin): the memory lines up
    grown = np.full((60, 140), -1, dtype=np.int8)
    grown[:, 20:] = holed
    ex = started(opts(), grid=explored)
    ex.update(0.1)
    ex.set_map(grown, RES, -1.0, 0.0, 1.0)
    ex.update(1.1)
    assert ex.frontiers_left == 0  # the hole is remembered; the new strip left of the wall has no free cell
    # a fresh map (SLAM reset): mostly unknown, so the memory starts afresh and its frontier counts
    fresh = np.full((60, 120), -1, dtype=np.int8)
    fresh[15:45, 10:70] = 0  # 3 x 1.5 m seen around the robot
    ex = started(opts(), grid=explored)
    ex.update(0.1)
    ex.set_map(fresh, RES, 0.0, 0.0, 1.0)
    ex.update(1.1)
    assert ex.state == "exploring" and ex.frontiers_left >= 1


def test_a_small_enclosed_pocket_is_not_worth_the_trip():
    from services.explore.costmap import Costmap
    from services.explore.frontiers import find_frontiers

    grid = two_pockets()  # left pocket 56 x 10 cells (1.4 m^2), right 56 x 18 (2.52 m^2)
    grid[28:34, 50:56] = -1  # a 0.3 x 0.3 m unknown island 0.5 m ahead of the robot (a shadow)
    pockets = sorted(round(f.pocket_m2, 4) for f in find_frontiers(Costmap.from_grid(grid, RES, 0.0, 0.0)))
    assert pockets == [0.09, 1.4, 2.52]
    base = started(opts(strategy="nearest", switch_on_vanish=False, min_pocket_m2=0.5), grid=grid)
    goal = base.update(0.1).goal
    assert base.frontiers_left == 3 and 2.0 < goal[0] < 3.3  # the baseline takes every frontier: the island
    ours = started(opts(min_pocket_m2=0.5), grid=grid)
    goal = ours.update(0.1).goal
    assert ours.frontiers_left == 2 and goal[0] < 1.0  # the island is skipped: the left pocket
    big = started(opts(min_pocket_m2=2.0), grid=grid)
    assert big.update(0.1).goal[0] > 4.5 and big.frontiers_left == 1
