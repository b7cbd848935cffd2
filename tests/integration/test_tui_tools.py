"""Pilot tests on a real router: nav-status notifications, the parameters screen,
saving the SLAM map, an 80x24 terminal, and garbage on every key."""

from __future__ import annotations

import json
import os

import msgpack
import numpy as np

from schemas import (CellGrid, DeviceStatus, Goal, NavStatus, OccupancyGrid, Path, Pose, SafetyStatus, Scan, Truth,
                     Twist, keys)
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for
from tests.integration.tui_support import hold_key, need_service, run, until
from tui.app import make_app
from tui.screens.params import ParamsScreen, apply_id, result_id, widget_id


def _sim(services, client):
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    services.start("sim", "--map", "generic")
    wait_for(lambda: truths.items, 30.0, what="first sim/truth")
    return truths


def test_no_path_status_shows_a_notification_saying_why(router, client):
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: "test" in app.ui.alive, 5.0, "liveliness of the test client")
            client.bus.publish(keys.NAV_STATUS, NavStatus(stamp=1.0, state="no_path", goal={"x": 9.0, "y": 9.0},
                                                          message="goal cell is occupied [wall]"))
            note = await until(pilot, lambda: [n for n in app.notification_log if "no path" in n[1]], 5.0,
                               "no_path notification")
            assert note[0][0] == "error" and "goal cell is occupied [wall]" in note[0][1]
            # the 1 Hz repeat of the same status does not notify again
            client.bus.publish(keys.NAV_STATUS, NavStatus(stamp=2.0, state="no_path", goal={"x": 9.0, "y": 9.0},
                                                          message="goal cell is occupied [wall]"))
            client.bus.publish(keys.NAV_STATUS, NavStatus(stamp=3.0, state="blocked", message="obstacle ahead"))
            await until(pilot, lambda: any("blocked" in n[1] for n in app.notification_log), 5.0, "blocked")
            assert len([n for n in app.notification_log if "no path" in n[1]]) == 1
            assert app.ui.nav.state == "blocked"

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_planner_no_path_for_a_goal_in_a_wall(router, services, client):
    need_service("planner")
    _sim(services, client)
    services.start("planner", "--map-key", "sim/map", "--pose-key", "sim/truth")
    status = Collector(NavStatus)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, status)
    wait_for(lambda: "planner" in client.bus.alive_services(0.5), 60.0, interval_s=0.2, what="planner alive")
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: app.map_view.true_layer is not None, 10.0, "true map")
            app.send_goal(Goal(-40.0, -40.0))  # far outside the map
            note = await until(pilot, lambda: [n for n in app.notification_log
                                               if n[0] in ("error", "warning") and "navigation" in n[1]],
                               20.0, "planner failure notification")
            assert app.ui.nav.state in ("no_path", "blocked")
            assert app.ui.nav.message and app.ui.nav.message in note[0][1]

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_parameters_screen_changes_planner_safety_distance(router, services, client):
    need_service("planner")
    # no simulator here: Pilot waits for an idle process after each key, and 30 Hz truth
    # would make every key cost a second (the no_path test above runs planner + sim)
    services.start("planner", "--map-key", "sim/map", "--pose-key", "sim/truth")
    wait_for(lambda: client.bus.get(keys.config_key("planner"), timeout_s=0.5), 60.0, interval_s=0.2,
             what="planner config queryable")
    tui_bus = open_client_bus(router, name="tui")
    field = widget_id("planner", "safety_distance_m")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: "planner" in app.ui.alive, 10.0, "planner alive")
            await pilot.press("p")
            assert isinstance(app.screen, ParamsScreen)
            screen = app.screen
            await until(pilot, lambda: screen.query(f"#{field}"), 10.0, "planner form")
            assert screen.query(f"#{widget_id('planner', 'heuristic')}")  # choices -> a Select
            # a value out of range: the planner refuses, the error shows inline next to the field
            screen.query_one(f"#{field}").value = "99"
            screen.apply("planner")
            await until(pilot, lambda: "safety_distance_m" in str(screen.query_one(f"#{field}-err").render()),
                        10.0, "inline error")
            assert "99" not in client.bus.get(keys.config_key("planner"))[0].decode()
            # a good value through the Apply button
            screen.query_one(f"#{field}").value = "0.3"
            screen.query_one(f"#{apply_id('planner')}").scroll_visible(animate=False)
            await pilot.pause()
            await pilot.click(f"#{apply_id('planner')}")
            await until(pilot, lambda: "applied" in str(screen.query_one(f"#{result_id('planner')}").render()),
                        10.0, "applied")
            # a field that does not parse never leaves the screen
            screen.query_one(f"#{field}").value = "abc"
            screen.apply("planner")
            assert "number" in str(screen.query_one(f"#{field}-err").render())
            await pilot.press("escape")
            assert not isinstance(app.screen, ParamsScreen)

    try:
        run(scenario())
    finally:
        tui_bus.close()
    values = json.loads(client.bus.get(keys.config_key("planner"))[0])
    assert values["safety_distance_m"] == 0.3


def test_save_map_calls_slam_save(router, services, client, tmp_path):
    need_service("slam")
    _sim(services, client)
    services.start("slam", "--initial-pose", "2,2,0", "--maps-dir", str(tmp_path / "maps"))
    wait_for(lambda: client.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=0.5), 60.0, interval_s=0.3,
             what="a SLAM map")
    tui_bus = open_client_bus(router, name="tui")
    target = str(tmp_path / "maps" / "saved")

    async def scenario():
        from tui.screens.save_map import SaveMapScreen

        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: app.map_view.map_layer is not None, 10.0, "the SLAM map in the view")
            await pilot.press("ctrl+s")
            assert isinstance(app.screen, SaveMapScreen)
            app.screen.query_one("#save-path").value = "saved"    # a name: SLAM saves it in its --maps-dir
            app.screen.query_one("#save-ok").press()  # as a click would (Pilot clicks wait for an idle CPU)
            await until(pilot, lambda: "saved" in str(app.screen.query_one("#save-result").render()), 15.0,
                        "saved")
            await pilot.press("escape")

    try:
        run(scenario())
    finally:
        tui_bus.close()
    assert os.path.exists(target + ".pgm") and os.path.exists(target + ".yaml")


def _garbage_payloads(rng) -> list[bytes]:
    out = [b"", b"\x00", b"\xff" * 7, b"{", b'{"x": "a"}', b"[1,2,3]", msgpack.packb(None),
           msgpack.packb({"v": 99}), msgpack.packb({"v": 1, "stamp": "x"}), msgpack.packb([1, 2, 3]),
           msgpack.packb({"v": 1, "stamp": float("nan"), "x": 1.0})]
    out += [rng.bytes(int(n)) for n in rng.integers(1, 400, 12)]
    return out


def _weird_but_valid() -> list[tuple[str, object]]:
    return [
        (keys.MAP, OccupancyGrid(stamp=0.0, seq=1, resolution=1e-4, width=1, height=1, origin_x=1e6, origin_y=-1e6,
                                 data=np.array([[100]], dtype=np.int8))),
        (keys.MAP, OccupancyGrid(stamp=0.0, seq=2, resolution=0.05, width=3, height=2, origin_x=0.0, origin_y=0.0,
                                 data=np.array([[-1, 0, 100], [50, 127, -128]], dtype=np.int8))),
        (keys.PLANNER_CELLS, CellGrid(stamp=0.0, resolution=0.2, width=2, height=1, origin_x=0.0, origin_y=0.0,
                                      data=np.array([[0, 255]], dtype=np.uint8))),
        (keys.POSE, Pose(stamp=0.0, seq=0, x=1e12, y=-1e12, theta=1e9)),
        (keys.SIM_TRUTH, Truth(stamp=0.0, x=-1e15, y=3.0, theta=0.0)),
        (keys.PATH, Path(stamp=0.0, points=np.zeros((0, 2), dtype=np.float32))),
        (keys.PATH, Path(stamp=0.0, points=np.array([[0, 0], [3e38, -3e38]], dtype=np.float32))),
        (keys.SCAN, Scan.from_polar(np.linspace(-3, 3, 5), np.zeros(5), stamp=0.0)),
        (keys.NAV_STATUS, NavStatus(stamp=0.0, state="no_path", goal={"x": 1.0, "y": 1e300}, message="[bold]x[/" * 20)),
        (keys.A1M8_STATUS, DeviceStatus(stamp=0.0, state="error", message="[/]" * 50, health=7)),
        (keys.GOAL, Goal(x=1e300, y=-1e300)),
        (keys.CMD_VEL, Twist(stamp=0.0, vx=1e9, source="x" * 1000)),
        (keys.SAFETY_STATUS, SafetyStatus(stamp=0.0, state="stopped", nearest_m=1e300, source="[b]" * 300,
                                          message="[/]" * 300)),
    ]


def test_garbage_on_every_key_never_crashes_the_ui(router, client):
    rng = np.random.default_rng(42)
    twists = Collector(Twist)
    client.bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, twists)  # the TUI's own commands
    tui_bus = open_client_bus(router, name="tui")
    names = sorted(set(keys.MESSAGE_FOR_KEY) | {keys.GOAL_CANCEL, "sim/map", "planner/config", "tui/config"})

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(80, 24)) as pilot:
            await until(pilot, lambda: "test" in app.ui.alive, 5.0, "liveliness")
            for payload in _garbage_payloads(rng):
                for name in names:
                    client.bus.publish(name, payload)
            for name, msg in _weird_but_valid():
                client.bus.publish(name, msg)
            await until(pilot, lambda: tui_bus.bad.counts.get(tui_bus.key(keys.SCAN), 0) >= 20, 10.0,
                        "garbage to arrive")

            def weird_ones_consumed():  # the weird-but-valid messages reached the UI, not just the bus
                ui = app.ui
                return (ui.device is not None and ui.device.health == 7 and ui.nav is not None
                        and ui.nav.state == "no_path" and ui.truth is not None and ui.truth.x == -1e15
                        and ui.pose is not None and ui.pose.x == 1e12)
            await until(pilot, weird_ones_consumed, 10.0, "the weird but valid messages in the UI")
            frames = app.map_view.frames
            for key in ("plus", "minus", "0", "f", "t", "o", "s", "m", "H", "J", "K", "L"):
                await pilot.press(key)
            await pilot.click("#map", offset=(5, 5))  # measure mode: a point
            await pilot.press("m")
            await until(pilot, lambda: app.map_view.frames > frames, 5.0, "still rendering")
            n = len(twists.items)
            await hold_key(app, "up", 0.2)
            await until(pilot, lambda: len(twists.items) > n and twists.items[-1].vx == 0, 5.0, "teleop still works")
            app.map_view.render_cells()  # the weird grid/pose/path still renders
            assert app.return_code is None  # never exited on its own

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_distance_tool_typed_goal_cancel_and_help(router, client):
    from tui.render import ViewTransform
    from tui.screens.goal_input import GoalInputScreen
    from tui.screens.help import HelpScreen

    goals = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, goals)
    cancels = []
    client.bus.subscribe_raw(keys.GOAL_CANCEL, cancels.append)
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(100, 30)) as pilot:
            mv = app.map_view
            await until(pilot, lambda: mv.size.width > 0, 5.0, "layout")
            mv.set_view(ViewTransform(0.0, 0.0, 0.1, mv.size.width, mv.size.height))
            # distance tool: two clicks 30 columns apart = 3.0 m; no goal is sent
            await pilot.press("m")
            assert mv.mode == "measure"
            await pilot.click("#map", offset=(10, 8))
            await pilot.click("#map", offset=(40, 8))
            await until(pilot, lambda: app.ui.measure_m is not None, 5.0, "distance")
            assert abs(app.ui.measure_m - 3.0) < 1e-9
            assert any("distance 3.000 m" in n[1] for n in app.notification_log)
            await pilot.press("m")
            assert mv.mode == "goal" and mv.measure_xy == []
            # typed goal, with a bad entry first (inline error, screen stays)
            await pilot.press("g")
            assert isinstance(app.screen, GoalInputScreen)
            await pilot.press("1", "space", "x", "enter")
            assert isinstance(app.screen, GoalInputScreen)
            assert "number" in str(app.screen.query_one("#goal-error").render())
            app.screen.query_one("#goal-text").value = "2.5 -1 90"
            await pilot.press("enter")
            got = (await until(pilot, lambda: goals.items, 5.0, "the typed goal"))[0]
            assert (got.x, got.y) == (2.5, -1.0) and abs(got.theta - 1.5707963) < 1e-6
            assert not goals.items[1:] and not isinstance(app.screen, GoalInputScreen)
            # cancel, then help
            await pilot.press("X")
            await until(pilot, lambda: cancels, 5.0, "goal/cancel")
            assert mv.goal_xy is None
            await pilot.press("question_mark")
            assert isinstance(app.screen, HelpScreen)
            sent = app.twists_sent
            await pilot.press("up")  # keys in a modal never drive the robot
            assert app.twists_sent == sent
            await pilot.press("escape")
            assert not isinstance(app.screen, HelpScreen)
            # closing the parameters screen before the services answered (the router
            # never does) must not break anything when the answers come in
            await pilot.press("p", "escape")
            assert not isinstance(app.screen, ParamsScreen)
            await until(pilot, lambda: not any(w.is_running for w in app.workers), 10.0, "the config queries")
            assert app.is_running and app.return_code is None
            await pilot.press("p")
            await until(pilot, lambda: "service" in str(app.screen.query_one("#params-status").render()), 10.0,
                        "params loaded (or: nobody answers)")
            await pilot.press("escape")

    try:
        run(scenario())
    finally:
        tui_bus.close()


def test_mouse_drag_pans_without_a_goal_and_wheel_zooms_at_the_cursor(router, client):
    from textual import events

    from tui.render import ViewTransform

    goals = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, goals)
    tui_bus = open_client_bus(router, name="tui")

    def ev(cls, mv, col, row, button=1):
        """A mouse event as the terminal driver posts it to the app (screen coordinates)."""
        region = mv.content_region
        sx, sy = region.x + col, region.y + row
        return cls(None, sx, sy, 0, 0, button, False, False, False, sx, sy)

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(100, 30)) as pilot:
            mv = app.map_view
            await until(pilot, lambda: mv.size.width > 0, 5.0, "layout")
            mv.set_view(ViewTransform(0.0, 0.0, 0.1, mv.size.width, mv.size.height))
            # drag 10 columns right, 3 rows down: the map follows the mouse (Textual itself
            # turns the down/up pair into a Click, which must not become a goal)
            for cls, col, row in ((events.MouseDown, 20, 10), (events.MouseMove, 25, 12), (events.MouseMove, 30, 13),
                                  (events.MouseUp, 30, 13)):
                app.post_message(ev(cls, mv, col, row))
            await until(pilot, lambda: abs(mv.view.center_x_m - (-1.0)) < 1e-9 and abs(mv.view.center_y_m - 0.6) < 1e-9,
                        5.0, "the map to follow the drag")
            # Textual does send a Click for the pair; it is dropped (clears the drag flag), not made a goal
            await until(pilot, lambda: not mv._dragged, 5.0, "the Click that ends the drag")
            await pilot.pause(0.2)  # observation window: no goal on the bus from it
            assert not goals.items and mv.goal_xy is None  # the click that ends a drag is not a goal
            # wheel up at (10, 5): zoom in, the map point under the cursor stays put
            x0, y0 = mv.char_to_world(10, 5)
            app.post_message(ev(events.MouseScrollUp, mv, 10, 5, button=0))
            await until(pilot, lambda: mv.view.m_per_px < 0.1, 5.0, "wheel zoom in")
            x1, y1 = mv.char_to_world(10, 5)
            assert abs(x1 - x0) < 1e-9 and abs(y1 - y0) < 1e-9
            app.post_message(ev(events.MouseScrollDown, mv, 10, 5, button=0))
            await until(pilot, lambda: abs(mv.view.m_per_px - 0.1) < 1e-9, 5.0, "wheel zoom back out")
            # an ordinary click still sends a goal
            await pilot.click("#map", offset=(3, 3))
            await until(pilot, lambda: goals.items, 5.0, "a goal from the click")

    try:
        run(scenario())
    finally:
        tui_bus.close()
