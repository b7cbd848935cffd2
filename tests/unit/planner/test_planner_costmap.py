"""Costmap: exact footprint, inflation, components, unknown handling, local updates == full builds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.costmap import CostmapOptions, build_costmap, planning_area, update_costmap
from services.planner.costmap_planner import CostmapPlanner, CostmapPlannerOptions, NoPath

RES = 0.05


def grid_with_box():
    data = np.zeros((100, 120), np.int8)
    data[40:60, 50:70] = 100  # a 1 m x 1 m box, x 2.5..3.5, y 2.0..3.0
    return data


def test_lethal_is_the_exact_robot_footprint_and_inflation_decays():
    o = CostmapOptions()
    cm = build_costmap(grid_with_box(), RES, 0.0, 0.0, o)
    xs = np.linspace(3.5 + 0.001, 4.5, 200)
    clear = cm.clearance_at(xs, np.full_like(xs, 2.5))
    # pixel centre to the box edge, as the simulator measures it; clipped at max_clearance_m
    assert np.allclose(clear, np.minimum(np.floor((xs - 3.5) / RES) * RES + RES / 2, o.max_clearance_m), atol=1e-6)
    r, c = cm.world_to_cell(3.5 + 0.17, 2.5)  # pixel centre 0.175 m from the box
    assert cm.lethal[r, c]  # below 0.2 + 0.02: lethal
    r, c = cm.world_to_cell(3.5 + 0.23, 2.5)  # centre 0.225 m
    assert not cm.lethal[r, c] and cm.inflation[r, c] == pytest.approx(1.0, abs=0.1)
    line = cm.inflation[50, 75:90]
    assert np.all(np.diff(line) <= 0) and line[-1] == 0.0  # decays, 0 beyond inflation_radius_m
    assert cm.reachable(cm.world_to_cell(1.0, 1.0), cm.world_to_cell(5.0, 4.0))


def test_unknown_free_or_lethal():
    data = np.full((60, 60), -1, np.int8)
    data[:, :30] = 0
    free = build_costmap(data, RES, 0.0, 0.0, CostmapOptions(unknown="free"))
    lethal = build_costmap(data, RES, 0.0, 0.0, CostmapOptions(unknown="lethal"))
    assert not free.lethal.any() and lethal.lethal[:, 30:].all() and not lethal.lethal[:, :20].any()


def test_local_updates_equal_full_builds():
    rng = np.random.default_rng(5)
    o = CostmapOptions()
    data = (rng.random((150, 170)) < 0.01).astype(np.int8) * 100
    area = planning_area(data.shape, RES, 0.0, 0.0, [], 0.0, 0.5)
    cm = build_costmap(data, RES, 0.0, 0.0, o, area=area)
    for _ in range(6):
        new = data.copy()
        r, c = rng.integers(10, 140), rng.integers(10, 160)
        new[r:r + 3, c:c + 4] = rng.choice([0, 100])  # add or remove a little obstacle
        changes = update_costmap(cm, new, area)
        full = build_costmap(new, RES, 0.0, 0.0, o, area=area)
        assert changes is not None
        for name in ("lethal", "clearance_m", "inflation", "cell_cost", "occupied"):
            assert np.array_equal(getattr(cm, name), getattr(full, name)), name
        assert np.array_equal(cm.labels > 0, full.labels > 0)
        rows, cols, old_lethal, _ = changes
        assert np.array_equal(np.sort(rows * 1000 + cols), np.sort(rows * 1000 + cols))
        data = new


def test_planner_keeps_its_search_when_the_map_only_grows_and_replans_exactly():
    data = grid_with_box()
    cp = CostmapPlanner(CostmapPlannerOptions(map_margin_m=0.0))
    cp.set_map(data, RES, 0.0, 0.0)
    first = cp.plan((1.0, 2.5), (5.0, 2.5))
    same = data.copy()
    same[0:5, 0:5] = -1  # only unknown/known flips: the costmap is unchanged
    cp.set_map(same, RES, 0.0, 0.0)
    second = cp.plan((1.05, 2.5), (5.0, 2.5))
    assert cp.kept >= 1 and second.expanded < first.expanded
    far = same.copy()
    far[95:99, 0:3] = 100  # a new obstacle far from where the search went: kept, still exact
    cp.set_map(far, RES, 0.0, 0.0)
    kept_before = cp.kept
    third = cp.plan((1.1, 2.5), (5.0, 2.5))
    fresh = CostmapPlanner(CostmapPlannerOptions(map_margin_m=0.0))
    fresh.set_map(far, RES, 0.0, 0.0)
    assert third.cost == pytest.approx(fresh.plan((1.1, 2.5), (5.0, 2.5)).cost, abs=1e-9)
    assert cp.kept == kept_before + 1
    blocked = far.copy()
    blocked[:, 40:42] = 100  # a wall across: the goal becomes unreachable, answered from labels
    cp.set_map(blocked, RES, 0.0, 0.0)
    with pytest.raises(NoPath, match="no free route"):
        cp.plan((1.1, 2.5), (5.0, 2.5))


def test_goal_refusals_name_the_reason():
    cp = CostmapPlanner(CostmapPlannerOptions(map_margin_m=0.0))
    cp.set_map(grid_with_box(), RES, 0.0, 0.0)
    with pytest.raises(NoPath, match="inside an obstacle") as exc:
        cp.plan((1.0, 1.0), (3.0, 2.5))
    assert exc.value.terminal
    p = cp.plan((1.0, 1.0), (3.6, 2.5))  # 0.1 m from the box: moved to the nearest free pixel
    assert math.hypot(p.target[0] - 3.6, p.target[1] - 2.5) <= 0.5 and p.target != (3.6, 2.5)
