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


@pytest.mark.parametrize("seed", range(4))
def test_local_updates_equal_full_builds(seed):
    """Random updates (obstacles added and removed, several far apart at once, unknown flips,
    values across the threshold) applied in place: bit for bit the full build of the new grid."""
    rng = np.random.default_rng(5 + seed)
    o = CostmapOptions()
    data = (rng.random((150, 230)) < 0.01).astype(np.int8) * 100
    area = planning_area(data.shape, RES, 0.0, 0.0, [], 0.0, 0.5)
    cm = build_costmap(data, RES, 0.0, 0.0, o, area=area)
    prev_lethal, prev_cost = cm.lethal.copy(), cm.cell_cost.copy()
    for _ in range(8):
        new = data.copy()
        for _blob in range(int(rng.integers(1, 4))):
            r, c = rng.integers(0, 147), rng.integers(0, 226)
            new[r:r + 3, c:c + 4] = rng.choice([0, 100, 70, 50, -1])
        changes = update_costmap(cm, new, area, max_window_share=1.0, tile_px=int(rng.choice([16, 64])))
        full = build_costmap(new, RES, 0.0, 0.0, o, area=area)
        assert changes is not None
        for name in ("lethal", "clearance_m", "inflation", "cell_cost", "occupied", "known"):
            assert np.array_equal(getattr(cm, name), getattr(full, name)), name
        assert np.array_equal(cm.labels > 0, full.labels > 0)
        rows, cols, old_lethal, old_cost = changes
        flat = rows * 1000 + cols
        assert len(np.unique(flat)) == len(flat)
        was = np.zeros(cm.lethal.shape, bool)
        was[rows, cols] = True
        assert np.array_equal(was, (full.lethal != prev_lethal) | (full.cell_cost != prev_cost))
        assert np.array_equal(old_lethal, prev_lethal[rows, cols]) and np.array_equal(old_cost, prev_cost[rows, cols])
        prev_lethal, prev_cost = full.lethal.copy(), full.cell_cost.copy()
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


def test_reachable_now_agrees_with_the_labels_without_relabelling():
    rng = np.random.default_rng(4)
    for trial in range(6):
        data = (rng.random((80, 90)) < rng.uniform(0.02, 0.12)).astype(np.int8) * 100
        data[40, :] = 100 * (trial % 2)  # sometimes a wall across
        cm = build_costmap(data, RES, 0.0, 0.0, CostmapOptions(robot_radius_m=0.05, lethal_margin_m=0.0))
        free = np.argwhere(~cm.lethal)
        for _ in range(30):
            a, b = (tuple(int(v) for v in free[rng.integers(len(free))]) for _ in range(2))
            truth = cm.reachable(a, b)
            cm._labels = None  # as after a change
            for budget in (10, 100_000):
                got = cm.reachable_now(a, b, budget_px=budget)
                assert got is None or got == truth
                if budget > cm.lethal.size:
                    assert got == truth
            assert cm._labels is None  # answered without relabelling
            assert not cm._flood[0].any()  # scratch left clean


def test_planner_keeps_an_exact_search_when_obstacles_move():
    """Obstacles that move (old pixels cheaper, new ones dearer): the search is relaxed and
    repaired, not restarted, and every replan costs what a fresh planner finds."""
    rng = np.random.default_rng(2)
    data = np.zeros((200, 240), np.int8)
    data[40:60, 50:70] = 100
    cp = CostmapPlanner(CostmapPlannerOptions(map_margin_m=0.0, fine_resolution_m=0.0))
    cp.set_map(data, RES, 0.0, 0.0)
    robot = np.array([1.0, 2.5])
    cp.plan(tuple(robot), (5.5, 2.6))
    builds = cp.full_builds
    for step in range(6):
        moved = data.copy()
        r, c = rng.integers(20, 80), rng.integers(60, 100)
        moved[r:r + 6, c:c + 6] = 100
        robot = robot + (0.1, 0.0)
        cp.set_map(moved, RES, 0.0, 0.0)
        try:
            got = cp.plan(tuple(robot), (5.5, 2.6)).cost
        except NoPath:
            got = None
        fresh = CostmapPlanner(CostmapPlannerOptions(map_margin_m=0.0, fine_resolution_m=0.0))
        fresh.set_map(moved, RES, 0.0, 0.0)
        try:
            want = fresh.plan(tuple(robot), (5.5, 2.6)).cost
        except NoPath:
            want = None
        assert (got is None) == (want is None)
        if got is not None:
            assert got == pytest.approx(want, abs=1e-9)
    assert cp.full_builds == builds and cp.relaxed >= 3
