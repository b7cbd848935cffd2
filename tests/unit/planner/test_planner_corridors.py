"""Corridors 1.25x the robot's diameter, at random angles and sub-pixel offsets, passed every time.

Closed loop with the real simulator core (exact disc-against-pixel-squares collisions, true
map + true pose, scans for the obstacle stop), omni and diff. The maps are 2.5 cm/px, plus two
at 5 cm/px where corridors drawn 1.25x wide rasterise to ~0.434 m of free width and no line
through 5 cm pixel centres keeps the lethal clearance (the costmap splits pixels for them);
the bench runs the whole 5 cm sweep.
"""

from __future__ import annotations

import pytest

from services.planner.follower import FollowerOptions
from services.planner.navigator import Navigator, NavigatorOptions
from services.planner.scenarios import random_corridors, sim_passable
from services.sim.world import SimOptions, World

DIAMETER_M = 0.4


def drive(scenario, kinematics: str, t_max_s: float = 60.0):
    world = World(scenario.map, scenario.start, SimOptions(kinematics=kinematics))
    nav = Navigator(NavigatorOptions(follower=FollowerOptions(kinematics=kinematics), map_margin_m=0.0))
    m = scenario.map.to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_goal(*scenario.goal, 0.0)
    t, dt, step = 0.0, 1 / 15, 0
    while t < t_max_s and nav.state == "navigating":
        step += 1
        if step % 2 == 1:
            a, r, _ = world.scan()
            nav.set_scan(a[r > 0], r[r > 0], t)
        nav.set_pose(*world.pose, t)
        out = nav.update(t)
        if out.cmd is not None:
            world.command(*out.cmd, t)
        world.step(dt)
        t += dt
    return nav, world


@pytest.mark.parametrize("kinematics", ["omni", "diff"])
def test_corridor_1_25x_diameter_at_random_angles_and_offsets_is_passed_every_time(kinematics):
    scenarios = random_corridors(DIAMETER_M, 1.25, 6, seed=12 if kinematics == "omni" else 13, resolution_m=0.025)
    for sc in scenarios:
        assert sim_passable(sc, DIAMETER_M / 2)
        nav, world = drive(sc, kinematics)
        assert nav.state == "reached", (sc.start, nav.message)
        assert world.collisions == 0, sc.start
        x, y, _ = world.pose
        assert (x - sc.goal[0]) ** 2 + (y - sc.goal[1]) ** 2 <= 0.15 ** 2


def test_corridor_narrower_than_the_robot_is_refused_not_tried():
    sc = random_corridors(DIAMETER_M, 0.9, 1, seed=3, resolution_m=0.025)[0]
    nav, world = drive(sc, "omni", t_max_s=5.0)
    assert nav.state == "no_path" and "no free route" in nav.message
    assert world.collisions == 0


def test_corridor_1_25x_at_5_cm_where_pixel_centres_miss_the_middle_is_passed():
    """At 5 cm/px these corridors (drawn 1.25x wide) rasterise to ~0.434 m of free width; the
    best line through 5 cm (or 2.5 cm) pixel centres keeps less than radius + margin, so the
    costmap splits the map's pixels (1.7 cm) and passes them, without touching a wall."""
    scenarios = random_corridors(DIAMETER_M, 1.25, 10, seed=1, resolution_m=0.05)
    for sc in (scenarios[2], scenarios[4]):
        assert sim_passable(sc, DIAMETER_M / 2)
        nav, world = drive(sc, "omni")
        assert nav.state == "reached", (sc.start, nav.message)
        assert world.collisions == 0, sc.start
