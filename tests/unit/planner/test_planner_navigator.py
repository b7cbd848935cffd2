"""Navigator state machine on a small map with the real simulator core (true map, no SLAM)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.costmap import CostmapOptions
from services.planner.costmap_planner import CostmapPlannerOptions
from services.planner.follower import FollowerOptions
from services.planner.navigator import Navigator, NavigatorOptions
from services.maps.map_io import MapImage
from services.sim.world import SimOptions, World

RES = 0.05


def room(with_box: bool = False) -> MapImage:
    """6 x 4 m room, outer walls, an inner wall at x = 3 m with a 1.2 m door at the top."""
    occ = np.zeros((80, 120), dtype=bool)
    occ[:4, :] = occ[-4:, :] = True
    occ[:, :4] = occ[:, -4:] = True
    occ[:50, 58:62] = True  # wall x 2.9..3.1, y 0..2.5; door y 2.5..3.8
    if with_box:
        occ[20:40, 90:110] = True  # a box at (4.5..5.5, 1.0..2.0)
    return MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=RES, name="room")


def run(nav: Navigator, world: World, t_max: float = 80.0, *, map_for_nav: MapImage | None = None,
        scans: bool = True, move: bool = True):
    m = (map_for_nav or world.map).to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    t, dt = 0.0, 1 / 15
    cmds = []
    step = 0
    while t < t_max:
        step += 1
        if scans and step % 2 == 1:  # ~7 Hz, like the lidar
            a, r, _ = world.scan()
            ok = r > 0
            nav.set_scan(a[ok], r[ok], t)
        nav.set_pose(*world.pose, t)
        out = nav.update(t)
        cmds.append(out.cmd)
        if nav.state != "navigating" and out.cmd is None:
            break
        if out.cmd is not None and move:
            world.command(*out.cmd, t)
        world.step(dt)
        t += dt
    return t, cmds


@pytest.mark.parametrize("kinematics", ["omni", "diff"])
def test_reaches_goal_through_the_door_without_collision(kinematics):
    world = World(room(), (1.0, 1.0, 0.0), SimOptions(kinematics=kinematics))
    nav = Navigator(NavigatorOptions(follower=FollowerOptions(kinematics=kinematics)))
    nav.set_goal(5.0, 1.0, 0.0)
    run(nav, world)
    assert nav.state == "reached", nav.message
    assert world.collisions == 0
    assert math.hypot(world.pose[0] - 5.0, world.pose[1] - 1.0) <= 0.1
    assert nav.replans > 10  # replanned every step
    assert nav.plan is not None and nav.plan.heuristic == "octile"


def test_reached_latches_without_oscillation():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(2.0, 1.0, 0.0)
    _, cmds = run(nav, world, t_max=40.0)
    assert nav.state == "reached"
    # after reaching: a few zero commands, then nothing; no further motion
    tail = [c for c in cmds if c is not None][-3:]
    assert all(c == (0.0, 0.0, 0.0) for c in tail)
    for k in range(20):
        nav.set_pose(*world.pose, 100.0 + k)
        assert nav.update(100.0 + k).cmd is None
    assert nav.state == "reached"


def test_goal_inside_obstacle_and_outside_the_map_give_no_path():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(3.0, 1.0, 0.0)  # inside the inner wall
    run(nav, world, t_max=2.0)
    assert nav.state == "no_path" and "inside an obstacle" in nav.message
    nav.set_goal(100.0, 50.0, 0.0)
    run(nav, world, t_max=2.0)
    assert nav.state == "no_path" and "outside the map" in nav.message


def test_unreachable_goal_gives_no_path_and_stops():
    occ = room().occupied.copy()
    occ[:, 58:62] = True  # close the door: the right half is unreachable
    world = World(MapImage(occ, np.zeros_like(occ), RES), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(5.0, 1.0, 0.0)
    _, cmds = run(nav, world, t_max=3.0)
    assert nav.state == "no_path" and "path not found" in nav.message
    assert [c for c in cmds if c is not None][-1] == (0.0, 0.0, 0.0)


def test_teleop_override_cancels():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(5.0, 1.0, 0.0)
    run(nav, world, t_max=1.0)
    assert nav.state == "navigating"
    assert nav.teleop_override(1.0)
    assert nav.state == "canceled" and nav.message == "manual override"
    assert nav.update(1.1).cmd is None  # yields to teleop: no planner stop Twist fights its commands
    assert not nav.teleop_override(1.2)  # nothing left to cancel


def test_cancel_by_request_sends_stop_twists():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(5.0, 1.0, 0.0)
    run(nav, world, t_max=1.0)
    assert nav.cancel(1.0)
    assert nav.state == "canceled"
    assert nav.update(1.1).cmd == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("pose, res", [((1e5, 1e5, 0.0), RES), ((1.0, 1.0, 0.0), 1e-7)])
def test_pose_far_outside_or_absurd_resolution_gives_no_path_not_memory_error(pose, res):
    nav = Navigator()
    nav.set_map(np.zeros((80, 120), np.int8), res, 0.0, 0.0, 0.0)
    nav.set_goal(2.0, 2.0, 0.0)
    cmds = []
    for i in range(1, 6):
        nav.set_pose(*pose, 0.1 * i)  # fresh poses: the refusal is about the area, not a stale pose
        cmds.append(nav.update(0.1 * i).cmd)
    assert nav.state == "no_path" and "too large" in nav.message, nav.message
    assert all(c == (0.0, 0.0, 0.0) for c in cmds)


@pytest.mark.parametrize("planner", ["cells", "costmap"])
def test_start_cell_blocked_plans_from_nearest_free_cell(planner):
    # 0.22 m from the inner wall: its cell is not traversable (cells), its pixel lethal (costmap,
    # with a lethal margin of 0.06 m: lethal below 0.26 m)
    world = World(room(), (2.68, 1.0, 0.0))
    costmap = CostmapPlannerOptions(costmap=CostmapOptions(lethal_margin_m=0.06))
    nav = Navigator(NavigatorOptions(planner=planner, costmap=costmap))
    nav.set_goal(1.0, 1.0, 0.0)
    m = world.map.to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_pose(*world.pose, 0.0)
    out = nav.update(0.0)
    assert out.plan is not None and out.plan.start_moved
    run(nav, world)
    assert nav.state == "reached" and world.collisions == 0


def test_obstacle_in_the_scan_stops_at_once_and_replans_around_it():
    # the navigator's map has no box; the world (and so the scan) does
    world = World(room(with_box=True), (3.6, 1.5, 0.0))
    nav = Navigator()
    nav.set_goal(5.3, 2.7, 0.0)
    nav_map = room()
    m = nav_map.to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    a, r, _ = world.scan()
    nav.set_scan(a[r > 0], r[r > 0], 0.0)
    nav.set_pose(*world.pose, 0.0)
    first = nav.update(0.0)
    assert first.cmd is not None and first.cmd != (0.0, 0.0, 0.0)  # box 0.9 m away: not yet
    world2 = World(room(with_box=True), (4.05, 1.5, 0.0))
    a, r, _ = world2.scan()
    nav.set_scan(a[r > 0], r[r > 0], 0.1)
    nav.set_pose(*world2.pose, 0.1)
    out = nav.update(0.1)
    assert out.cmd == (0.0, 0.0, 0.0) and nav.obstacle_stops == 1
    assert "obstacle" in nav.message
    # and the closed loop gets around the box it never had in its map
    nav.set_goal(5.3, 2.7, 0.2)
    run(nav, world2, map_for_nav=nav_map)
    assert nav.state == "reached", nav.message
    assert world2.collisions == 0


def test_stuck_robot_recovers_then_reports_blocked():
    world = World(room(), (1.0, 1.0, 0.0))
    opts = NavigatorOptions(blocked_timeout_s=1.0, max_recoveries=1, backoff_s=0.3, recovery_rotate_s=0.3)
    nav = Navigator(opts)
    nav.set_goal(5.0, 1.0, 0.0)
    messages = []
    m = world.map.to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    t = 0.0
    while t < 10 and nav.state == "navigating":
        nav.set_pose(*world.pose, t)  # the robot never moves (wheels off the ground)
        out = nav.update(t)
        if out.status_changed:
            messages.append(nav.message)
        t += 0.1
    assert nav.state == "blocked"
    assert any(msg.startswith("recovering") for msg in messages)
    assert nav.recoveries == 1


def test_bad_goal_and_options():
    nav = Navigator()
    version = nav.status_version
    nav.set_goal(float("nan"), 0.0, 0.0)  # refused with a status, not an exception
    assert nav.state == "no_path" and "goal refused" in nav.message and "finite" in nav.message
    assert nav.status_version > version and nav.goal is None
    assert nav.update(0.0).cmd == (0.0, 0.0, 0.0)  # it stops
    nav.set_goal(1e308, 1.0, 0.0, theta=float("inf"))
    assert nav.state == "no_path" and "finite" in nav.message
    with pytest.raises(ValueError):
        NavigatorOptions(heuristic="dijkstra")
    with pytest.raises(ValueError):
        NavigatorOptions(planner="rrt")
    fresh = Navigator()
    assert fresh.update(0.0).cmd is None and fresh.state == "idle"


def test_absurd_goal_far_outside_the_map_is_refused_every_step_publishes():
    nav = Navigator()
    m = room().to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_pose(1.0, 1.0, 0.0, 0.0)
    nav.set_goal(1e308, 1.0, 0.0)  # finite, absurd: once raised OverflowError in every step
    out = nav.update(0.0)
    assert out.cmd == (0.0, 0.0, 0.0) and out.status_changed
    assert nav.state == "no_path" and "goal refused" in nav.message and "outside the map" in nav.message
    # 20 m beyond the mapped area is not absurd: planned through unknown space (a door in the
    # right outer wall, y 1.5..2.5 m, leads out of the mapped room)
    occ = room().occupied.copy()
    occ[30:50, -4:] = False
    m = MapImage(occ, np.zeros_like(occ), RES).to_occupancy_grid()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.1)
    nav.set_goal(26.0, 2.0, 0.1)
    nav.set_pose(1.0, 1.0, 0.0, 0.1)
    out = nav.update(0.1)
    assert nav.state == "navigating", nav.message
    assert out.plan is not None and out.plan.points[-1][0] == pytest.approx(26.0)


def test_stale_pose_stops_the_robot_until_a_new_one_arrives():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(5.0, 1.0, 0.0)
    t, _ = run(nav, world, t_max=1.0)
    assert nav.state == "navigating"
    moving = nav.update(t)
    assert moving.cmd is not None and moving.cmd != (0.0, 0.0, 0.0)
    # SLAM went away: no pose for longer than pose_timeout_s
    later = t + nav.options.pose_timeout_s + 0.1
    assert nav.update(later).cmd == (0.0, 0.0, 0.0)
    assert nav.state == "navigating" and "waiting for pose" in nav.message
    assert nav.update(later + 5.0).cmd == (0.0, 0.0, 0.0)  # still stopped, not "blocked"
    assert nav.state == "navigating"
    nav.set_pose(*world.pose, later + 5.1)  # it is back
    out = nav.update(later + 5.1)
    assert out.cmd is not None and out.cmd != (0.0, 0.0, 0.0) and "waiting" not in nav.message


def test_slam_lost_stops_the_robot_and_it_resumes_when_tracking_again():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator()
    nav.set_goal(5.0, 1.0, 0.0)
    t, _ = run(nav, world, t_max=1.0)
    nav.set_pose(*world.pose, t)
    assert nav.update(t).cmd != (0.0, 0.0, 0.0)
    nav.set_slam_state("lost", t)
    for k in range(20):  # poses keep coming (dead reckoning), but SLAM says lost: stay stopped
        nav.set_pose(*world.pose, t + 0.1 * k)
        out = nav.update(t + 0.1 * k)
        assert out.cmd == (0.0, 0.0, 0.0)
        assert nav.state == "navigating" and "SLAM lost" in nav.message
    nav.set_slam_state("tracking", t + 2.0)
    nav.set_pose(*world.pose, t + 2.0)
    out = nav.update(t + 2.0)
    assert out.cmd is not None and out.cmd != (0.0, 0.0, 0.0) and "SLAM" not in nav.message
    now = t + 2.0
    while nav.state == "navigating" and now < t + 80.0:  # the clock goes on from here
        nav.set_pose(*world.pose, now)
        out = nav.update(now)
        if out.cmd is not None:
            world.command(*out.cmd, now)
        world.step(1 / 15)
        now += 1 / 15
    assert nav.state == "reached" and world.collisions == 0


def test_pose_deadline_is_the_stale_time_while_navigating():
    nav = Navigator()
    assert nav.pose_deadline() == math.inf  # idle
    nav.set_goal(2.0, 1.0, 0.0)
    nav.set_pose(1.0, 1.0, 0.0, 10.0)
    assert nav.pose_deadline() == pytest.approx(10.0 + nav.options.pose_timeout_s)
    assert nav.options.pose_timeout_s <= 0.3


@pytest.mark.parametrize("kinematics", ["omni", "diff"])
def test_goal_with_a_heading_turns_in_place_at_the_end(kinematics):
    world = World(room(), (1.0, 1.0, 0.0), SimOptions(kinematics=kinematics))
    nav = Navigator(NavigatorOptions(follower=FollowerOptions(kinematics=kinematics)))
    nav.set_goal(5.0, 2.0, 0.0, theta=-math.pi / 2)
    run(nav, world)
    assert nav.state == "reached", nav.message
    x, y, th = world.pose
    assert math.hypot(x - 5.0, y - 2.0) <= 0.12 and world.collisions == 0
    assert abs(math.atan2(math.sin(th + math.pi / 2), math.cos(th + math.pi / 2))) <= nav.options.yaw_tolerance_rad + 0.05
    assert "heading" in nav.message


def test_cells_planner_still_reaches_the_goal():
    world = World(room(), (1.0, 1.0, 0.0))
    nav = Navigator(NavigatorOptions(planner="cells"))
    nav.set_goal(5.0, 1.0, 0.0)
    run(nav, world)
    assert nav.state == "reached" and world.collisions == 0
    assert nav.decomposition is not None and nav.decomposition.cell_m == pytest.approx(0.2)


def _room_with_a_door_out():
    occ = room().occupied.copy()
    occ[30:50, -4:] = False  # a door in the right outer wall, y 1.5..2.5 m, out of the mapped room
    return MapImage(occ, np.zeros_like(occ), RES).to_occupancy_grid()


@pytest.mark.parametrize("grows", [False, True])
def test_goal_outside_the_map_ends_in_no_path_unless_the_map_grows_towards_it(grows):
    """Issue 14.7: a goal outside the map's extent is planned through unknown space; if the robot
    drives outside_patience_m while the map does not grow towards it and every plan goes round the
    mapped area outside it, it lies behind walls. Here the goal is behind the left wall; the only way
    out of the room is a door in the right wall."""
    nav = Navigator(NavigatorOptions(outside_patience_m=4.0))
    m = _room_with_a_door_out()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_pose(1.0, 1.0, 0.0, 0.0)
    nav.set_goal(-3.0, 2.0, 0.0)
    t, driven, ended_at = 0.0, 0.0, None
    for k in range(1, 120):  # the robot drives 0.1 m per step, back and forth inside the room
        t = 0.1 * k
        x = 1.0 + abs((k % 30) - 15) * 0.1
        driven += 0.1
        if grows and k % 4 == 0:  # SLAM's map extent grows towards the goal, 0.2 m per 0.4 m driven
            pad = np.full((m.data.shape[0], k), -1, np.int8)
            nav.set_map(np.concatenate([pad, m.data], axis=1), m.resolution, m.origin_x - k * m.resolution,
                        m.origin_y, t)
        nav.set_pose(x, 1.0, 0.0, t)
        out = nav.update(t)
        if nav.state != "navigating":
            ended_at = driven
            break
    if grows:
        assert nav.state == "navigating", nav.message
    else:
        assert nav.state == "no_path" and "outside the mapped area" in nav.message and "behind walls" in nav.message
        assert 4.0 <= ended_at <= 4.5
    # 0 switches the check off
    off = Navigator(NavigatorOptions(outside_patience_m=0.0))
    off.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    off.set_pose(1.0, 1.0, 0.0, 0.0)
    off.set_goal(-3.0, 2.0, 0.0)
    for k in range(1, 80):
        off.set_pose(1.0 + abs((k % 30) - 15) * 0.1, 1.0, 0.0, 0.1 * k)
        off.update(0.1 * k)
    assert off.state == "navigating", off.message


@pytest.mark.parametrize("steady_m", [3.0, 100.0])
def test_goal_outside_the_map_is_not_given_up_while_the_robot_drives_down_a_route_that_holds(steady_m):
    """Random floor plan 2, goal (17.32, 1.53): the only way to the goal runs far outside the map (it
    looks like a route round the building) and the map does not grow towards the goal while the
    robot drives back from a dead end. The trip (driven + planned) then holds, unlike the growing
    trips round a building to a goal behind its outer walls (test above), so the count restarts
    every outside_steady_m of driving. Here the robot follows its plan out of the room's far door
    for 8 m with the map unchanged: with the count never restarting (100 m) it is given up after
    outside_patience_m (4 m), as the old rule did."""
    from services.planner.follower import point_at, project_on_path

    nav = Navigator(NavigatorOptions(outside_patience_m=4.0, outside_steady_m=steady_m))
    m = _room_with_a_door_out()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    x, y = 1.0, 1.0
    nav.set_pose(x, y, 0.0, 0.0)
    nav.set_goal(-3.0, 2.0, 0.0)
    nav.update(0.0)
    detours = 0
    for k in range(1, 81):  # 0.1 m per step along the current plan: 8 m
        s, cum = project_on_path(nav.plan.points, x, y)
        x, y = point_at(nav.plan.points, cum, s + 0.1)
        nav.set_pose(x, y, 0.0, 0.1 * k)
        detours += nav._detour_outside(nav._outside_distance(-3.0, 2.0))
        nav.update(0.1 * k)
        if nav.state != "navigating":
            break
    assert detours >= 40  # the plan went round the map outside it for 4 m of the drive (the patience)
    if steady_m < 100:
        assert nav.state == "navigating", nav.message
        assert x > 6.0  # out of the far door
    else:
        assert nav.state == "no_path" and "behind walls" in nav.message, nav.message
        assert 4.0 <= k * 0.1 <= 4.6


def test_goal_outside_the_map_reached_across_its_edge_is_not_given_up():
    """A goal outside the map straight beyond an opening (an unseen room next door): the plan leaves
    the map towards it, so driving without map growth is no reason to give up."""
    nav = Navigator(NavigatorOptions(outside_patience_m=4.0))
    m = _room_with_a_door_out()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_pose(1.0, 1.0, 0.0, 0.0)
    nav.set_goal(12.0, 2.0, 0.0)
    for k in range(1, 120):
        nav.set_pose(1.0 + abs((k % 30) - 15) * 0.1, 1.0, 0.0, 0.1 * k)
        nav.update(0.1 * k)
    assert nav.state == "navigating", nav.message


def _tall_room_with_a_far_door():
    """4 x 10 m mapped room; its only way out is a 0.8 m door at the bottom of the right wall
    (y 0.5..1.3 m). The map ends at the room's walls: what lies beyond is unseen."""
    occ = np.zeros((200, 80), dtype=bool)
    occ[:4, :] = occ[-4:, :] = True
    occ[:, :4] = occ[:, -4:] = True
    occ[10:26, -4:] = False  # the door
    return MapImage(occ, np.zeros_like(occ), RES).to_occupancy_grid()


@pytest.mark.parametrize("ratio", [1.0, 2.0])
def test_goal_in_an_unseen_room_behind_a_far_door_is_not_given_up(ratio):
    """Random floor plan 0, goal 3: the goal lies beyond the map's edge in an unseen room whose door
    is far along that edge, so the robot drives back through mapped space (the map does not grow)
    and the plan runs outside the map along the edge, across it and then along it (~7.6 m here, the
    goal 3 m out). With outside_detour_ratio 1 that counted as going round the map and the goal was
    given up after outside_patience_m of driving; at the default 2 it is pursued. A goal behind
    closed walls is still given up (test above: its plans run round the map)."""
    nav = Navigator(NavigatorOptions(outside_patience_m=4.0, outside_detour_ratio=ratio))
    m = _tall_room_with_a_far_door()
    nav.set_map(m.data, m.resolution, m.origin_x, m.origin_y, 0.0)
    nav.set_pose(2.0, 8.0, 0.0, 0.0)
    nav.set_goal(7.0, 8.0, 0.0)
    for k in range(1, 120):  # 0.1 m per step, back and forth in the room's top half: 11.9 m, no map growth
        nav.set_pose(2.0, 8.0 - abs((k % 30) - 15) * 0.1, 0.0, 0.1 * k)
        nav.update(0.1 * k)
        if nav.state != "navigating":
            break
    assert nav.plan is not None or nav.state != "navigating"
    if ratio == 1.0:
        assert nav.state == "no_path" and "behind walls" in nav.message, nav.message
    else:
        assert nav.state == "navigating", nav.message
        p = np.asarray(nav.plan.points)
        assert p[:, 1].min() < 1.5 and p[:, 0].max() > 6.5  # the plan leaves by the door, then to the goal
