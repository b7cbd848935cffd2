"""The reduced closed-loop bench (CI): simulator + SLAM + planner cores reach the goal, 0 collisions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner import bench


def test_quick_closed_loop_reaches_goal_without_collision():
    r = bench.quick_closed_loop()
    assert r.state == "reached", r.message
    assert r.collisions == 0
    assert r.success and r.final_error_m <= 0.3
    assert r.optimal_cells > 0 and math.isfinite(r.overhead_pct)
    assert len(r.plan_ms) > 10


def test_maze_grid_is_connected_and_deterministic():
    a = bench.maze_grid(64, seed=3)
    b = bench.maze_grid(64, seed=3)
    assert a.shape == (64, 64) and np.array_equal(a, b)
    qs = bench._queries(a, 4, seed=0, min_sep=10)
    from services.planner.astar import astar

    assert all(astar(a, s, g) is not None for s, g in qs)


def test_bench_on_a_map_file_runs_and_ends_with_one_json_line(capsys, tmp_path):
    import argparse
    import json

    from services.maps.map_io import bundled_map_path

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--map", bundled_map_path("generic"), "--costmap-goals", "1", "--no-slam",
                              "--maps", bundled_map_path("maze")])  # a path in --maps once crashed
    assert bench.run(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    report = json.loads(out[-1])
    suite = report["costmap_suite"]
    assert list(suite) == ["generic.yaml"] and suite["generic.yaml"]["goals"] == 1
    assert suite["generic.yaml"]["reached"] == 1 and suite["generic.yaml"]["collisions"] == 0
    bad = parser.parse_args(["--map", str(tmp_path / "missing.yaml")])
    assert bench.run(bad) == 2
    assert "missing.yaml" in capsys.readouterr().out


def test_closed_loop_time_limit_scales_with_the_optimum_and_trace_sees_every_step():
    """The costmap / floor-plan suites give a goal max(limit, factor x its optimum's length): a
    goal needing more than the fixed limit is then driven to the end, a short one is not."""
    from services.planner.scenarios import random_corridors

    sc = random_corridors(0.4, 3.0, 1, seed=0)[0]
    kw = dict(goal=sc.goal, start=sc.start, use_slam=False, kinematics="omni", map_image=sc.map, planner="costmap")
    steps = []
    cut = bench.closed_loop("corridor", max_time_s=2.0, trace=lambda t, world, nav: steps.append(t), **kw)
    assert cut.state == "navigating" and cut.sim_time_s == pytest.approx(2.0, abs=0.1)
    assert len(steps) == round(cut.sim_time_s * bench.CONTROL_HZ)
    assert cut.optimal_m > 2.0  # the goal needs more than the 2 s limit at 0.4 m/s
    full = bench.closed_loop("corridor", max_time_s=2.0, time_per_optimum_m=10.0, **kw)
    assert full.state == "reached" and full.success, full.message
    assert 2.0 < full.sim_time_s <= 10.0 * full.optimal_m


def test_premap_maps_the_plan_then_drives_chained_legs_with_slam_in_the_loop():
    """--premap plumbing on a 6 x 5 m floor plan: the explorer + SLAM map it, then two legs are
    driven one after another from where the robot is, SLAM still in the loop."""
    from services.maps.floorplan import random_floor_plan
    from services.planner import bench_costmap as bc

    plan = random_floor_plan(0, width_m=6.0, height_m=5.0)
    lines = []
    o = bc.premap_one("tiny", plan.map, plan.start, 2, 0, "omni", log=lines.append)
    m = o["mapping"]
    assert m["state"] == "done" and m["coverage"] >= 0.95 and m["collisions"] == 0, m
    assert lines[0].startswith("    tiny: mapped after") and len(lines) == 3, lines
    legs = o["legs"]
    assert [g["state"] for g in legs] == ["reached", "reached"], legs
    assert o["reached"] == 2 and o["collisions"] == 0
    # the first leg starts where the mapping run left the robot, the second where the first ended
    assert math.hypot(legs[1]["start"][0] - legs[0]["goal"][0], legs[1]["start"][1] - legs[0]["goal"][1]) <= 0.3
    for g in legs:
        # >= 2 m from the previous goal, which the robot reached within 0.3 m
        assert math.hypot(g["start"][0] - g["goal"][0], g["start"][1] - g["goal"][1]) >= 1.7
        assert g["final_error_m"] <= 0.3
        # the map is known: the driven length is the optimum's within a few %, never far off
        assert math.isfinite(g["overhead_pct"]) and -10.0 < g["overhead_pct"] < 10.0, g
        # SLAM's pose drove the planner: off the truth, but by centimetres
        assert 0.0 < g["slam_max_error_m"] < 0.1
    assert math.isclose(o["mean_overhead_pct"], sum(g["overhead_pct"] for g in legs) / 2)


def test_premap_refuses_no_slam(capsys):
    import argparse

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--parts", "floorplans", "--premap", "--no-slam"])
    assert bench.run(args) == 2
    assert "--premap" in capsys.readouterr().out
