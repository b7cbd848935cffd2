"""`lasernav tui`: the Textual cockpit - live map, teleop from the arrow keys, goals, tools.

One construction path: ``make_app(bus, options)`` is used by ``run(args)`` (the CLI)
and by the tests. The app never blocks on the bus: ``tui.bridge`` receives on Zenoh
threads and posts messages; queries (configs, map save) run on worker threads.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any

from textual import on, work
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.message import Message
from textual.widgets import Footer

from schemas import Goal, Pose, Twist, keys

from . import render
from .bridge import AliveChanged, Bridge, BusData, BusEvent, ServiceInfo, error_text
from .screens.goal_input import GoalInputScreen
from .screens.initial_pose import InitialPoseScreen
from .screens.help import HelpScreen
from .screens.params import ParamsScreen
from .screens.save_map import SaveMapScreen
from .state import UiState
from .teleop import Teleop, TeleopOptions, Velocity
from .widgets.map_view import MapView
from .widgets.side_panel import SidePanel

log = logging.getLogger("lasernav.tui")

FAILURE_STATES = {"no_path": "error", "blocked": "warning"}
QUIET_SERVICES = ("tui", "test")


@dataclass(frozen=True)
class TuiOptions:
    """TUI behaviour.

    teleop: key -> Twist behaviour (speeds, hold windows, rate).
    kinematics_auto: adopt the simulator's kinematics (its config) when one runs.
    robot_radius_m: drawn robot size [m].
    true_map_path: map file of the simulated world, drawn as the "true map" overlay.
    max_fps: map redraw cap [Hz]; panel_hz: side panel refresh [Hz].
    late_join: fetch latched keys (map, path, status, ...) at start.
    """

    teleop: TeleopOptions = field(default_factory=TeleopOptions)
    kinematics_auto: bool = True
    robot_radius_m: float = 0.18
    true_map_path: str | None = None
    max_fps: float = 15.0
    panel_hz: float = 4.0
    late_join: bool = True


class LogLine(Message):
    """A WARNING+ log record from any thread, shown in the side panel."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text


class _UiLogHandler(logging.Handler):
    def __init__(self, app: App) -> None:
        super().__init__(logging.WARNING)
        self.app = app

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.app.post_message(LogLine(record.getMessage()))
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            pass


class LasernavApp(App[int]):
    """Map view + side panel + footer; all bus I/O through ``self.bridge``."""

    CSS_PATH = "app.tcss"
    TITLE = "lasernav"
    ENABLE_COMMAND_PALETTE = False  # ctrl+p would only add a footer entry; every action has a key
    BINDINGS = [
        # teleop (teleop_twist_keyboard habits)
        *[Binding(k, f"drive('{k}')", "drive", show=False) for k in ("up", "down", "left", "right", "a", "d")],
        Binding("space,k", "stop", "stop", show=False),
        *[Binding(k, f"speed('{k}')", "speed", show=False) for k in ("q", "z", "w", "x", "e", "c")],
        # goals and tools
        Binding("g", "goal_input", "goal"),
        Binding("X", "cancel_goal", "cancel"),
        Binding("i", "initial_pose", "set pose"),
        Binding("E", "explore", "explore"),
        Binding("m", "measure", "measure"),
        Binding("f", "follow", "follow"),
        Binding("t", "toggle('show_truth')", "truth"),
        Binding("o", "toggle('show_cells')", "cells"),
        Binding("s", "toggle('show_scan')", "scan", show=False),
        Binding("p", "params", "params"),
        Binding("ctrl+s", "save_map", "save"),
        Binding("question_mark,f1", "help", "help"),
        # view
        Binding("plus,equals_sign", "zoom(1.25)", "zoom", show=False),
        Binding("minus", "zoom(0.8)", "zoom out", show=False),
        Binding("0", "fit", "fit", show=False),
        Binding("H,shift+left", "pan(-0.25, 0)", "pan", show=False),
        Binding("L,shift+right", "pan(0.25, 0)", "pan", show=False),
        Binding("K,shift+up", "pan(0, -0.25)", "pan", show=False),
        Binding("J,shift+down", "pan(0, 0.25)", "pan", show=False),
    ]

    def __init__(self, bus, options: TuiOptions | None = None) -> None:
        super().__init__()
        self.bus = bus
        self.options = options or TuiOptions()
        self.bridge = Bridge(bus, self)
        self.teleop = Teleop(self.options.teleop)
        self.ui = UiState(kinematics=self.options.teleop.kinematics, linear_mps=self.teleop.linear_mps,
                          angular_radps=self.teleop.angular_radps)
        self.twists_sent = 0
        self._last_pub_s = -1.0
        self._last_pub_v: Velocity | None = None
        self._last_nav: tuple[str, str] | None = None
        self._goal_note: str | None = None  # why the last goal looks unreachable (tui/goal_check.py)
        from .state import RemainingWatch

        self._remaining_watch = RemainingWatch()
        self._log_handler: _UiLogHandler | None = None
        self._map_view = MapView(robot_radius_m=self.options.robot_radius_m, max_fps=self.options.max_fps, id="map")
        self._side_panel = SidePanel(id="side")
        self.notification_log: list[tuple[str, str]] = []  # (severity, text) of every notification

    def notify(self, message: str, *, title: str = "", severity: str = "information", **kw: Any) -> None:
        """Textual's toast, also recorded in ``notification_log`` (tests, the side panel)."""
        self.notification_log.append((severity, f"{title}: {message}" if title else message))
        del self.notification_log[:-100]
        kw.setdefault("markup", False)  # texts come from the bus: never parse them as markup
        super().notify(message, title=title, severity=severity, **kw)

    # --- layout and life cycle ------------------------------------------------------
    def compose(self) -> ComposeResult:
        with Horizontal(id="main"):
            yield self._map_view
            yield self._side_panel
        yield Footer()

    @property
    def map_view(self) -> MapView:
        """The map widget (a direct reference: ``query_one`` would search a modal on top)."""
        return self._map_view

    def on_mount(self) -> None:
        self._log_handler = _UiLogHandler(self)
        logging.getLogger("lasernav").addHandler(self._log_handler)
        self.bridge.start(late_join=self.options.late_join)
        self.set_interval(1.0 / self.options.teleop.rate_hz, self._teleop_tick)
        self.set_interval(1.0 / self.options.panel_hz, self._refresh_panel)
        if self.options.true_map_path:
            self._load_true_map(self.options.true_map_path)
        self._refresh_panel()

    def on_unmount(self) -> None:
        if self.teleop.active(time.monotonic()) or (self._last_pub_v is not None and not self._last_pub_v.is_zero):
            self.teleop.stop()
            self._publish_twist(Velocity(0.0, 0.0, 0.0), force=True)
        self.bridge.close()
        if self._log_handler is not None:
            logging.getLogger("lasernav").removeHandler(self._log_handler)

    @work(thread=True, group="true-map", exit_on_error=False)
    def _load_true_map(self, path: str) -> None:
        try:
            from services.maps.map_io import load_map

            m = load_map(path)
            layer = render.GridLayer.from_occupied(m.occupied, m.unknown, m.resolution, m.origin_x, m.origin_y)
        except Exception as exc:  # noqa: BLE001 - MapError or a missing module: say so, keep running
            log.warning("true map '%s' not loaded: %s", path, exc)
            return
        self.call_from_thread(self.map_view.set_true_map, layer)

    # --- teleop -----------------------------------------------------------------------
    def _publish_twist(self, v: Velocity, *, force: bool = False) -> None:
        now = time.monotonic()
        min_gap = 0.9 / self.options.teleop.rate_hz
        if not force and v == self._last_pub_v and now - self._last_pub_s < min_gap:
            return  # key-repeat faster than the publish rate: the tick will send it
        try:
            self.bus.publish(keys.cmd_vel_source_key("teleop"),  # the safety layer drives the base
                             Twist(stamp=time.time(), vx=v.vx, vy=v.vy, wz=v.wz, source="teleop"))
        except Exception as exc:  # noqa: BLE001 - session closing: nothing to drive any more
            log.warning("cmd_vel publish failed: %s", exc)
            return
        self.twists_sent += 1
        self._last_pub_s = now
        self._last_pub_v = v
        self.ui.teleop_cmd = (v.vx, v.vy, v.wz)

    def _teleop_tick(self) -> None:
        now = time.monotonic()
        v = self.teleop.tick(now)
        if v is None:
            return
        if v.is_zero:
            self._publish_twist(v, force=True)
            return
        if now - self._last_pub_s >= 0.9 / self.options.teleop.rate_hz:
            self._publish_twist(v, force=True)

    def action_drive(self, key: str) -> None:
        v = self.teleop.press(key, time.monotonic())
        if v is not None:
            self._publish_twist(v)

    def action_stop(self) -> None:
        self._publish_twist(self.teleop.stop(), force=True)

    def action_speed(self, key: str) -> None:
        v = self.teleop.press(key, time.monotonic())
        self.ui.linear_mps, self.ui.angular_radps = self.teleop.linear_mps, self.teleop.angular_radps
        if v is not None:
            self._publish_twist(v, force=True)
        self._refresh_panel()

    # --- goals ------------------------------------------------------------------------
    def send_goal(self, goal: Goal) -> None:
        if self.teleop.active(time.monotonic()) or (self._last_pub_v is not None and not self._last_pub_v.is_zero):
            # Driving by hand: stop now, stamped before the goal, so no key-release stop follows the
            # goal (the planner ignores teleop Twists stamped just before its goal: a "manual
            # override" would otherwise cancel the goal just sent).
            self._publish_twist(self.teleop.stop(), force=True)
        goal = Goal(x=goal.x, y=goal.y, theta=goal.theta, stamp=time.time())
        try:
            self.bus.publish(keys.GOAL, goal)
        except Exception as exc:  # noqa: BLE001
            self.notify(f"goal not sent: {exc}", severity="error")
            return
        self.map_view.set_goal((goal.x, goal.y))
        self._goal_note = self._check_goal(goal)
        if self._goal_note:
            self.notify(self._goal_note, title="goal", severity="warning", timeout=8)
        else:
            self.notify(f"goal → ({goal.x:.2f}, {goal.y:.2f})", timeout=3)

    def _check_goal(self, goal: Goal) -> str | None:
        """Why this goal looks unreachable on the SLAM map now (tui/goal_check.py), or None."""
        layer = self.map_view.map_layer
        if layer is None:
            return None
        from .goal_check import goal_problem

        robot = (self.ui.pose.x, self.ui.pose.y) if self.ui.pose is not None else None
        return goal_problem(layer.levels[0], layer.resolution, layer.origin_x, layer.origin_y, (goal.x, goal.y),
                            robot)

    @on(MapView.Clicked)
    def map_clicked(self, event: MapView.Clicked) -> None:
        self.send_goal(Goal(event.x_m, event.y_m))

    @on(MapView.Measured)
    def map_measured(self, event: MapView.Measured) -> None:
        self.ui.measure_m = event.distance_m
        self.notify(f"distance {event.distance_m:.3f} m", title="distance tool", timeout=6)
        self._refresh_panel()

    def action_goal_input(self) -> None:
        def done(goal: Goal | None) -> None:
            if goal is not None:
                self.send_goal(goal)

        self.push_screen(GoalInputScreen(), done)

    def action_cancel_goal(self) -> None:
        try:
            self.bus.publish(keys.GOAL_CANCEL, b"{}")
        except Exception as exc:  # noqa: BLE001
            self.notify(f"cancel not sent: {exc}", severity="error")
            return
        self.map_view.set_goal(None)
        self.notify("goal canceled", timeout=3)

    def action_initial_pose(self) -> None:
        """Type the robot's pose (RViz "2D Pose Estimate"): published on {ns}/initialpose."""
        current = self.ui.pose
        theta0 = current.theta if current is not None else 0.0

        def done(pose: tuple[float, float, float] | None) -> None:
            if pose is None:
                return
            try:
                self.bus.publish(keys.INITIALPOSE, Pose(stamp=time.time(), seq=0, x=pose[0], y=pose[1],
                                                        theta=pose[2]))
            except Exception as exc:  # noqa: BLE001
                self.notify(f"initial pose not sent: {exc}", severity="error")
                return
            self.notify(f"initial pose → ({pose[0]:.2f}, {pose[1]:.2f}, {math.degrees(pose[2]):.0f}°)", timeout=3)

        self.push_screen(InitialPoseScreen(default_theta_rad=theta0), done)
    def action_explore(self) -> None:
        """Start exploring (or stop it while it runs) via {ns}/explore/start|stop, off the UI thread."""
        ex = self.ui.explore
        verb = "stop" if ex is not None and ex.state in ("exploring", "returning") else "start"
        key = keys.EXPLORE_STOP if verb == "stop" else keys.EXPLORE_START

        def ask() -> None:
            try:
                replies = self.bus.query(key, b"{}", timeout_s=3.0)
            except Exception as exc:  # noqa: BLE001 - session closing
                replies, error = [], str(exc)
            else:
                error = "" if replies else f"no explore service answered on {self.bus.key(key)}"
            if replies and not replies[0].ok:
                error = error_text(replies[0].payload)
            if error:
                self.call_from_thread(self.notify, f"explore {verb}: {error}", severity="error")
            else:
                self.call_from_thread(self.notify, f"exploration {'stopped' if verb == 'stop' else 'started'}",
                                      timeout=3)

        self.run_worker(ask, thread=True, exclusive=False, group="explore")

    # --- tools and view ---------------------------------------------------------------
    def action_measure(self) -> None:
        mv = self.map_view
        mv.mode = "goal" if mv.mode == "measure" else "measure"
        if mv.mode == "measure":
            self.notify("distance tool: click two points", timeout=3)
        self._refresh_panel()

    def action_follow(self) -> None:
        self.map_view.follow = not self.map_view.follow
        self._refresh_panel()

    def action_toggle(self, attr: str) -> None:
        mv = self.map_view
        setattr(mv, attr, not getattr(mv, attr))
        self._refresh_panel()

    def action_zoom(self, factor: float) -> None:
        self.map_view.zoom(float(factor))
        self._refresh_panel()

    def action_pan(self, fx: float, fy: float) -> None:
        mv = self.map_view
        mv.pan(float(fx) * mv.size.width, float(fy) * mv.size.height)

    def action_fit(self) -> None:
        self.map_view.reset_view()
        self._refresh_panel()

    def action_params(self) -> None:
        services = sorted(self.ui.alive) or ["sim", "slam", "planner"]
        self.push_screen(ParamsScreen(self.bridge, services))

    def action_save_map(self) -> None:
        def save(path: str) -> str:
            replies = self.bus.query(keys.SLAM_SAVE, json.dumps({"name": path}).encode(), timeout_s=10.0)
            if not replies:
                raise ValueError("no SLAM service answered on " + self.bus.key(keys.SLAM_SAVE))
            for r in replies:
                if not r.ok:
                    raise ValueError(error_text(r.payload))
            from .screens.save_map import describe_save_reply

            return describe_save_reply(replies[0].payload)

        self.push_screen(SaveMapScreen(save))

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    # --- bus data in (UI thread) --------------------------------------------------------
    @on(BusData)
    def bus_data(self, event: BusData) -> None:
        value = self.bridge.take(event.key)
        if value is None:
            return
        mv = self.map_view
        key = event.key
        if key == keys.SCAN:
            mv.set_scan(value.angles_rad, value.ranges_m)
        elif key == keys.POSE:
            self.ui.pose = value
            mv.set_pose(value.x, value.y, value.theta)
        elif key == keys.SIM_TRUTH:
            self.ui.truth = value
            mv.set_truth(value.x, value.y, value.theta)
        elif key == keys.PATH:
            self.ui.path = value
            mv.set_path(value.points)
        elif key == keys.CMD_VEL:
            self.ui.cmd = value
        elif key == keys.MAP:
            layer, grid = value
            self.ui.map_size = (grid.width, grid.height)
            self.ui.map_resolution = grid.resolution
            mv.set_map(layer)
        elif key == keys.PLANNER_CELLS:
            mv.set_cells(value)

    @on(BusEvent)
    def bus_event(self, event: BusEvent) -> None:
        msg = event.msg
        if event.key == keys.LOG:  # a service dropped bad input (maybe ours, maybe a zenoh CLI put)
            self.ui.last_warning = f"{msg['service']}: {msg['message']}"
            self.notify(msg["message"], title=msg["service"], severity="warning", timeout=6)
        elif event.key == keys.NAV_STATUS:
            self._nav_status(msg)
        elif event.key == keys.SAFETY_STATUS:
            old = self.ui.safety
            self.ui.safety = msg
            if msg.state in ("stopped", "stale") and (old is None or old.state != msg.state):
                self.notify(f"safety {msg.state}: {msg.message}", severity="warning", timeout=5)
        elif event.key == keys.A1M8_STATUS:
            old = self.ui.device
            self.ui.device = msg
            if msg.state != "connected" and (old is None or old.state != msg.state):
                self.notify(f"A1M8 {msg.state}: {msg.message}", severity="warning")
        elif event.key == keys.GOAL:
            self.map_view.set_goal((msg.x, msg.y))
        elif event.key == keys.EXPLORE_STATUS:
            old = self.ui.explore
            self.ui.explore = msg
            if msg.state in ("done", "failed") and (old is None or old.state != msg.state):
                self.notify(msg.message or msg.state, title="exploration",
                            severity="information" if msg.state == "done" else "error", timeout=8)
            self._refresh_panel()


    def _nav_status(self, msg) -> None:
        self.ui.remaining_stale = self._remaining_watch.stale(msg, self.ui.nav)
        self.ui.nav = msg
        sig = (msg.state, msg.message)
        changed = sig != self._last_nav
        self._last_nav = sig
        if msg.goal and msg.state in ("navigating", "blocked", "no_path"):
            try:
                self.map_view.set_goal((float(msg.goal["x"]), float(msg.goal["y"])))
            except (KeyError, TypeError, ValueError):
                pass
        elif msg.state in ("reached", "canceled", "idle"):
            self.map_view.set_goal(None)
        if changed:
            if msg.state in FAILURE_STATES:
                label = msg.state.replace("_", " ")
                why = msg.message or "no reason given"
                text = why if why.lower().startswith(label) else f"{label}: {why}"
                if msg.state == "no_path" and self._goal_note:
                    text = f"no path: {self._goal_note}"
                self.notify(text, title="navigation", severity=FAILURE_STATES[msg.state], timeout=8)
            elif msg.state == "reached":
                self.notify("goal reached", title="navigation", timeout=4)

    @on(AliveChanged)
    def alive_changed(self, event: AliveChanged) -> None:
        name = event.service
        if event.alive:
            back = name in self.ui.gone
            self.ui.alive.add(name)
            self.ui.gone.discard(name)
            if back and name not in QUIET_SERVICES:
                self.notify(f"{name} is back", timeout=3)
        else:
            self.ui.alive.discard(name)
            self.ui.gone.add(name)
            if name not in QUIET_SERVICES:
                self.notify(f"{name} went away", severity="warning", timeout=5)
        self._refresh_panel()

    @on(ServiceInfo)
    def service_info(self, event: ServiceInfo) -> None:
        if event.kinematics in ("omni", "diff") and self.options.kinematics_auto:
            self.teleop.set_kinematics(event.kinematics)
            self.ui.kinematics = event.kinematics
        if event.true_map is not None and self.map_view.true_layer is None:
            self.map_view.set_true_map(event.true_map)

    @on(LogLine)
    def log_line(self, event: LogLine) -> None:
        self.ui.last_warning = event.text

    # --- side panel --------------------------------------------------------------------
    def _refresh_panel(self) -> None:
        mv = self.map_view
        panel = self._side_panel
        if not panel.is_mounted:
            return
        ui = self.ui
        ui.mode = mv.mode
        ui.follow = mv.follow
        ui.m_per_px = mv.view.m_per_px if mv.view is not None else 0.0
        ui.overlays = tuple(name for name, on_ in (("truth", mv.show_truth), ("cells", mv.show_cells),
                                                   ("scan", mv.show_scan)) if on_)
        if not self.teleop.active(time.monotonic()) and self._last_pub_v is not None and self._last_pub_v.is_zero:
            ui.teleop_cmd = (0.0, 0.0, 0.0)
        ui.shared_keys = self.bridge.publishers.shared_keys(time.monotonic())
        panel.show(ui, self.bridge.stats, time.monotonic())


def make_app(bus, options: TuiOptions | None = None) -> LasernavApp:
    """The one way to build the app (CLI and tests)."""
    return LasernavApp(bus, options or TuiOptions())


# --- CLI -------------------------------------------------------------------------------------


from tui.params import OPTIONS  # noqa: E402,F401 - ranges of every option (the CLI checks them)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = TeleopOptions()
    g = parser.add_argument_group("teleop")
    g.add_argument("--kinematics", choices=("auto", "omni", "diff"), default="auto",
                   help="base type: left/right strafe (omni) or turn (diff); auto = the simulator's, else omni")
    g.add_argument("--linear-mps", type=float, default=d.linear_mps, help="initial linear speed [m/s]")
    g.add_argument("--angular-radps", type=float, default=d.angular_radps, help="initial angular speed [rad/s]")
    g.add_argument("--max-linear-mps", type=float, default=d.max_linear_mps, help="cap of the speed keys [m/s]")
    g.add_argument("--max-angular-radps", type=float, default=d.max_angular_radps,
                   help="cap of the speed keys [rad/s]")
    g.add_argument("--hold-s", type=float, default=d.hold_s,
                   help="a key-repeat keeps driving this long; releasing stops within it [s]")
    g.add_argument("--first-hold-s", type=float, default=d.first_hold_s,
                   help="window of a first key press, covers the terminal's repeat delay [s]")
    g.add_argument("--teleop-rate-hz", type=float, default=d.rate_hz, help="Twist rate while driving [Hz]")
    v = parser.add_argument_group("view")
    v.add_argument("--robot-radius-m", type=float, default=0.18, help="drawn robot radius [m]")
    v.add_argument("--true-map", default=None, metavar="MAP",
                   help="map YAML/PNG of the simulated world, for the true-map overlay (t)")
    v.add_argument("--max-fps", type=float, default=15.0, help="map redraw cap [Hz]")
    v.add_argument("--log-file", default=None,
                   help="where log lines go while the UI owns the terminal [default: $TMPDIR/lasernav-tui.log]")


def options_from_args(args: argparse.Namespace) -> TuiOptions:
    """Validated TuiOptions; ValueError with a one-line reason."""
    unknown = sorted(getattr(args, "config_overrides", {}) or {})
    if unknown:  # every TUI option is a flag, so the dispatcher already applied the known ones
        raise ValueError(f"--config: unknown option(s) {', '.join(unknown)} (see `lasernav tui --help`)")
    kin = getattr(args, "kinematics", "auto")
    teleop = TeleopOptions(
        kinematics="omni" if kin == "auto" else kin,
        linear_mps=float(args.linear_mps),
        angular_radps=float(args.angular_radps),
        max_linear_mps=float(args.max_linear_mps), max_angular_radps=float(args.max_angular_radps),
        hold_s=float(args.hold_s), first_hold_s=float(args.first_hold_s), rate_hz=float(args.teleop_rate_hz),
    )
    for flag, value in (("linear-mps", teleop.linear_mps), ("angular-radps", teleop.angular_radps),
                        ("robot-radius-m", args.robot_radius_m), ("max-fps", args.max_fps)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{flag} must be > 0, got {value}")
    if args.true_map and not os.path.exists(args.true_map):
        raise ValueError(f"--true-map '{args.true_map}' not found")
    return TuiOptions(teleop=teleop, kinematics_auto=(kin == "auto"), robot_radius_m=float(args.robot_radius_m),
                      true_map_path=args.true_map, max_fps=float(args.max_fps))


def _log_to_file(path: str | None) -> str:
    path = path or os.path.join(tempfile.gettempdir(), "lasernav-tui.log")
    handler = logging.FileHandler(path, encoding="utf-8")
    from services.runtime import LOG_FORMAT

    handler.setFormatter(logging.Formatter(LOG_FORMAT, datefmt="%H:%M:%S"))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    return path


def _exit_on_sigterm(app: "App") -> None:
    """SIGTERM (``docker compose stop``, ``kill``) quits the app like ctrl+q: teleop stop sent, exit 0."""
    import signal
    import threading

    def handler(_signum: int, _frame: object) -> None:
        # The handler runs inside the event loop's thread; hand the exit to the loop from another thread.
        threading.Thread(target=app.call_from_thread, args=(app.exit,), daemon=True).start()

    signal.signal(signal.SIGTERM, handler)


def run(args: argparse.Namespace) -> int:
    from services.bus import Bus, BusError

    try:
        options = options_from_args(args)
    except ValueError as exc:
        sys.stderr.write(f"lasernav tui: {exc}\n")
        return 2
    if not (sys.stdin.isatty() and (sys.stdout.isatty() or sys.stderr.isatty())):
        sys.stderr.write("lasernav tui: needs an interactive terminal (run it in a terminal, or use "
                         "`lasernav up --headless` / `lasernav status` without one)\n")
        return 2
    try:
        bus = Bus.open(args, "tui")
    except BusError as exc:
        sys.stderr.write(f"lasernav tui: {exc}\n")
        return 2
    try:
        log_path = _log_to_file(getattr(args, "log_file", None))
    except OSError as exc:
        bus.close()
        sys.stderr.write(f"lasernav tui: log file: {exc}\n")
        return 2
    with bus:
        app = make_app(bus, options)
        _exit_on_sigterm(app)
        app.run()
    sys.stderr.write(f"lasernav tui: log in {log_path}\n")
    return 0
