"""``lasernav explore``: autonomous map creation by frontier exploration (wiring only; the core is
explorer.py).

    lasernav explore                              # wait for `lasernav explore start` (or the TUI key)
    lasernav explore --autostart --name lab  # explore at once; SLAM saves lab.pgm + .yaml + .slam in its --maps-dir when done
    lasernav explore start --name lab --return-to-start    # verbs: ask a running service
    lasernav explore stop

- subscribes ``{ns}/map`` (OccupancyGrid, latched: fetched with a get at start), ``{ns}/pose``
  (Pose) and ``{ns}/nav/status`` (NavStatus: the planner's verdict on the goal we sent);
- publishes ``{ns}/goal`` (Goal, stamped) to the normal planner, which plans and follows (omni or
  diff: the planner's ``--kinematics``), ``{ns}/goal/cancel`` when it drops a goal without a new
  one or is stopped (the planner then halts the robot), latched ``{ns}/explore/status``
  (ExploreStatus: state, frontiers left, explored area, distance driven) on change and at 1 Hz;
- queryables ``{ns}/explore/start`` (optional JSON/msgpack map ``{"name": "lab",
  "return_to_start": true, "area": [x0, y0, x1, y1]}``; replies the status as JSON, an error
  while already exploring) and ``{ns}/explore/stop`` (cancels the goal; replies the status);
  ``{ns}/explore/config`` (strategy and cost weights, settable at run time);
- a finished exploration (``done``) with a name calls ``{ns}/slam/save`` ``{"path": name}``
  and puts the saved paths (or the error) in the status message.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from dataclasses import replace

log = logging.getLogger("lasernav.explore")
EXIT_USAGE = 2
STATUS_PERIOD_S = 1.0
MAP_RETRY_S = 2.0
VERBS = ("run", "start", "stop", "status")


def parse_area(text: str | None):
    """'x0,y0,x1,y1' -> tuple of floats (map frame, m) or None; ValueError with a readable message."""
    if text is None or text == "":
        return None
    parts = text if isinstance(text, (list, tuple)) else str(text).split(",")
    try:
        values = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values) or not (
            values[0] < values[2] and values[1] < values[3]):
        raise ValueError(f"area {text!r}: expected X0,Y0,X1,Y1 (metres, map frame) with X0 < X1 and Y0 < Y1, "
                         "e.g. 0,0,20,15")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.explore.explorer import STRATEGIES, ExplorerOptions

    d = ExplorerOptions()
    # no argparse choices: the CLI re-parses with every default suppressed (see services/cli.py)
    parser.add_argument("verb", nargs="?", default="run", metavar="{" + ",".join(VERBS) + "}",
                        help="run: the service (default); start / stop / status: ask a running service")
    g = parser.add_argument_group("explore options")
    g.add_argument("--name", default="", help="save the map under this name (SLAM writes NAME.pgm/.yaml/.slam in its --maps-dir) when done; "
                                              "'' = do not save")
    g.add_argument("--return-to-start", action="store_true", help="drive back to the start pose when done")
    g.add_argument("--area", default="", metavar="X0,Y0,X1,Y1",
                   help="explore only frontiers inside this rectangle (map frame, m)")
    g.add_argument("--autostart", action="store_true", help="(service) start exploring at once")
    g.add_argument("--strategy", choices=STRATEGIES, default=d.strategy,
                   help="tour: the first frontier of the shortest tour through the nearest ones (default); cost: path "
                        "distance against expected gain; nearest: Yamauchi's nearest frontier")
    g.add_argument("--robot-radius-m", type=float, default=d.costmap.robot_radius_m,
                   help="robot disc radius [m]: frontiers are reachable through gaps wider than the robot")
    g.add_argument("--gain-weight", type=float, default=d.gain_weight,
                   help="metres of path one m^2 of expected unknown area is worth [m/m^2]")
    g.add_argument("--stall-timeout-s", type=float, default=d.stall_timeout_s,
                   help="blacklist a frontier when the robot did not move for this long [s]")
    g.add_argument("--rate-hz", type=float, default=5.0, help="(service) decision rate [Hz]")
    g.add_argument("--timeout-s", type=float, default=5.0, help="(verbs) how long to wait for the service [s]")


def options_from_values(values: dict):
    """ExplorerOptions from config values (ValueError when invalid)."""
    from services.explore.costmap import CostmapOptions
    from services.explore.explorer import ExplorerOptions

    return ExplorerOptions(costmap=CostmapOptions(robot_radius_m=values["robot_radius_m"]),
                           strategy=values["strategy"], switch_on_vanish=values["strategy"] != "nearest",
                           gain_weight=values["gain_weight"], turn_weight_m=values["turn_weight_m"],
                           stall_timeout_s=values["stall_timeout_s"], visited_radius_m=values["visited_radius_m"],
                           return_to_start=values["return_to_start"])


def build_config(args):
    from services.config import Param, ServiceConfig
    from services.explore.explorer import STRATEGIES, ExplorerOptions

    d = ExplorerOptions()
    return ServiceConfig({
        "strategy": Param(args.strategy, str, choices=STRATEGIES, help="tour | cost | nearest (Yamauchi)"),
        "robot_radius_m": Param(args.robot_radius_m, float, min=0.0, max=2.0, help="robot disc radius [m]"),
        "gain_weight": Param(args.gain_weight, float, min=0.0, max=100.0, help="metres of path per m^2 of gain"),
        "turn_weight_m": Param(d.turn_weight_m, float, min=0.0, max=100.0, help="metres of path per rad of turn"),
        "stall_timeout_s": Param(args.stall_timeout_s, float, min=1.0, max=600.0, help="no-motion blacklist [s]"),
        "visited_radius_m": Param(d.visited_radius_m, float, min=0.05, max=10.0,
                                  help="frontiers this close to a done/blacklisted goal are not selected [m]"),
        "return_to_start": Param(bool(args.return_to_start), bool, help="drive back to the start when done"),
    })


class ExploreService:
    """Owns the Explorer; bus callbacks and the decision loop share one lock."""

    def __init__(self, explorer, bus, config, stop: threading.Event, *, name: str, area, rate_hz: float):
        from schemas import keys

        self.ex = explorer
        self.bus = bus
        self.config = config
        self.stop = stop
        self.name = name
        self.area = area
        self.period_s = 1.0 / rate_hz
        self.lock = threading.Lock()
        self.status_pub = bus.latched(keys.EXPLORE_STATUS)
        self._last_status = -math.inf
        self._sent_version = None
        self._map_seen = False
        self._save_pending = False
        self.goals_sent = 0

    # -- bus callbacks (zenoh threads) -------------------------------------------------------
    def on_pose(self, msg) -> None:
        with self.lock:
            self.ex.set_pose(msg.x, msg.y, msg.theta, time.monotonic())

    def on_map(self, grid) -> None:
        if grid.width == 0 or grid.height == 0:
            return
        with self.lock:
            self.ex.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, time.monotonic())
            self._map_seen = True

    def on_nav_status(self, status) -> None:
        goal = None if status.goal is None else (float(status.goal["x"]), float(status.goal["y"]))
        with self.lock:
            self.ex.set_nav_status(status.state, goal, time.monotonic())

    def on_config_change(self, values: dict) -> None:
        from services.config import ConfigError

        try:
            options = options_from_values(values)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        with self.lock:
            self.ex.options = replace(options, area=self.ex.options.area)

    def on_start(self, payload: bytes | None) -> bytes:
        from services.bus import decode_map

        body = decode_map(payload) if payload else {}
        name = body.get("name", self.name)
        if not isinstance(name, str):
            raise ValueError('explore/start: "name" must be a string (a map name such as "lab")')
        rts = body.get("return_to_start", self.config["return_to_start"])
        if not isinstance(rts, bool):
            raise ValueError('explore/start: "return_to_start" must be true or false')
        area = parse_area(body["area"]) if body.get("area") not in (None, "", []) else self.area
        with self.lock:
            if self.ex.state in ("exploring", "returning"):
                raise ValueError("explore/start: already exploring; stop it first (`lasernav explore stop`)")
            self.ex.options = replace(self.ex.options, return_to_start=rts, area=area)
            self.name = name
            self.ex.start(time.monotonic())
            status = self.ex.status()
        log.info("exploration started%s%s", f", map name '{name}'" if name else "",
                 f", area {area}" if area else "")
        return json.dumps(status).encode()

    def on_stop(self, _payload: bytes | None) -> bytes:
        from schemas import keys
        from services.tools.cancel import cancel_payload

        with self.lock:
            stopped = self.ex.stop(time.monotonic())
            status = self.ex.status()
        if stopped:
            self.bus.publish(keys.GOAL_CANCEL, cancel_payload())
            log.info("exploration stopped by request: goal canceled")
        return json.dumps(status).encode()

    # -- loop --------------------------------------------------------------------------------
    def publish_status(self, status: dict, version: int) -> None:
        from schemas import ExploreStatus

        self.status_pub.put(ExploreStatus(stamp=time.time(), **status))
        self._last_status = time.monotonic()
        self._sent_version = version

    def save_map(self) -> str:
        """Ask SLAM to save the map under ``self.name``; a one-line result for the status."""
        import json as _json

        replies = self.bus.query("slam/save", _json.dumps({"path": self.name}).encode(), timeout_s=10.0)
        if not replies:
            return f"map not saved: no reply from slam on {self.bus.key('slam/save')} (is slam running?)"
        reply = replies[0]
        try:
            body = _json.loads(reply.payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            body = {}
        if not reply.ok:
            return f"map not saved: {body.get('error', reply.payload[:200])}"
        return f"map saved: {body.get('yaml', '?')}"

    def step(self) -> None:
        from schemas import Goal, keys
        from services.tools.cancel import cancel_payload

        with self.lock:
            out = self.ex.update(time.monotonic())
            if out.finished and self.name:
                self._save_pending = True
        if out.goal is not None:
            self.bus.publish(keys.GOAL, Goal(x=out.goal[0], y=out.goal[1], stamp=time.time()))
            self.goals_sent += 1
            log.info("goal (%.2f, %.2f): %s", out.goal[0], out.goal[1], self.ex.message)
        elif out.cancel:
            self.bus.publish(keys.GOAL_CANCEL, cancel_payload())
        if out.finished:
            log.info("exploration finished: %s", self.ex.message)
        if self._save_pending:
            self._save_pending = False
            note = self.save_map()
            log.info("%s", note)
            with self.lock:
                self.ex.message = f"{self.ex.message}; {note}"
                self.ex.status_version += 1
        with self.lock:
            status, version = self.ex.status(), self.ex.status_version
        if version != self._sent_version or time.monotonic() - self._last_status >= STATUS_PERIOD_S:
            self.publish_status(status, version)

    def fetch_map(self) -> None:
        from schemas import OccupancyGrid, keys

        grid = self.bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=1.0)
        if grid is not None:
            self.on_map(grid)

    def run(self) -> None:
        next_map_try = time.monotonic()
        next_t = time.monotonic()
        while not self.stop.is_set():
            try:
                if not self._map_seen and time.monotonic() >= next_map_try:
                    next_map_try = time.monotonic() + MAP_RETRY_S
                    self.fetch_map()
                self.step()
            except Exception as exc:  # a bug must not kill the loop: one line, go on
                self.bus.bad.warning("step:error", f"explore step failed: {type(exc).__name__}: {exc}")
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < -1.0:
                next_t = time.monotonic()
                delay = 0.0
            self.stop.wait(max(0.0, delay))


def run_verb(args: argparse.Namespace) -> int:
    """``lasernav explore start|stop|status``: one query to the running service, print the reply."""
    from schemas import ExploreStatus, keys
    from services import runtime
    from services.tools.common import open_tool_bus

    stop = runtime.stop_event()
    with open_tool_bus(args, f"explore-{args.verb}", stop) as bus:
        if args.verb == "status":
            status = bus.get_latest(keys.EXPLORE_STATUS, ExploreStatus, timeout_s=args.timeout_s)
            if status is None:
                sys.stderr.write(f"lasernav explore status: no status on {bus.key(keys.EXPLORE_STATUS)}; "
                                 "is `lasernav explore` running?\n")
                return 1
            print(json.dumps({k: v for k, v in status.__dict__.items()}), flush=True)
            return 0
        payload = None
        if args.verb == "start":
            body = {"name": args.name, "return_to_start": bool(args.return_to_start)}
            if args.area:
                body["area"] = list(parse_area(args.area))
            payload = json.dumps(body).encode()
        key = keys.EXPLORE_START if args.verb == "start" else keys.EXPLORE_STOP
        deadline = time.monotonic() + args.timeout_s
        replies = []
        while not replies and time.monotonic() < deadline and not stop.is_set():
            replies = bus.query(key, payload, timeout_s=min(2.0, max(0.2, deadline - time.monotonic())))
        if not replies:
            sys.stderr.write(f"lasernav explore {args.verb}: no reply on {bus.key(key)} within {args.timeout_s:g} s; "
                             "is `lasernav explore` running in this namespace?\n")
            return 1
        reply = replies[0]
        text = reply.payload.decode("utf-8", errors="replace")
        if not reply.ok:
            try:
                text = json.loads(text).get("error", text)
            except ValueError:
                pass
            sys.stderr.write(f"lasernav explore {args.verb}: {text}\n")
            return 1
        print(text, flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    from schemas import NavStatus, OccupancyGrid, Pose, keys
    from services.bus import Bus
    from services.config import ConfigError
    from services.explore.costmap import warm_up
    from services.explore.tour import warm_up as warm_up_tour
    from services.explore.explorer import Explorer
    from services.runtime import stop_event

    try:
        if args.verb not in VERBS:
            raise ValueError(f"lasernav explore: unknown verb {args.verb!r}; use one of {', '.join(VERBS)}")
        area = parse_area(args.area)
        if args.verb != "run":
            return run_verb(args)
        if not (math.isfinite(args.rate_hz) and 0.5 <= args.rate_hz <= 50.0):
            raise ValueError(f"--rate-hz must be within 0.5..50, got {args.rate_hz}")
        config = build_config(args)
        overrides = getattr(args, "config_overrides", None) or {}
        if overrides:
            config.apply(overrides)
        options = replace(options_from_values(config.get()), area=area)
    except (ValueError, ConfigError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE

    stop = stop_event()
    warm_up()  # compile / load the Dijkstra kernels before announcing ourselves
    warm_up_tour()
    with Bus.open(args, "explore", stop, announce=False) as bus:
        service = ExploreService(Explorer(options), bus, config, stop, name=args.name, area=area,
                                 rate_hz=args.rate_hz)
        config.on_change = service.on_config_change
        bus.subscribe(keys.POSE, Pose, service.on_pose)
        bus.subscribe(keys.MAP, OccupancyGrid, service.on_map)
        bus.subscribe(keys.NAV_STATUS, NavStatus, service.on_nav_status)
        bus.queryable(keys.EXPLORE_START, service.on_start)
        bus.queryable(keys.EXPLORE_STOP, service.on_stop)
        bus.serve_config(config)
        bus.announce()  # alive once every key above is heard
        log.info("explore up: strategy %s, robot radius %.2f m%s", options.strategy,
                 options.costmap.robot_radius_m, ", starting now" if args.autostart else
                 f"; start with `lasernav explore start` (or a get on {bus.key(keys.EXPLORE_START)})")
        if args.autostart:
            service.on_start(None)
        service.run()
    log.info("explore stopped (%d goals sent)", service.goals_sent)
    return 0
