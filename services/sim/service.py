"""``lasernav sim``: the simulated robot (omni or diff base + A1M8) on a map, over the bus.

    lasernav sim                                   # bundled generic map, its start pose
    lasernav sim --map maps/maze.yaml --start 1.5,1.5,0 --kinematics diff --speed 5

Bus wiring only (the physics and the scan model are in world.py / scan_model.py):
- subscribes ``{ns}/cmd_vel`` (Twist, robot frame); the deadman stops the robot 0.5 s of
  SIM time after the last one;
- publishes ``{ns}/scan`` (Scan, source "sim", one per revolution at ``--rate-hz`` of sim
  time, ``scan_time`` = 1 / rate) and ``{ns}/sim/truth`` (Truth at ``--truth-hz`` of sim
  time; velocities robot frame, achieved, not commanded); with ``--no-scan`` truth only (an
  A1M8 driver publishes the scans, e.g. reading ``a1m8-emulator --pose-key sim/truth``);
- latched ``{ns}/sim/map``: the true map as an OccupancyGrid (ground truth for UIs);
- queryable ``{ns}/sim/config`` (speed, rates, limits, radius, kinematics, noise; settable
  at run time) and ``{ns}/sim/pose`` (get -> JSON pose; get with ``{"x", "y", "theta"}`` ->
  teleport, error reply if that pose is not free);
- liveliness token ``{ns}/alive/sim``.

Time: sim time advances at ``speed`` x wall time. Message stamps are
``wall epoch at start + sim time`` (so at speed 1 they are ordinary epoch stamps). If the
process cannot keep up (very high speed), sim time is re-anchored and a warning logged, so
every revolution is still computed by the same scan model (statistics do not depend on
speed).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import threading
import time
from dataclasses import replace

from services.sim.kinematics import KINEMATICS
from services.sim.params import OPTIONS  # noqa: F401 - ranges of every option (the CLI checks them)

log = logging.getLogger("lasernav.sim")
EXIT_USAGE = 2
MAX_LAG_WALL_S = 1.0  # behind by more than this -> re-anchor sim time
MAX_LOCK_HOLD_S = 0.05  # longest stretch of simulation work per lock hold [s, wall]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("simulator options")
    g.add_argument("--map", default="generic",
                   help="map: a bundled name (generic, maze, complex), a map_server .yaml or a bare .png/.pgm")
    g.add_argument("--start", default=None, metavar="X,Y[,THETA]",
                   help="start pose in the map frame [m, m, rad]; default: the bundled map's start, "
                        "or the most open point of a user map")
    g.add_argument("--kinematics", choices=KINEMATICS, default="omni",
                   help="omni: vx, vy, wz (the thesis's base); diff: vx, wz")
    g.add_argument("--speed", type=float, default=1.0, help="sim time / wall time (10 = ten times faster)")
    g.add_argument("--rate-hz", type=float, default=7.0, help="lidar revolutions per second of sim time [Hz]")
    g.add_argument("--truth-hz", type=float, default=30.0, help="ground-truth publishing rate, sim time [Hz]")
    g.add_argument("--seed", type=int, default=0, help="random seed of the scan model")
    g.add_argument("--robot-radius-m", type=float, default=0.2, help="collision radius of the robot [m]")
    g.add_argument("--max-vx-mps", "--max-vx", dest="max_vx_mps", type=float, default=0.5, help="|vx| limit [m/s]")
    g.add_argument("--max-vy-mps", "--max-vy", dest="max_vy_mps", type=float, default=0.5,
                   help="|vy| limit [m/s] (omni)")
    g.add_argument("--max-wz-radps", "--max-wz", dest="max_wz_radps", type=float, default=1.5,
                   help="|wz| limit [rad/s]")
    g.add_argument("--deadman-s", type=float, default=0.5, help="stop after this long without cmd_vel [s, sim time]")
    g.add_argument("--physics-hz", type=float, default=50.0, help="integration rate, >= 50 [Hz, sim time]")
    g.add_argument("--noise-std-m", type=float, default=0.005, help="constant part of the range noise std [m]")
    g.add_argument("--noise-std-frac", type=float, default=0.005,
                   help="range-proportional part of the range noise std [fraction of range]")
    g.add_argument("--lidar-yaw-rad", type=float, default=0.0, help="lidar front vs robot +x, CCW [rad]")
    g.add_argument("--yield-to", default=None, metavar="SERVICE",
                   help="publish no scans and no truth while SERVICE's liveliness token is present "
                        "(compose: a1m8, so the lidar profile replaces the simulator)")
    g.add_argument("--no-scan", action="store_true",
                   help="publish no scans, truth only: an A1M8 driver is the lidar (e.g. `lasernav a1m8` reading "
                        "`lasernav a1m8-emulator --pose-key sim/truth`, which follows this robot)")


def parse_pose(text: str) -> tuple[float, float, float]:
    """'x,y[,theta]' -> floats; ValueError with a readable message."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"--start {text!r}: expected X,Y or X,Y,THETA (metres, radians), e.g. 2.0,1.5,0")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--start {text!r}: expected numbers, e.g. 2.0,1.5,0") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"--start {text!r}: values must be finite")
    if len(values) == 2:
        values.append(0.0)
    return values[0], values[1], values[2]


def default_start(map_image, map_path: str) -> tuple[float, float, float]:
    """The bundled map's start, else the free pixel farthest from any obstacle."""
    from services.maps.start_pose import free_start_pose

    return free_start_pose(map_image, map_path)


def build_config(args, sim_options, scan_options):
    """The ``sim/config`` parameters: services/sim/params.py specs, defaults = the values started with."""
    from services.config import ServiceConfig
    from services.sim.params import LIVE, OPTIONS

    current = {"speed": args.speed, "rate_hz": scan_options.rate_hz, "truth_hz": args.truth_hz,
               "kinematics": sim_options.kinematics, "robot_radius_m": sim_options.robot_radius_m,
               "max_vx_mps": sim_options.max_vx_mps, "max_vy_mps": sim_options.max_vy_mps,
               "max_wz_radps": sim_options.max_wz_radps, "deadman_s": sim_options.deadman_s,
               "noise_std_m": scan_options.noise_std_m, "noise_std_frac": scan_options.noise_std_frac,
               "dropout_prob": scan_options.dropout_prob}
    return ServiceConfig({name: OPTIONS[name].with_default(current[name]) for name in LIVE})


class SimService:
    """Owns the World; all access under one lock (zenoh callbacks run on other threads)."""

    def __init__(self, world, bus, config, stop: threading.Event):
        self.world = world
        self.bus = bus
        self.config = config
        self.stop = stop
        self.lock = threading.Lock()
        self.speed = float(config["speed"])
        self.rate_hz = float(config["rate_hz"])
        self.truth_hz = float(config["truth_hz"])
        self.epoch0 = time.time()
        self._anchor_wall = time.monotonic()
        self._anchor_sim = 0.0
        self.scan_seq = 0
        self.commands = 0
        self.yielding = False  # --yield-to SERVICE is alive: the real sensor speaks, we stay quiet
        self.publish_scans = True  # False with --no-scan: an A1M8 driver publishes the scans

    # -- time ------------------------------------------------------------------------------
    def sim_now(self) -> float:
        return self._anchor_sim + (time.monotonic() - self._anchor_wall) * self.speed

    def _reanchor(self, sim_time: float) -> None:
        self._anchor_wall = time.monotonic()
        self._anchor_sim = sim_time

    def _advance_to(self, sim_t: float) -> None:
        """Step the world up to sim time ``sim_t`` (lock held)."""
        dt = sim_t - self.world.time_s
        if dt > 1e-9:
            self.world.step(dt)

    # -- bus callbacks ---------------------------------------------------------------------
    def on_cmd_vel(self, msg) -> None:
        with self.lock:
            self._advance_to(self.sim_now())
            if not self.world.command(msg.vx, msg.vy, msg.wz):
                self.bus.bad.warning("cmd_vel:nonfinite", "ignored a Twist with non-finite values")
                return
            self.commands += 1

    def on_config_change(self, values: dict) -> None:
        from services.config import ConfigError

        with self.lock:
            try:
                sim_opts = replace(self.world.options, kinematics=values["kinematics"],
                                   robot_radius_m=values["robot_radius_m"], max_vx_mps=values["max_vx_mps"],
                                   max_vy_mps=values["max_vy_mps"], max_wz_radps=values["max_wz_radps"],
                                   deadman_s=values["deadman_s"])
                scan_opts = replace(self.world.scan_model.options, rate_hz=values["rate_hz"],
                                    noise_std_m=values["noise_std_m"], noise_std_frac=values["noise_std_frac"],
                                    dropout_prob=values["dropout_prob"])
            except ValueError as exc:
                raise ConfigError(str(exc)) from exc
            self._advance_to(self.sim_now())
            self._reanchor(self.world.time_s)
            self.world.set_options(sim_opts)
            self.world.scan_model.options = scan_opts
            self.speed = float(values["speed"])
            self.rate_hz = float(values["rate_hz"])
            self.truth_hz = float(values["truth_hz"])

    def on_pose_query(self, payload: bytes | None) -> bytes:
        from services.bus import decode_map
        from services.sim.world import StartPoseError

        with self.lock:
            if payload:
                body = decode_map(payload)
                try:
                    x, y = float(body["x"]), float(body["y"])
                    theta = float(body.get("theta", self.world.pose[2]))
                except (KeyError, TypeError, ValueError) as exc:
                    raise ValueError(f"sim/pose: need numbers x, y (and optional theta): {exc}") from exc
                try:
                    self.world.set_pose(x, y, theta)
                except StartPoseError as exc:
                    raise ValueError(str(exc)) from exc
                log.info("teleported to (%.2f, %.2f, %.2f)", x, y, theta)
            x, y, theta = self.world.pose
            return json.dumps({"x": x, "y": y, "theta": theta, "time_s": self.world.time_s}).encode()

    def watch_yield(self, name: str):
        """Liveliness callback for --yield-to NAME: quiet while NAME is alive (one log line per change)."""
        def on_alive(service: str, alive: bool) -> None:
            if service != name or alive == self.yielding:
                return
            self.yielding = alive
            log.info("%s is %s: %s scans and truth", name, "alive" if alive else "gone",
                     "pausing" if alive else "resuming")

        return on_alive

    # -- main loop -------------------------------------------------------------------------
    def publish_truth(self) -> None:
        from schemas import Truth, keys

        if self.yielding:
            return
        x, y, theta = self.world.pose
        vx, vy, wz = self.world.velocity
        self.bus.publish(keys.SIM_TRUTH, Truth(stamp=self.epoch0 + self.world.time_s, x=x, y=y, theta=theta,
                                               vx=vx, vy=vy, wz=wz, collisions=self.world.collisions))

    def publish_scan(self) -> None:
        from schemas import Scan, keys

        if self.yielding or not self.publish_scans:
            return
        angles, ranges, quality = self.world.scan()
        opts = self.world.scan_model.options
        scan = Scan.from_polar(angles, ranges, stamp=self.epoch0 + self.world.time_s, seq=self.scan_seq, source="sim",
                               scan_time=1.0 / self.rate_hz, quality=quality, lidar_yaw_rad=opts.lidar_yaw_rad)
        self.scan_seq += 1
        self.bus.publish(keys.SCAN, scan)

    def run(self) -> None:
        next_scan = next_truth = 0.0
        with self.lock:
            self._reanchor(0.0)
        while not self.stop.is_set():
            with self.lock:
                now = self.sim_now()
                lag_wall = (now - min(next_scan, next_truth)) / self.speed
                if lag_wall > MAX_LAG_WALL_S:
                    log.warning("simulation %.1f s (wall) behind at speed %g; skipping ahead", lag_wall, self.speed)
                    self.bus.bad.warning("lag", "cannot keep up with --speed; sim time re-anchored")
                    self._reanchor(min(next_scan, next_truth))
                    now = self.sim_now()
                # handle due events in time order, stepping the world exactly to each; at most
                # MAX_LOCK_HOLD_S of work per pass, so bus callbacks (a config patch) never wait long
                budget_end = time.monotonic() + MAX_LOCK_HOLD_S
                while min(next_scan, next_truth) <= now and not self.stop.is_set() \
                        and time.monotonic() < budget_end:
                    if next_truth <= next_scan:
                        self._advance_to(next_truth)
                        self.publish_truth()
                        next_truth += 1.0 / self.truth_hz
                    else:
                        self._advance_to(next_scan)
                        self.publish_scan()
                        next_scan += 1.0 / self.rate_hz
                self._advance_to(min(now, next_scan, next_truth))
                wait_wall = (min(next_scan, next_truth) - self.sim_now()) / self.speed
            self.stop.wait(max(0.0, min(wait_wall, 0.05)))


def run(args: argparse.Namespace) -> int:
    from schemas import Twist, keys
    from services.bus import Bus
    from services.config import ConfigError
    from services.runtime import stop_event
    from services.maps.map_io import MapError, load_map, resolve_map_argument
    from services.sim.scan_model import ScanModelOptions
    from services.sim.world import SimOptions, StartPoseError, World

    try:
        map_path = resolve_map_argument(args.map)
        map_image = load_map(map_path)
    except MapError as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    try:
        start = parse_pose(args.start) if args.start else default_start(map_image, map_path)
        sim_options = SimOptions(kinematics=args.kinematics, robot_radius_m=args.robot_radius_m,
                                 max_vx_mps=args.max_vx_mps, max_vy_mps=args.max_vy_mps,
                                 max_wz_radps=args.max_wz_radps, deadman_s=args.deadman_s,
                                 physics_hz=args.physics_hz)
        scan_options = ScanModelOptions(rate_hz=args.rate_hz, noise_std_m=args.noise_std_m,
                                        noise_std_frac=args.noise_std_frac, lidar_yaw_rad=args.lidar_yaw_rad)
        if not (math.isfinite(args.speed) and args.speed > 0):
            raise ValueError(f"--speed must be > 0, got {args.speed}")
        if not (math.isfinite(args.truth_hz) and args.truth_hz >= 20.0):
            raise ValueError(f"--truth-hz must be >= 20, got {args.truth_hz}")
        if args.seed < 0:  # numpy's own message would not name the flag
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        world = World(map_image, start, sim_options, scan_options, seed=args.seed)
        config = build_config(args, sim_options, scan_options)
        overrides = getattr(args, "config_overrides", None) or {}
        if overrides:
            config.apply(overrides, allow_read_only=True)  # our own --config file, at start-up
    except StartPoseError as exc:
        log.error("map '%s': %s", map_image.name, exc)
        return EXIT_USAGE
    except (ValueError, ConfigError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE

    stop = stop_event()
    with Bus.open(args, "sim", stop, announce=False) as bus:
        service = SimService(world, bus, config, stop)
        service.publish_scans = not getattr(args, "no_scan", False)
        if overrides:
            service.on_config_change(config.get())
        config.on_change = service.on_config_change
        bus.subscribe(keys.CMD_VEL, Twist, service.on_cmd_vel)
        if args.yield_to:
            bus.watch_alive(service.watch_yield(args.yield_to))
        bus.serve_config(config)
        bus.queryable("sim/pose", service.on_pose_query)
        bus.latched("sim/map").put(map_image.to_occupancy_grid(stamp=service.epoch0))
        bus.announce()  # alive once every key above is heard and the map is served
        log.info("sim on map '%s' (%.1f x %.1f m, %s), start (%.2f, %.2f, %.2f), %s base, speed %g, scans %g Hz",
                 map_image.name, map_image.width_m, map_image.height_m, map_path, *world.pose,
                 world.options.kinematics, service.speed, service.rate_hz)
        if not service.publish_scans:
            log.info("--no-scan: publishing truth only; the scans come from an A1M8 driver")
        service.run()
    log.info("sim stopped after %.1f s sim time, %d scans, %d collisions", world.time_s, service.scan_seq,
             world.collisions)
    return 0
