"""Random floor plans: deterministic per seed, every room reachable through doors wider than the
robot, free start, a reachable-space mask that matches the simulator's collision rule."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.maps.floorplan import clearance_m, random_floor_plan, reachable_free
from services.maps.map_io import bundled_map_info, bundled_map_path, load_map
from services.sim.world import SimOptions, World

SEEDS = range(8)


def _centre_component(plan, radius_m):
    clear = clearance_m(plan.map.occupied, plan.map.resolution) >= radius_m
    _n, labels = cv2.connectedComponents(clear.astype(np.uint8), connectivity=8)
    row, col = plan.map.world_to_pixel(*plan.start[:2])
    return labels == labels[int(row), int(col)]


def test_same_seed_same_plan_other_seed_other_plan():
    a, b, c = random_floor_plan(3), random_floor_plan(3), random_floor_plan(4)
    assert np.array_equal(a.map.occupied, b.map.occupied)
    assert a.start == b.start
    assert np.array_equal(a.free_reachable, b.free_reachable)
    assert not np.array_equal(a.map.occupied, c.map.occupied)


@pytest.mark.parametrize("seed", SEEDS)
def test_every_room_reachable_and_doors_in_range(seed):
    plan = random_floor_plan(seed)
    m = plan.map
    assert m.width == 400 and m.height == 300 and m.resolution == 0.05
    assert not m.unknown.any()
    assert len(plan.rooms) >= 2 and len(plan.doors) == len(plan.rooms) - 1  # a tree of rooms
    for _x, _y, width, _o in plan.doors:
        assert 0.7 - 1e-9 <= width <= 0.9 + 1e-9
        assert width > 2 * plan.robot_radius_m
    centres = _centre_component(plan, plan.robot_radius_m)
    res = m.resolution
    for x0, y0, x1, y1 in plan.rooms:
        room = centres[int(round(y0 / res)):int(round(y1 / res)), int(round(x0 / res)):int(round(x1 / res))]
        assert room.any(), f"seed {seed}: room {(x0, y0, x1, y1)} not reachable"
    # a robot centre can stand in every door (the door is what connects the rooms)
    for x, y, _w, _o in plan.doors:
        r, c = m.world_to_pixel(x, y)
        assert centres[int(r), int(c)], f"seed {seed}: door at ({x:.2f}, {y:.2f}) not passable"


@pytest.mark.parametrize("seed", SEEDS)
def test_start_is_free_for_the_simulator(seed):
    plan = random_floor_plan(seed)
    x, y, theta = plan.start
    assert all(math.isfinite(v) for v in plan.start)
    world = World(plan.map, plan.start, SimOptions(robot_radius_m=plan.robot_radius_m))  # raises if not free
    assert world.clearance_m(x, y) >= plan.robot_radius_m + 0.3 - 1e-9
    r, c = plan.map.world_to_pixel(x, y)
    assert plan.free_reachable[int(r), int(c)]


def test_free_reachable_is_free_connected_and_matches_the_helper():
    plan = random_floor_plan(5)
    mask = plan.free_reachable
    assert not (mask & plan.map.occupied).any()
    n, _labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    assert n == 2  # background + one piece
    assert np.array_equal(mask, reachable_free(plan.map, plan.start[:2], plan.robot_radius_m))
    # most of the free space is reachable (only nooks narrower than the robot are not)
    assert mask.sum() > 0.9 * plan.map.free.sum()


def test_larger_robot_reaches_less():
    plan = random_floor_plan(1)
    small = reachable_free(plan.map, plan.start[:2], 0.15)
    large = reachable_free(plan.map, plan.start[:2], 0.3)
    assert large.sum() < small.sum()
    assert not (large & ~small).any()


def test_without_furniture_and_other_sizes():
    plan = random_floor_plan(2, width_m=12.0, height_m=9.0, resolution_m=0.1, door_m=(0.8, 0.8), furniture=False)
    assert plan.map.width == 120 and plan.map.height == 90
    walls_only = plan.map.occupied.sum()
    with_furniture = random_floor_plan(2, width_m=12.0, height_m=9.0, resolution_m=0.1, door_m=(0.8, 0.8)).map
    assert with_furniture.occupied.sum() >= walls_only
    assert all(abs(w - 0.8) < 1e-9 for _x, _y, w, _o in plan.doors)


def test_reachable_free_on_a_bundled_map():
    m = load_map(bundled_map_path("maze"))
    info = bundled_map_info("maze")
    mask = reachable_free(m, info["start"][:2], 0.2)
    gr, gc = m.world_to_pixel(*info["goal"])
    assert mask[int(gr), int(gc)]
    assert not (mask & m.occupied).any()
    # a start inside a wall reaches nothing
    wall = np.argwhere(m.occupied)[0]
    x, y = m.pixel_to_world(wall[0], wall[1])
    assert not reachable_free(m, (x, y), 0.2).any()


@pytest.mark.parametrize("kwargs, match", [
    ({"door_m": (0.3, 0.35)}, "wider than the robot"),
    ({"door_m": (0.9, 0.7)}, "door_m"),
    ({"width_m": 2.0}, "smaller than one room"),
    ({"resolution_m": 0.0}, "resolution_m"),
])
def test_bad_arguments_say_what_is_wrong(kwargs, match):
    with pytest.raises(ValueError, match=match):
        random_floor_plan(0, **kwargs)
