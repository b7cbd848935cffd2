"""Closed loop without the bus (simulator + SLAM + planner + explorer cores, sim time): a small
map gets explored to the end by itself; frontiers behind glass are blacklisted, not retried."""

from __future__ import annotations

import pytest

from services.explore.explorer import ExplorerOptions
from services.explore.loop import explore_closed_loop, glass_world
from services.maps.floorplan import random_floor_plan


@pytest.mark.parametrize("kinematics", ["omni", "diff"])
def test_small_floor_plan_is_explored_to_the_end(kinematics):
    plan = random_floor_plan(0, width_m=10.0, height_m=8.0, door_m=(0.8, 0.9))
    r = explore_closed_loop(plan.map, plan.start, kinematics=kinematics, max_time_s=600.0)
    assert r.state == "done", r.message
    assert r.coverage >= 0.95, r.figures()
    assert r.wall_recall >= 0.95, r.figures()
    assert r.collisions == 0
    assert r.reselected == 0
    assert r.goals >= 3 and r.distance_m > 5.0


def test_frontiers_behind_glass_are_blacklisted_not_retried():
    m, glass, start = glass_world()
    options = ExplorerOptions(stall_timeout_s=10.0)
    r = explore_closed_loop(m, start, glass=glass, options=options, max_time_s=600.0)
    assert r.state == "done", r.message  # ended by itself, long before the time limit
    assert r.sim_time_s < 300.0
    assert r.blacklisted >= 1
    assert r.reselected == 0
    behind = [e for e in r.events if e.kind == "selected" and e.goal[0] > 5.5]
    assert behind, "the shadows behind the glass should look like reachable frontiers"
    # each frontier behind the glass was tried at most once, and each try ended blacklisted, or
    # observed (the lidar sees through the glass: a shadow there can get mapped on the way)
    closed = {e.goal for e in r.events if e.kind == "blacklisted"}
    seen = {e.goal for e in r.events if e.kind == "observed"}
    assert all(e.goal in closed | seen for e in behind)
    assert any(e.goal in closed for e in behind)
    assert len({e.goal for e in behind}) == len(behind)
    assert r.coverage >= 0.95  # the reachable side got mapped


def test_stop_ends_the_exploration():
    plan = random_floor_plan(0, width_m=10.0, height_m=8.0, door_m=(0.8, 0.9))
    r = explore_closed_loop(plan.map, plan.start, stop_at_s=8.0, max_time_s=60.0)
    assert r.state == "stopped"
    assert r.sim_time_s < 12.0
