"""Pilot tests on a real router with `lasernav sim`: teleop, click-goal, late join."""

from __future__ import annotations

import math
import time

import numpy as np

from schemas import Goal, OccupancyGrid, Pose, Truth, Twist, keys
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for
from tests.integration.tui_support import hold_key, run, until
from tui.app import TuiOptions, make_app
from tui.render import ViewTransform
from tui.teleop import TeleopOptions


def _start_sim(services, client, *extra):
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    services.start("sim", "--map", "generic", *extra)
    services.start("safety")  # the TUI drives through it (cmd_vel/teleop -> cmd_vel)
    wait_for(lambda: truths.items, 30.0, what="first sim/truth")
    wait_for(lambda: "safety" in client.bus.alive_services(timeout_s=0.5), 30.0, what="safety alive")
    return truths


def test_up_drives_forward_space_stops_and_release_stops(router, services, client):
    truths = _start_sim(services, client)
    twists = Collector(Twist)
    client.bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, twists)  # the TUI's own commands
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus, TuiOptions(teleop=TeleopOptions(kinematics="omni")))
        async with app.run_test(size=(120, 40)) as pilot:
            x0, y0, th0 = truths.last.x, truths.last.y, truths.last.theta
            await hold_key(app, "up", 0.7)  # hold "up": the terminal's key-repeat
            moving = await until(pilot, lambda: [t for t in twists.items if t.vx > 0], 5.0, "forward Twists")
            assert all(t.source == "teleop" and t.vy == 0 and t.wz == 0 for t in moving)
            assert moving[0].vx == app.teleop.linear_mps

            def moved():
                t = truths.last
                return (t.x - x0) * math.cos(th0) + (t.y - y0) * math.sin(th0) > 0.05
            await until(pilot, moved, 10.0, "truth to move forward")
            moving = [t for t in twists.items if t.vx > 0]  # all of the hold now
            assert all(t.source == "teleop" and t.vy == 0 and t.wz == 0 for t in moving)

            n_before = len(twists.items)
            await pilot.press("space")
            stop = await until(pilot, lambda: [t for t in twists.items[n_before:] if t.vx == t.vy == t.wz == 0],
                               5.0, "a stop Twist")
            assert stop[0].source == "teleop"
            await until(pilot, lambda: abs(truths.last.vx) < 1e-6, 5.0, "robot at rest")
            after = len(twists.items)
            await pilot.pause(0.4)  # nothing more is sent while idle
            assert len(twists.items) == after

            # release: presses stop, the window runs out, one final stop goes out
            n_drive = len(twists.items)
            await hold_key(app, "up", 0.2)

            def stopped_after_drive():
                new = twists.items[n_drive:]
                return len(new) >= 2 and new[0].vx > 0 and new[-1].vx == 0
            await until(pilot, stopped_after_drive, 5.0, "stop after release")
            final = len(twists.items)
            await pilot.pause(0.4)  # an observation window: nothing more may be sent after the stop
            assert len(twists.items) == final
            assert [t.vx == 0 for t in twists.items[n_drive:]].count(True) == 1

    try:
        run(scenario())
    finally:
        tui_bus.close()
    # the burst of 20 presses over ~0.7 s must not flood the bus (rate capped at 15 Hz + edges)
    stamps = [t.stamp for t in twists.items if t.vx > 0]
    span = max(stamps) - min(stamps)
    assert len(stamps) <= 20 * max(span, 0.05) + 3


def test_click_publishes_goal_at_map_coordinates(router, services, client):
    truths = _start_sim(services, client)
    goals = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, goals)
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            mv = app.map_view
            await until(pilot, lambda: mv.size.width > 0, 5.0, "map view laid out")
            w, h = mv.size.width, mv.size.height
            mv.set_view(ViewTransform(5.0, 4.0, 0.1, w, h))
            col, row = 20, 10
            await pilot.click("#map", offset=(col, row))
            got = (await until(pilot, lambda: goals.items, 5.0, "the clicked goal"))[0]
            # character centre: x = cx + (col + 0.5 - W/2) * m, y = cy - (2*row + 1 - H) * m
            assert math.isclose(got.x, 5.0 + (col + 0.5 - w / 2) * 0.1, abs_tol=1e-6)
            assert math.isclose(got.y, 4.0 - (2 * row + 1 - h) * 0.1, abs_tol=1e-6)
            assert mv.goal_xy == (got.x, got.y)
            # with follow on, the robot is at the view centre: clicking there targets the robot
            mv.set_view(ViewTransform(0.0, 0.0, 0.05, w, h))
            await pilot.press("f")
            assert mv.follow
            goals.clear()
            await pilot.click("#map", offset=(w // 2, h // 2))
            got = (await until(pilot, lambda: goals.items, 5.0, "the goal at the robot"))[0]
            t = truths.last
            assert abs(got.x - t.x) <= 0.05 + 0.02 and abs(got.y - t.y) <= 0.1 + 0.02

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_late_joiner_gets_map_pose_true_map_and_kinematics(router, services, client):
    _start_sim(services, client, "--kinematics", "diff")
    twists = Collector(Twist)
    client.bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, twists)  # the TUI's own commands
    # a SLAM-like publisher that published once, before the TUI existed (latched get only)
    data = np.full((80, 120), -1, dtype=np.int8)
    data[10:70, 10:110] = 0
    data[10, 10:110] = 100
    grid = OccupancyGrid(stamp=1.0, seq=5, resolution=0.05, width=120, height=80, origin_x=-1.0, origin_y=-2.0,
                         data=data)
    client.bus.latched(keys.MAP).put(grid)
    client.bus.latched(keys.POSE).put(Pose(stamp=1.0, seq=3, x=1.25, y=0.5, theta=0.7, score=0.9, update_ms=4.0))
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            mv = app.map_view
            await until(pilot, lambda: mv.map_layer is not None and mv.pose is not None, 10.0, "map and pose")
            assert mv.map_layer.width == 120 and mv.map_layer.origin_y == -2.0
            assert mv.pose == (1.25, 0.5, 0.7)
            await until(pilot, lambda: mv.true_layer is not None, 10.0, "the simulator's true map")
            await until(pilot, lambda: app.ui.kinematics == "diff", 5.0, "the simulator's kinematics")
            await hold_key(app, "left", 0.1)  # a differential base turns on left/right
            got = (await until(pilot, lambda: [t for t in twists.items if t.wz != 0], 5.0, "a turning Twist"))[0]
            assert got.wz > 0 and got.vy == 0 and got.vx == 0
            await until(pilot, lambda: "sim" in app.ui.alive, 5.0, "sim alive")

            def panel_shows_pose_and_sim():  # the panel refreshes at 4 Hz: wait for it, do not sleep
                text = str(app.query_one("#panel-state").render())
                return "1.25" in text and "sim" in text
            await until(pilot, panel_shows_pose_and_sim, 5.0, "pose and sim in the side panel")

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_service_going_away_shows_and_comes_back(router, services, client):
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    sim = services.start("sim", "--map", "generic")
    wait_for(lambda: truths.items, 30.0, what="sim truth")
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(80, 24)) as pilot:
            await until(pilot, lambda: "sim" in app.ui.alive, 10.0, "sim alive")
            assert sim.stop() == 0
            await until(pilot, lambda: "sim" in app.ui.gone and "sim" not in app.ui.alive, 10.0, "sim gone")
            assert any("sim went away" in n[1] for n in app.notification_log)
            await until(pilot, lambda: "✗sim" in str(app.query_one("#panel-state").render()), 5.0,
                        "sim shown as gone in the side panel")
            truths.clear()
            services.start("sim", "--map", "generic")
            await until(pilot, lambda: "sim" in app.ui.alive, 30.0, "sim back")
            assert any("sim is back" in n[1] for n in app.notification_log)
            # age_s() is None until the TUI has received a first truth (it may not have before the stop)
            await until(pilot, lambda: (age := app.bridge.stats[keys.SIM_TRUTH].age_s(time.monotonic())) is not None
                        and age < 1.0, 10.0, "fresh truth after the restart")

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_goal_sent_while_driving_is_not_cancelled_by_the_release_stop(router, services, client):
    """Press up, then click a goal at once: the TUI stops teleop BEFORE the goal, so no teleop
    Twist follows the goal (the planner would take one as a manual override and cancel it)."""
    _start_sim(services, client)
    events: list[tuple[str, object]] = []
    client.bus.subscribe(keys.GOAL, Goal, lambda g: events.append(("goal", g)))
    client.bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, lambda t: events.append(("twist", t)))
    tui_bus = open_client_bus(router, name="tui")

    # a long first-press window, so the click surely lands while the robot is still driving
    # (the pilot waits for idle after each key, which can take a second with the sim streaming)
    options = TuiOptions(teleop=TeleopOptions(first_hold_s=3.0))

    async def scenario():
        app = make_app(tui_bus, options)
        async with app.run_test(size=(120, 40)) as pilot:
            mv = app.map_view
            await until(pilot, lambda: mv.size.width > 0, 5.0, "map view laid out")
            await pilot.press("up")
            await until(pilot, lambda: any(k == "twist" and t.vx > 0 for k, t in events), 5.0, "teleop Twist")
            await pilot.click("#map", offset=(20, 10))
            await until(pilot, lambda: any(k == "goal" for k, _ in events), 5.0, "goal on the bus")
            assert app.teleop.active(time.monotonic()) is False  # the goal ended the hand drive
            # observation window (not synchronisation): no teleop Twist may follow the goal
            await pilot.pause(0.8)
        # order by the senders' stamps: callbacks of different keys may run on different threads
        goal = next(g for k, g in events if k == "goal")
        teleop = sorted((t for k, t in events if k == "twist" and t.source == "teleop"), key=lambda t: t.stamp)
        assert [t for t in teleop if t.stamp >= goal.stamp] == [], (goal, teleop[-3:])
        assert teleop[-1].vx == 0.0  # the stop came first, stamped before the goal

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_two_publishers_on_scan_are_flagged_in_the_side_panel(router, services, client):
    """A second simulator on the same namespace (another user's stack joining) is shown, not silent."""
    _start_sim(services, client)
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: app.bridge.stats[keys.SCAN].count > 0, 20.0, "scans")
            await pilot.pause(0.5)
            assert "scan" not in app.bridge.publishers.shared_keys(time.monotonic())
            services.start("sim", "--map", "maze")
            await until(pilot, lambda: "scan" in app.ui.shared_keys, 30.0, "two scan publishers flagged")
            await until(pilot, lambda: "PUBLISHERS" in str(app.query_one("#panel-state").render()), 5.0,
                        "warning in the side panel")

    try:
        run(scenario())
    finally:
        tui_bus.close()
