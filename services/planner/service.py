"""``lasernav planner``: goals in, velocity commands out (wiring only; the core is navigator.py).

    lasernav planner                                  # omni base, costmap planner, SLAM's map and pose
    lasernav planner --kinematics diff                # regulated pure pursuit for a differential base
    lasernav planner --planner cells --heuristic euclidean --safety-distance-m 0.25   # the thesis's cells
    lasernav planner --map-key sim/map --pose-key sim/truth   # plan on the simulator's true map

- subscribes ``{ns}/pose`` (Pose; or ``--pose-key sim/truth``: the simulator's Truth),
  ``{ns}/map`` (OccupancyGrid, latched: fetched with a get at start), ``{ns}/scan`` (for the
  obstacle stop), ``{ns}/slam/status`` (SlamStatus: state ``lost`` or ``relocalizing`` stops the robot until it
  tracks again), ``{ns}/goal`` (Goal as msgpack or a JSON object ``{"x": 2, "y": 1.5}``; an
  optional ``theta`` is the final heading),
  ``{ns}/goal/cancel`` (any payload) and ``{ns}/cmd_vel/teleop`` (a Twist whose source is
  ``teleop`` cancels navigation: "manual override");
- publishes ``{ns}/cmd_vel/planner`` (``--cmd-vel-key``; Twist, source ``planner``; the safety
  layer passes it on to ``{ns}/cmd_vel``) at ``--rate-hz`` while navigating
  (and a few zero Twists when navigation ends, except on a teleop override), latched
  ``{ns}/path`` (per replan; empty when there is none), latched ``{ns}/nav/status`` (on change and at 1 Hz), latched
  ``{ns}/planner/cells`` (the CellGrid, per map update: the costmap's lethal / free / unknown
  pixels, or the cells of ``--planner cells``);
- no pose for ``--pose-timeout-s`` (0.25 s; a Pose with status ``lost`` does not count): the
  robot is stopped at that moment (the loop wakes up for it) and nav/status says so;
- queryable ``{ns}/planner/config``: safety_distance_m, perc_occupancy, heuristic,
  connectivity, robot_radius_m, speeds, tolerances, ... settable at run time.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time

import numpy as np

from services.planner.params import OPTIONS  # ranges of every option (the CLI checks them)

_DEFAULT = {name: spec.default for name, spec in OPTIONS.items()}  # flags take their defaults from there

log = logging.getLogger("lasernav.planner")
STALE_TELEOP_WINDOW_S = 1.0
"""A teleop Twist stamped up to this long before the current goal's stamp does not cancel it [s]."""
EXIT_USAGE = 2
STATUS_PERIOD_S = 1.0
MAP_RETRY_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.planner.astar import HEURISTICS
    from services.planner.follower import KINEMATICS

    from services.planner.costmap import UNKNOWN_MODES
    from services.planner.navigator import PLANNERS

    g = parser.add_argument_group("planner options")
    g.add_argument("--kinematics", choices=KINEMATICS, default=_DEFAULT["kinematics"],
                   help="omni: velocity towards a look-ahead point (the thesis's base); diff: regulated pure "
                        "pursuit, turning in place when needed")
    g.add_argument("--planner", choices=PLANNERS, default=_DEFAULT["planner"],
                   help="costmap: A* on a costmap at the map's resolution (default); cells: the thesis's cell "
                        "decomposition")
    g.add_argument("--unknown", choices=UNKNOWN_MODES, default=_DEFAULT["unknown"],
                   help="costmap: unknown space is free (the thesis; goals beyond the mapped area are accepted) "
                        "or lethal")
    g.add_argument("--inflation-radius-m", type=float, default=_DEFAULT["inflation_radius_m"],
                   help="costmap: inflation cost reaches 0 at this distance from obstacles [m]")
    g.add_argument("--cost-scaling-factor", type=float, default=_DEFAULT["cost_scaling_factor"],
                   help="costmap: exponential decay of the inflation cost [1/m]")
    g.add_argument("--cost-weight", type=float, default=_DEFAULT["cost_weight"],
                   help="costmap: weight of the inflation cost against path length (0 = shortest)")
    g.add_argument("--lethal-margin-m", type=float, default=_DEFAULT["lethal_margin_m"],
                   help="costmap: lethal clearance on top of the robot radius [m]")
    g.add_argument("--pose-timeout-s", type=float, default=_DEFAULT["pose_timeout_s"],
                   help="no pose for this long stops the robot until one arrives [s]")
    g.add_argument("--heuristic", choices=HEURISTICS, default=_DEFAULT["heuristic"],
                   help="A* heuristic (manhattan is not admissible on 8-connected grids)")
    g.add_argument("--connectivity", type=int, choices=(4, 8), default=_DEFAULT["connectivity"],
                   help="A* moves: 4 (thesis) or 8 (diagonals, no corner cutting)")
    g.add_argument("--safety-distance-m", type=float, default=_DEFAULT["safety_distance_m"],
                   help="cell side of the decomposition [m]")
    g.add_argument("--perc-occupancy", type=float, default=_DEFAULT["perc_occupancy"],
                   help="%% of occupied (or partially occupied) pixels that makes a cell occupied")
    g.add_argument("--robot-radius-m", type=float, default=_DEFAULT["robot_radius_m"],
                   help="robot disc radius [m]; cells keep it clear of obstacles (0 = point robot)")
    g.add_argument("--max-speed-mps", type=float, default=_DEFAULT["max_speed_mps"],
                   help="translation speed limit [m/s]")
    g.add_argument("--max-wz-radps", type=float, default=_DEFAULT["max_wz_radps"], help="rotation speed limit [rad/s]")
    g.add_argument("--lookahead-m", type=float, default=_DEFAULT["lookahead_m"],
                   help="follower look-ahead distance [m]")
    g.add_argument("--goal-tolerance-m", type=float, default=_DEFAULT["goal_tolerance_m"],
                   help="distance that counts as reached [m]")
    g.add_argument("--stop-distance-m", type=float, default=_DEFAULT["stop_distance_m"],
                   help="obstacle stop: scan points within the robot radius of this much motion ahead [m]")
    g.add_argument("--blocked-timeout-s", type=float, default=_DEFAULT["blocked_timeout_s"],
                   help="no progress for this long runs a recovery, then reports blocked [s]")
    g.add_argument("--outside-patience-m", type=float, default=_DEFAULT["outside_patience_m"],
                   help="a goal outside the map: no_path once the robot drove this far without the map growing "
                        "towards it (it is behind walls); 0 = off [m]")
    g.add_argument("--rate-hz", type=float, default=_DEFAULT["rate_hz"],
                   help="control loop / cmd_vel rate (10-20) [Hz]")
    g.add_argument("--map-key", default="map",
                   help="key of the occupancy grid to plan on (sim/map = the simulator's true map)")
    g.add_argument("--pose-key", default="pose",
                   help="key of the robot pose: pose (SLAM's Pose) or sim/truth (the simulator's Truth)")
    g.add_argument("--lidar-yaw-rad", type=float, default=_DEFAULT["lidar_yaw_rad"],
                   help="lidar front vs robot +x, CCW [rad]")
    g.add_argument("--cmd-vel-key", default="cmd_vel/planner",
                   help="key of the planner's Twists: cmd_vel/planner, which `lasernav safety` passes on "
                        "to cmd_vel (the base); cmd_vel drives a base directly, without the safety layer")


def build_config(args):
    """The ``planner/config`` parameters: services/planner/params.py specs, defaults = the values started with."""
    from services.config import ServiceConfig
    from services.planner.params import LIVE, OPTIONS

    return ServiceConfig({name: OPTIONS[name].with_default(getattr(args, name, OPTIONS[name].default))
                          for name in LIVE})


def options_from_config(values: dict):
    """NavigatorOptions from config values (ValueError when the combination is invalid)."""
    from services.planner.costmap import CostmapOptions
    from services.planner.costmap_planner import CostmapPlannerOptions
    from services.planner.decomposition import DecompositionOptions
    from services.planner.follower import FollowerOptions
    from services.planner.navigator import NavigatorOptions

    dec = DecompositionOptions(safety_distance_m=values["safety_distance_m"], perc_occupancy=values["perc_occupancy"],
                               robot_radius_m=values["robot_radius_m"])
    fol = FollowerOptions(kinematics=values["kinematics"], max_speed_mps=values["max_speed_mps"],
                          min_speed_mps=min(0.06, values["max_speed_mps"]), max_wz_radps=values["max_wz_radps"],
                          lookahead_m=values["lookahead_m"], goal_tolerance_m=values["goal_tolerance_m"],
                          slow_down_m=values["slow_down_m"])
    cm = CostmapOptions(robot_radius_m=values["robot_radius_m"], lethal_margin_m=values["lethal_margin_m"],
                        inflation_radius_m=values["inflation_radius_m"],
                        cost_scaling_factor=values["cost_scaling_factor"], cost_weight=values["cost_weight"],
                        unknown=values["unknown"])
    return NavigatorOptions(planner=values["planner"], costmap=CostmapPlannerOptions(costmap=cm),
                            pose_timeout_s=values["pose_timeout_s"],
                            decomposition=dec, follower=fol, heuristic=values["heuristic"],
                            connectivity=values["connectivity"], stop_distance_m=values["stop_distance_m"],
                            blocked_timeout_s=values["blocked_timeout_s"], max_recoveries=values["max_recoveries"],
                            outside_patience_m=values["outside_patience_m"])


class PlannerService:
    """Owns the Navigator; bus callbacks and the control loop share one lock."""

    def __init__(self, nav, bus, args, stop: threading.Event):
        from schemas import keys

        self.nav = nav
        self.bus = bus
        self.args = args
        self.stop = stop
        self._goal_stamp: float | None = None  # the current goal's stamp (sender's clock) [s]
        self.lock = threading.Lock()
        self.period_s = 1.0 / args.rate_hz
        self.path_pub = bus.latched(keys.PATH)
        self.status_pub = bus.latched(keys.NAV_STATUS)
        self.cells_pub = bus.latched(keys.PLANNER_CELLS)
        self._last_status = -math.inf
        self._sent_version = None   # nav.status_version of the last NavStatus published
        self._sent_state = "idle"   # its state
        self._map_seen = False
        self._moving = False        # the last Twist published was not zero
        self.commands = 0

    # -- bus callbacks (zenoh threads) -------------------------------------------------------
    def on_pose(self, msg) -> None:
        if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.theta)):
            self.bus.bad.warning("pose:nonfinite", "ignored a pose with non-finite values")
            return
        if getattr(msg, "status", "matched") == "lost":  # no fix: not a pose (the timeout stops the robot)
            return
        with self.lock:
            self.nav.set_pose(msg.x, msg.y, msg.theta, time.monotonic())

    def on_map(self, grid) -> None:
        if grid.width == 0 or grid.height == 0:
            self.bus.bad.warning("map:empty", "ignored an empty map")
            return
        with self.lock:
            self.nav.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, time.monotonic())
            self._map_seen = True

    def on_scan(self, scan) -> None:
        try:
            angles, ranges = scan.to_polar(lidar_yaw_rad=self.args.lidar_yaw_rad, range_min_m=0.05)
        except ValueError as exc:
            self.bus.bad.warning("scan:bad", f"ignored a scan: {exc}")
            return
        with self.lock:
            self.nav.set_scan(angles, ranges, time.monotonic())

    def on_slam_status(self, msg) -> None:
        with self.lock:
            self.nav.set_slam_state(msg.state, time.monotonic())

    def on_goal(self, goal) -> None:
        with self.lock:
            self.nav.set_goal(goal.x, goal.y, time.monotonic(), getattr(goal, "theta", None))
            self._goal_stamp = getattr(goal, "stamp", None)  # sender's clock [s], or None
            state, message = self.nav.state, self.nav.message
        if state == "no_path":  # refused (non-finite): the next step publishes the status
            log.warning("goal refused: %s", message)
            return
        log.info("goal (%.4g, %.4g) received", goal.x, goal.y)

    def on_cancel(self, _payload: bytes) -> None:
        with self.lock:
            canceled = self.nav.cancel(time.monotonic())
        if canceled:
            log.info("navigation canceled by request")

    def on_cmd_vel(self, twist) -> None:
        if twist.source != "teleop":
            return
        with self.lock:
            if self._goal_stamp is not None and 0.0 < self._goal_stamp - twist.stamp < STALE_TELEOP_WINDOW_S:
                # sent just BEFORE the goal (e.g. the TUI's stop when a goal is clicked while
                # driving): different keys are not ordered on the bus, so it may arrive after it
                return
            canceled = self.nav.teleop_override(time.monotonic())
        if canceled:
            log.info("manual override: teleop Twist received, navigation canceled")

    def on_config_change(self, values: dict) -> None:
        from services.config import ConfigError

        try:
            options = options_from_config(values)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        with self.lock:
            self.nav.set_options(options)

    # -- main loop -----------------------------------------------------------------------------
    def publish_status(self, status: dict | None = None, version: int | None = None) -> None:
        from schemas import NavStatus

        if status is None:
            with self.lock:
                status, version = self.nav.status(), self.nav.status_version
        self.status_pub.put(NavStatus(stamp=time.time(), **status))
        self._last_status = time.monotonic()
        self._sent_version = version
        self._sent_state = status["state"]

    def fetch_map(self) -> None:
        """Latched map for a late joiner (SLAM or sim published it before we started)."""
        from schemas import OccupancyGrid

        grid = self.bus.get_latest(self.args.map_key, OccupancyGrid, timeout_s=1.0)
        if grid is not None:
            self.on_map(grid)

    def step(self) -> None:
        from schemas import Path, Twist, keys

        with self.lock:
            out = self.nav.update(time.monotonic())
            status = self.nav.status()
            version = self.nav.status_version
        # changed since the last NavStatus sent: in this update, or by a goal / cancel / teleop
        # callback between two updates (those change the state outside update())
        changed = version != self._sent_version
        state_before = self._sent_state
        stamp = time.time()
        if out.cmd is not None:
            vx, vy, wz = out.cmd
            self.bus.publish(self.args.cmd_vel_key, Twist(stamp=stamp, vx=vx, vy=vy, wz=wz, source="planner"))
            self.commands += 1
            self._moving = (vx, vy, wz) != (0.0, 0.0, 0.0)
        if out.decomposition is not None:
            self.cells_pub.put(out.decomposition.to_cell_grid(stamp))
        if out.plan is not None:
            p = out.plan
            self.path_pub.put(Path(stamp=stamp, points=p.points, length_m=p.length_m, cells=len(p.cells),
                                   plan_ms=p.plan_ms, heuristic=p.heuristic))
        if changed:
            if status["state"] != state_before or status["state"] != "navigating":
                log.info("nav: %s - %s", status["state"], status["message"])
            if status["state"] in ("no_path", "canceled", "blocked") and state_before == "navigating":
                self.path_pub.put(Path(stamp=stamp, points=np.zeros((0, 2), np.float32)))  # no path any more
        if changed or time.monotonic() - self._last_status >= STATUS_PERIOD_S:
            self.publish_status(status, version)

    def stop_robot(self) -> None:
        from schemas import Twist, keys

        try:
            self.bus.publish(self.args.cmd_vel_key, Twist(stamp=time.time(), vx=0.0, vy=0.0, wz=0.0, source="planner"))
            self._moving = False
        except Exception as exc:  # session closing
            self.bus.bad.warning("cmd_vel:error", f"stop Twist not sent: {type(exc).__name__}: {exc}")

    def run(self) -> None:
        next_map_try = time.monotonic()
        self.publish_status()
        next_t = time.monotonic()
        while not self.stop.is_set():
            try:
                if not self._map_seen and time.monotonic() >= next_map_try:
                    next_map_try = time.monotonic() + MAP_RETRY_S
                    self.fetch_map()
            except Exception as exc:  # a bug must not kill the control loop: one line, stop the robot, go on
                self.bus.bad.warning("step:error", f"map fetch failed: {type(exc).__name__}: {exc}")
            self._safe_step()
            next_t += self.period_s
            if next_t - time.monotonic() < -1.0:  # fell far behind (a slow replan): do not try to catch up
                next_t = time.monotonic()
            self._wait_until(next_t)

    def _safe_step(self) -> None:
        try:
            self.step()
        except Exception as exc:  # a bug must not kill the control loop: one line, stop the robot, go on
            self.bus.bad.warning("step:error", f"control step failed: {type(exc).__name__}: {exc}")
            if self._moving:  # once: repeated zeros would fight teleop if the failure persists
                self.stop_robot()

    def _wait_until(self, next_t: float) -> None:
        """Sleep until the next tick, waking up earlier (and stepping) when the pose goes stale
        while the robot moves: the stop then comes ``pose_timeout_s`` after the last pose, not
        up to a control period later."""
        while not self.stop.is_set():
            with self.lock:
                deadline = self.nav.pose_deadline() if self._moving else math.inf
            wake = min(next_t, deadline + 0.002)
            if self.stop.wait(max(0.0, wake - time.monotonic())) or wake >= next_t:
                return
            self._safe_step()


def run(args: argparse.Namespace) -> int:
    from schemas import Goal, OccupancyGrid, Pose, Scan, SlamStatus, Truth, Twist, keys
    from services.bus import Bus
    from services.config import ConfigError
    from services.planner import astar, search, smooth
    from services.planner.navigator import Navigator
    from services.runtime import stop_event

    try:
        if not (math.isfinite(args.rate_hz) and 1.0 <= args.rate_hz <= 100.0):
            raise ValueError(f"--rate-hz must be within 1..100, got {args.rate_hz}")
        if args.pose_key not in (keys.POSE, keys.SIM_TRUTH):
            raise ValueError(f"--pose-key must be {keys.POSE} or {keys.SIM_TRUTH}, got {args.pose_key!r}")
        config = build_config(args)
        overrides = getattr(args, "config_overrides", None) or {}
        if overrides:
            config.apply(overrides, allow_read_only=True)  # our own --config file, at start-up
        nav = Navigator(options_from_config(config.get()))
    except (ValueError, ConfigError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE

    stop = stop_event()  # before the warm-up: a SIGTERM during it still ends in a clean exit 0
    t0 = time.perf_counter()
    astar.warm_up()  # compile / load the A* kernels before announcing ourselves
    search.warm_up()
    smooth.warm_up()
    log.info("A* kernel '%s' ready in %.2f s", astar.default_kernel(), time.perf_counter() - t0)
    with Bus.open(args, "planner", stop, announce=False) as bus:
        service = PlannerService(nav, bus, args, stop)
        config.on_change = service.on_config_change
        pose_cls = Truth if args.pose_key == keys.SIM_TRUTH else Pose
        bus.subscribe(args.pose_key, pose_cls, service.on_pose)
        bus.subscribe(args.map_key, OccupancyGrid, service.on_map)
        bus.subscribe(keys.SCAN, Scan, service.on_scan)
        bus.subscribe(keys.GOAL, Goal, service.on_goal)
        bus.subscribe(keys.SLAM_STATUS, SlamStatus, service.on_slam_status)
        bus.subscribe_raw(keys.GOAL_CANCEL, service.on_cancel)
        bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, service.on_cmd_vel)
        bus.serve_config(config)
        bus.announce()  # alive once every key above is heard (a goal sent then is not lost)
        o = nav.options
        if o.planner == "costmap":
            log.info("planner up: %s base, costmap planner (unknown %s, inflation %.2f m), robot radius %.2f m, "
                     "map '%s', pose '%s'", o.follower.kinematics, o.costmap.costmap.unknown,
                     o.costmap.costmap.inflation_radius_m, o.robot_radius_m, args.map_key, args.pose_key)
        else:
            log.info("planner up: %s base, %s A* (%d-connected), cells %.2f m, robot radius %.2f m, map '%s', "
                     "pose '%s'", o.follower.kinematics, o.heuristic, o.connectivity,
                     o.decomposition.safety_distance_m, o.robot_radius_m, args.map_key, args.pose_key)
        service.run()
    log.info("planner stopped (%d replans, %d cmd_vel published)", nav.replans, service.commands)
    return 0

