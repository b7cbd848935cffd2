"""``lasernav slam``: lidar-only SLAM over the bus (wiring only; the core is services/slam/slam.py).

    lasernav slam                                    # fast matcher, start at (0, 0, 0)
    lasernav slam --initial-pose 2,2,0 --matcher bruteforce --x-var-cells 2 --range-x-cells 20

- subscribes ``{ns}/scan`` (Scan); scans are processed in a worker thread, newest wins:
  a scan that arrives while the previous one is still waiting is dropped and counted;
- optionally ``{ns}/odom`` (``--motion-prior odom``; Odometry of a base with encoders): the
  odometry pose difference since the previous scan is the match's prior, with its std from the
  message's covariance difference when given (else the core's ``prior_sigma_*`` model);
  ``{ns}/cmd_vel`` (``--motion-prior cmd_vel``): the last Twist integrated over the scan
  interval; ``auto``: odom while it is fresh (< 0.5 s), else cmd_vel; none: constant velocity;
- publishes ``{ns}/pose`` (Pose) for every scan: status ``matched`` / ``rejected`` / ``lost``
  after a match, ``predicted`` (the motion prior only) for a skipped scan, whose prior the core
  carries into the next update;
- loop closure (``--no-loop-closure`` to turn off) runs in the core's worker thread; the map
  published after a closure is the one re-rendered from the optimised key frames;
- latched ``{ns}/map`` (OccupancyGrid of the known bounding box, zlib when large) at most
  ``--map-rate-hz`` (<= 2 Hz);
- queryables ``{ns}/slam/save`` (payload ``{"path": "maps/mine"}`` -> writes mine.pgm +
  mine.yaml, replies their paths as JSON), ``{ns}/slam/reset`` (optional payload
  ``{"x", "y", "theta"}``: the new initial pose) and ``{ns}/slam/config`` (every
  SlamOptions field; map-shape fields - resolution, size, update model - apply at reset);
- a scan with too few valid returns is skipped with one (rate-limited) log line; pose and map
  stay as they were.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
import time
from dataclasses import fields, replace

import numpy as np

from services.slam.options import GRID_UPDATES, MATCHERS, REFINES, ROBUST_KERNELS, SlamOptions, SlamOptionsError
from services.slam.params import OPTIONS  # noqa: F401 - ranges of every option (the CLI checks them)

log = logging.getLogger("lasernav.slam")
EXIT_USAGE = 2
MAX_MAP_RATE_HZ = 2.0
_CHOICES = {"matcher": MATCHERS, "refine": REFINES, "grid_update": GRID_UPDATES, "loop_robust_kernel": ROBUST_KERNELS, "loop_matcher": ("bnb", "correlative")}
MOTION_PRIORS = ("none", "cmd_vel", "odom", "auto")
ODOM_FRESH_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.logs.replay import add_replay_arguments  # `slam --replay FILE`: offline, no bus

    add_replay_arguments(parser)
    d = SlamOptions()
    g = parser.add_argument_group("slam options")
    g.add_argument("--initial-pose", default=None, metavar="X,Y[,THETA]",
                   help="pose of the first scan in the map frame [m, m, rad] (default 0,0,0); with --load, "
                        "--localize or an autosave: where to look first")
    g.add_argument("--resolution-m", type=float, default=d.resolution_m, help=f"cell size [m] (default {d.resolution_m})")
    g.add_argument("--matcher", choices=MATCHERS, default=d.matcher,
                   help="fast: multi-resolution correlative search + Levenberg-Marquardt; "
                        "bruteforce: the thesis's exhaustive window (default fast)")
    g.add_argument("--refine", choices=REFINES, default=d.refine,
                   help="Levenberg-Marquardt refinement: auto (fast only), lm, none")
    for name, unit in (("x_var_cells", "cells"), ("y_var_cells", "cells"), ("angle_var_deg", "deg"),
                       ("range_x_cells", "cells"), ("range_y_cells", "cells"), ("range_angle_deg", "deg")):
        default = getattr(d, name)
        g.add_argument("--" + name.replace("_", "-"), type=type(default), default=default,
                       help=f"bruteforce (thesis table 4.1) {name.split('_')[0]} "
                            f"{'step' if '_var' in name else 'window width'} [{unit}] (default {default})")
    g.add_argument("--search-linear-m", type=float, default=d.search_linear_m,
                   help=f"fast: +- translation search window [m] (default {d.search_linear_m})")
    g.add_argument("--search-angular-deg", type=float, default=math.degrees(d.search_angular_rad),
                   help=f"fast: +- rotation search window [deg] (default {math.degrees(d.search_angular_rad):g})")
    g.add_argument("--grid-update", choices=GRID_UPDATES, default=d.grid_update,
                   help="occupancy update: logodds, or the thesis's weighted update with --w (default logodds)")
    g.add_argument("--w", type=float, default=d.w,
                   help=f"weighted update: weight of a cell's previous value, 0..1 (default {d.w})")
    g.add_argument("--ignore-human", action="store_true",
                   help="ignore an angular sector of the scan (the person carrying the lidar)")
    g.add_argument("--ignore-human-center-deg", type=float, default=math.degrees(d.ignore_human_center_rad),
                   help="centre of the ignored sector, robot frame CCW [deg] (default 180 = behind)")
    g.add_argument("--ignore-human-width-deg", type=float, default=math.degrees(d.ignore_human_width_rad),
                   help="full width of the ignored sector [deg] (default 60)")
    g.add_argument("--no-return-free-m", type=float, default=d.no_return_free_m,
                   help="mark free space this far along no-return beams [m] (default 0 = off)")
    g.add_argument("--range-min-m", type=float, default=d.range_min_m, help=f"closer returns are invalid [m] (default {d.range_min_m})")
    g.add_argument("--range-max-m", type=float, default=d.range_max_m,
                   help=f"farther returns count as no return [m] (default {d.range_max_m})")
    g.add_argument("--map-size-m", type=float, default=d.initial_size_m,
                   help=f"side of the initial map allocation [m] (default {d.initial_size_m:g}); grows as needed")
    g.add_argument("--fixed-size", action="store_true", help="never grow the map beyond --map-size-m")
    g.add_argument("--map-rate-hz", type=float, default=MAX_MAP_RATE_HZ,
                   help="map publishing rate, at most 2 [Hz] (default 2)")
    g.add_argument("--motion-prior", choices=MOTION_PRIORS, default="none",
                   help="prior for the match: none (constant velocity), cmd_vel (integrated Twist), "
                        "odom (the odom key's pose differences) or auto (odom when fresh, else cmd_vel)")
    g.add_argument("--lidar-yaw-rad", type=float, default=0.0, help="lidar front vs robot +x, CCW [rad]")
    g.add_argument("--lidar-x-m", type=float, default=0.0, help="lidar position ahead of the robot centre [m]")
    g.add_argument("--lidar-y-m", type=float, default=0.0, help="lidar position left of the robot centre [m]")
    g.add_argument("--fov-center-deg", type=float, default=0.0,
                   help="centre of the usable field of view, lidar frame CCW [deg] (default 0 = its front)")
    g.add_argument("--fov-width-deg", type=float, default=360.0,
                   help="width of the usable field of view [deg] (default 360 = every beam); "
                        "beams outside (a blocked sector) are dropped")
    g.add_argument("--no-loop-closure", action="store_true", help="front end only: no pose graph / loop closure")
    g.add_argument("--max-grid-cells", type=int, default=d.max_grid_cells,
                   help=f"the map may not grow beyond this many cells (default {d.max_grid_cells}: "
                        f"300 m x 300 m at 5 cm, ~470 MB); a diverging run stops there with a clear log line")
    from services.slam import session

    session.add_arguments(parser.add_argument_group("maps, autosave and localization"))


def parse_pose(text: str) -> tuple[float, float, float]:
    """'x,y[,theta]' -> floats; ValueError with a readable message."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--initial-pose {text!r}: expected X,Y or X,Y,THETA (finite metres, radians), e.g. 2,1.5,0")
    if len(values) == 2:
        values.append(0.0)
    return values[0], values[1], values[2]


def options_from_args(args: argparse.Namespace) -> SlamOptions:
    """SlamOptions from the flags (raises SlamOptionsError / ValueError)."""
    x, y, theta = parse_pose(args.initial_pose) if args.initial_pose is not None else (0.0, 0.0, 0.0)
    if not (0 < args.map_rate_hz <= MAX_MAP_RATE_HZ):
        raise ValueError(f"--map-rate-hz must be in (0, {MAX_MAP_RATE_HZ:g}], got {args.map_rate_hz}")
    return SlamOptions(
        resolution_m=args.resolution_m, initial_size_m=args.map_size_m, grow=not args.fixed_size,
        grid_update=args.grid_update, w=args.w, no_return_free_m=args.no_return_free_m,
        range_min_m=args.range_min_m, range_max_m=args.range_max_m, ignore_human=args.ignore_human,
        ignore_human_center_rad=math.radians(args.ignore_human_center_deg),
        ignore_human_width_rad=math.radians(args.ignore_human_width_deg), matcher=args.matcher,
        refine=args.refine, x_var_cells=args.x_var_cells, y_var_cells=args.y_var_cells,
        angle_var_deg=args.angle_var_deg, range_x_cells=args.range_x_cells, range_y_cells=args.range_y_cells,
        range_angle_deg=args.range_angle_deg, search_linear_m=args.search_linear_m,
        search_angular_rad=math.radians(args.search_angular_deg), initial_x_m=x, initial_y_m=y,
        initial_theta_rad=theta, lidar_x_m=args.lidar_x_m, lidar_y_m=args.lidar_y_m, lidar_yaw_rad=args.lidar_yaw_rad,
        fov_center_rad=math.radians(args.fov_center_deg), fov_width_rad=math.radians(args.fov_width_deg),
        loop_closure=not args.no_loop_closure, max_grid_cells=args.max_grid_cells)


def build_config(options: SlamOptions):
    """A ServiceConfig with one parameter per SlamOptions field (same names and units; ranges in params.py)."""
    from services.config import ServiceConfig
    from services.slam.params import field_param

    return ServiceConfig({f.name: field_param(f.name, getattr(options, f.name)) for f in fields(SlamOptions)})


class SlamService:
    """Scan slot + worker thread around one Slam; every Slam access holds ``lock``."""

    def __init__(self, slam, bus, stop: threading.Event, *, map_rate_hz: float, lidar_yaw_rad: float,
                 motion_prior: str, localizer=None, maps_dir: str = "maps") -> None:
        from services.slam.localizer import Localizer

        self.slam = slam
        self.localizer = localizer or Localizer(slam, "mapping")   # tracking state, relocalization
        self.maps_dir = maps_dir
        self._status_sent = None
        self._last_status_t = -1e9
        self.bus = bus
        self.stop = stop
        self.lock = threading.Lock()
        self.map_period_s = 1.0 / map_rate_hz
        self.lidar_yaw_rad = lidar_yaw_rad
        self.motion_prior = motion_prior
        self.use_cmd_vel = motion_prior in ("cmd_vel", "auto")
        self.use_odom = motion_prior in ("odom", "auto")
        self._odom = None           # (Odometry, monotonic time received)
        self._odom_at_last = None   # the Odometry used at the previous scan
        self._slot = None
        self._slot_cv = threading.Condition()
        self.received = 0
        self.dropped = 0
        self.processed = 0
        self.skipped = 0
        self._twist = None          # (Twist, monotonic time received)
        self._last_stamp = None
        self._last_map_t = -1e9
        self._map_dirty = False
        self.map_latch = bus.latched("map")
        self.status_latch = bus.latched("slam/status")

    # -- callbacks (zenoh threads) ------------------------------------------------------------
    def on_scan(self, scan) -> None:
        with self._slot_cv:
            self.received += 1
            stale = self._slot is not None
            if stale:
                self.dropped += 1
            self._slot = scan
            self._slot_cv.notify()
        if stale:
            self.bus.bad.warning("scan:stale", "processing is behind the scan rate: dropped a stale scan (newest wins)")

    def on_cmd_vel(self, twist) -> None:
        self._twist = (twist, time.monotonic())

    def on_odom(self, odom) -> None:
        self._odom = (odom, time.monotonic())

    def on_config_change(self, values: dict) -> None:
        from services.config import ConfigError

        try:
            options = SlamOptions(**values)
        except (SlamOptionsError, TypeError) as exc:
            raise ConfigError(str(exc)) from exc
        with self.lock:
            self.slam.options = options

    def on_save(self, payload: bytes | None) -> bytes:
        from services.bus import decode_map
        from services.slam.persistence import SaveError, save_map_files

        body = decode_map(payload) if payload else {}
        if not isinstance(body, dict):
            raise ValueError('slam/save: payload must be a map naming the map, e.g. {"name": "mine"}')
        name = body.get("name", body.get("path"))
        overwrite = body.get("overwrite", False) is True
        with self.lock:
            grid = self.slam.occupancy_grid(time.time())
            state = self.slam.export_state()
        try:
            saved = save_map_files(self.maps_dir, name, grid, state, overwrite=overwrite)
        except SaveError as exc:
            raise ValueError(str(exc)) from exc
        log.info("map saved: %s, %s, %s (%d x %d cells)", saved.pgm, saved.yaml, saved.state, grid.width, grid.height)
        return json.dumps({"pgm": saved.pgm, "yaml": saved.yaml, "state": saved.state, "width": grid.width,
                           "height": grid.height}).encode()

    def on_initialpose(self, pose) -> None:
        with self.lock:
            self.localizer.set_pose(pose.x, pose.y, pose.theta)
            message = self.localizer.message
        log.info("initialpose (%.2f, %.2f, %.2f): %s", pose.x, pose.y, pose.theta, message)
        self.publish_status(force=True)

    def publish_status(self, force: bool = False) -> None:
        """SlamStatus (latched) on change, else at 1 Hz."""
        from schemas import SlamStatus

        loc = self.localizer
        fields_ = (loc.mode, loc.state, loc.message)
        now = time.monotonic()
        if not force and fields_ == self._status_sent and now - self._last_status_t < 1.0:
            return
        if self._status_sent is None or fields_[:2] != self._status_sent[:2]:
            log.info("%s / %s%s", loc.mode, loc.state, f": {loc.message}" if loc.message else "")
        self._status_sent = fields_
        self._last_status_t = now
        backend = getattr(self.slam, "backend", None)
        self.status_latch.put(SlamStatus(stamp=time.time(), mode=loc.mode, state=loc.state,
                                         nodes=len(backend.graph) if backend is not None else 0,
                                         loop_closures=int(self.slam.loop_closures) if backend is not None else 0,
                                         last_closure_stamp=float(backend.last_closure_stamp) if backend is not None else 0.0,
                                         message=loc.message))

    def on_reset(self, payload: bytes | None) -> bytes:
        from services.bus import decode_map

        body = decode_map(payload) if payload else {}
        if self.localizer.mode == "localizing":      # the map is fixed: a reset means "find me again"
            with self.lock:
                if isinstance(body, dict) and body:
                    try:
                        x, y = float(body["x"]), float(body["y"])
                        theta = float(body.get("theta", 0.0))
                        self.localizer.set_pose(x, y, theta)
                    except (KeyError, TypeError, ValueError) as exc:
                        raise ValueError(f"slam/reset: x, y, theta must be numbers ({exc})") from exc
                else:
                    self.localizer.state, self.localizer.hint = "relocalizing", None
                    self.localizer.message = "reset: searching the whole map"
                message = self.localizer.message
            return json.dumps({"ok": True, "message": message}).encode()
        with self.lock:
            options = self.slam.options
            if isinstance(body, dict) and body:
                try:
                    options = replace(options, initial_x_m=float(body.get("x", options.initial_x_m)),
                                      initial_y_m=float(body.get("y", options.initial_y_m)),
                                      initial_theta_rad=float(body.get("theta", options.initial_theta_rad)))
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"slam/reset: x, y, theta must be numbers ({exc})") from exc
            self.slam.options = options
            self.slam.reset()
            self.localizer.state = "tracking"
            self._last_stamp = None
            self._map_dirty = True
        log.info("reset to (%.2f, %.2f, %.2f)", options.initial_x_m, options.initial_y_m, options.initial_theta_rad)
        return json.dumps({"ok": True, "x": options.initial_x_m, "y": options.initial_y_m,
                           "theta": options.initial_theta_rad}).encode()

    # -- worker -------------------------------------------------------------------------------
    def _odom_prior(self):
        """(prior, sigma) from the odometry since the previous scan, or None (no / stale odom)."""
        if not self.use_odom or self._odom is None:
            return None
        odom, received = self._odom
        prev, self._odom_at_last = self._odom_at_last, odom
        if time.monotonic() - received > ODOM_FRESH_S or prev is None:
            return None
        from services.slam.slam import relative

        d = relative((prev.x, prev.y, prev.theta), (odom.x, odom.y, odom.theta))
        sigma = None
        c1 = np.asarray(odom.cov, np.float64).reshape(-1)
        c0 = np.asarray(prev.cov, np.float64).reshape(-1)
        if len(c1) == 9 and len(c0) == 9 and c1.any():
            dv = np.maximum(c1 - c0, 0.0)           # growth of the odometry's covariance
            sigma = (math.sqrt(0.5 * (dv[0] + dv[4])) + 1e-3, math.sqrt(dv[8]) + 1e-4)
        return d, sigma

    def _prior(self, stamp: float):
        if not self.use_cmd_vel or self._twist is None or self._last_stamp is None:
            return None
        twist, received = self._twist
        if time.monotonic() - received > 0.5:        # deadman: the base has stopped
            return (0.0, 0.0, 0.0)
        dt = stamp - self._last_stamp
        if not (0 < dt < 2.0):
            return None
        return (twist.vx * dt, twist.vy * dt, twist.wz * dt)

    def process(self, scan) -> None:
        from schemas import device_deg_to_robot_rad, keys
        from services.slam.slam import SlamInputError

        angles = device_deg_to_robot_rad(scan.device_angles_deg(), self.lidar_yaw_rad)
        ranges = scan.ranges_m()
        with self.lock:
            odom = self._odom_prior()
            prior, sigma = odom if odom is not None else (self._prior(scan.stamp), None)
            self._last_stamp = scan.stamp          # a skipped scan's prior is carried by the core
            try:
                pose = self.localizer.update(angles, ranges, scan.stamp, prior, sigma)
            except SlamInputError as exc:
                self.skipped += 1
                self.bus.bad.warning("scan:unusable", f"scan seq {scan.seq} skipped: {exc}")
                pose = replace(self.slam.predicted_pose(scan.stamp), status=self.slam.status)
            else:
                self.processed += 1
                self._map_dirty = True
        self.bus.publish(keys.POSE, pose)
        self.publish_status()
        self.publish_status()

    def publish_map_if_due(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self._map_dirty or (not force and now - self._last_map_t < self.map_period_s):
            return
        with self.lock:
            grid = self.slam.occupancy_grid(time.time())
            self._map_dirty = False
        self._last_map_t = now
        self.map_latch.put(grid)

    def run(self) -> None:
        while not self.stop.is_set():
            with self._slot_cv:
                if self._slot is None:
                    self._slot_cv.wait(timeout=0.1)
                scan, self._slot = self._slot, None
            if scan is not None:
                try:
                    self.process(scan)
                except Exception as exc:   # a bug must not kill the service: one line, keep going
                    self.bus.bad.warning("scan:error", f"scan seq {getattr(scan, 'seq', '?')} failed: "
                                                        f"{type(exc).__name__}: {exc}")
            try:
                self.publish_map_if_due()
                self.publish_status()
            except Exception as exc:   # same: one line, retry at the next due time
                self.bus.bad.warning("map:error", f"map not published: {type(exc).__name__}: {exc}")


def run(args: argparse.Namespace) -> int:
    from schemas import Odometry, Pose, Scan, Twist, keys
    from services.bus import Bus
    from services.config import ConfigError
    from services.runtime import stop_event
    from services.slam import session

    try:
        options = options_from_args(args)
        config = build_config(options)
        overrides = getattr(args, "config_overrides", None) or {}
        if overrides:
            config.apply(overrides, allow_read_only=True)  # our own --config file, at start-up
            options = SlamOptions(**config.get())
        startup = session.start(args, options)
        if startup.slam.options != options:
            config = build_config(startup.slam.options)
    except (ValueError, ConfigError, TypeError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    if getattr(args, "replay", None):
        from services.logs.replay import run_replay

        return run_replay(args, options)

    # compile / load the refinement kernel before announcing ourselves (Slam() leaves it lazy)
    startup.slam.warm_up()
    stop = stop_event()
    with Bus.open(args, "slam", stop, announce=False) as bus:
        service = SlamService(startup.slam, bus, stop, map_rate_hz=args.map_rate_hz,
                              lidar_yaw_rad=0.0, motion_prior=args.motion_prior,
                              localizer=startup.localizer, maps_dir=args.maps_dir)
        config.on_change = service.on_config_change
        bus.serve_config(config)
        bus.queryable("slam/save", service.on_save)
        bus.queryable("slam/reset", service.on_reset)
        bus.subscribe(keys.SCAN, Scan, service.on_scan)
        bus.subscribe(keys.INITIALPOSE, Pose, service.on_initialpose)
        autosaver = None
        if startup.store is not None:
            autosaver = session.Autosaver(startup.store, service.lock, lambda: (service.slam, service.localizer),
                                          args.autosave_s, service.bus.bad.warning)
            autosaver.start()
        service.publish_status(force=True)
        log.info("%s; autosave %s", startup.source,
                 f"every {args.autosave_s:g} s to {startup.store.directory}" if autosaver else "off")
        if service.use_cmd_vel:
            bus.subscribe(keys.CMD_VEL, Twist, service.on_cmd_vel)
        if service.use_odom:
            bus.subscribe(keys.ODOM, Odometry, service.on_odom)
        bus.announce()  # alive once every key above is heard
        log.info("slam started: matcher %s, resolution %.3f m, initial pose (%.2f, %.2f, %.2f)", options.matcher,
                 options.resolution_m, options.initial_x_m, options.initial_y_m, options.initial_theta_rad)
        try:
            service.run()
        finally:
            if autosaver is not None:
                autosaver.stop(final=True)
            startup.slam.close()
    log.info("slam stopped: %d scans received, %d processed, %d dropped (stale), %d skipped (unusable)",
             service.received, service.processed, service.dropped, service.skipped)
    return 0
