"""``lasernav safety``: the only publisher of ``{ns}/cmd_vel`` (wiring only; the core is core.py).

    lasernav safety                                   # disc footprint 0.2 m, default limits
    lasernav safety --footprint "0.25,0.2;-0.25,0.2;-0.25,-0.2;0.25,-0.2" --max-vx-mps 0.3
    lasernav safety --allow-limit-changes             # limits settable over the bus (trusted bus only)

- subscribes ``{ns}/cmd_vel/*`` (Twist from each source: teleop, planner, explore, ...; the
  source is the key's last chunk; each known source through its own small ring buffer drained
  by its own thread at most ``--source-max-hz``, so a flood on one key is dropped in Zenoh and
  never delays another source or the scan), ``{ns}/scan`` (Scan, the collision monitor's only input),
  ``{ns}/pose`` (only its arrival and ``status``: a stale pose holds the planner and explore),
  ``{ns}/safety/lock`` (any payload locks; ``{"locked": false}`` unlocks; see docs/safety.md);
- publishes ``{ns}/cmd_vel`` (Twist, ``source`` = the source driving, ``safety`` when it
  stops) at once on each new command or scan (at most ``--max-rate-hz``) and at ``--rate-hz``
  while anything moves, then ``final_zeros`` zeros; a last zero on exit;
  latched ``{ns}/safety/status`` (SafetyStatus, on change and at 1 Hz);
- queryables ``{ns}/safety/config`` (limits: read-only unless ``--allow-limit-changes``) and
  ``{ns}/safety/lock`` (get -> ``{"locked", "reason"}``).

Imports only numpy, msgpack and zenoh (it runs on a Raspberry Pi next to the driver).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
import time

log = logging.getLogger("lasernav.safety")
EXIT_USAGE = 2
STATUS_PERIOD_S = 1.0
DEADLINE_SLACK_S = 0.001  # step this long after a timeout expires (ages are compared with >) [s]

# config name -> (flag default, min, max, help); all of them are limits (read-only over the bus)
LIMITS: dict[str, tuple[float, float, float, str]] = {
    "max_vx_mps": (0.5, 0.0, 5.0, "|vx| limit [m/s]"),
    "max_vy_mps": (0.5, 0.0, 5.0, "|vy| limit [m/s] (0 on a differential base)"),
    "max_wz_radps": (1.5, 0.0, 10.0, "|wz| limit [rad/s]"),
    "accel_vx_mps2": (1.0, 0.01, 100.0, "vx acceleration limit [m/s^2]"),
    "accel_vy_mps2": (1.0, 0.01, 100.0, "vy acceleration limit [m/s^2]"),
    "accel_wz_radps2": (3.0, 0.01, 100.0, "wz acceleration limit [rad/s^2]"),
    "decel_vx_mps2": (2.0, 0.01, 100.0, "vx braking limit (also the deadman's) [m/s^2]"),
    "decel_vy_mps2": (2.0, 0.01, 100.0, "vy braking limit [m/s^2]"),
    "decel_wz_radps2": (6.0, 0.01, 100.0, "wz braking limit [rad/s^2]"),
    "deadband_vx_mps": (0.01, 0.0, 0.5, "|vx| below this is 0 [m/s]"),
    "deadband_vy_mps": (0.01, 0.0, 0.5, "|vy| below this is 0 [m/s]"),
    "deadband_wz_radps": (0.02, 0.0, 1.0, "|wz| below this is 0 [rad/s]"),
    "source_timeout_s": (0.5, 0.05, 5.0, "a source's command counts this long after it arrived (deadman) [s]"),
    "scan_timeout_s": (0.25, 0.05, 2.0, "no scan for this long stops the robot (stale) [s]"),
    "pose_timeout_s": (0.25, 0.0, 5.0, "poses seen, then none for this long: planner/explore held [s]; 0 = off"),
    "footprint_radius_m": (0.2, 0.01, 5.0, "disc footprint radius [m] (ignored with --footprint)"),
    "stop_distance_m": (0.25, 0.0, 5.0, "stop zone length ahead of the footprint at rest [m]"),
    "stop_time_s": (0.25, 0.0, 5.0, "stop zone grows by speed x this [s]"),
    "stop_margin_m": (0.03, 0.0, 1.0, "lateral margin of the stop zone [m]"),
    "slowdown_distance_m": (0.6, 0.0, 10.0, "slowdown zone length at rest [m]"),
    "slowdown_time_s": (1.0, 0.0, 10.0, "slowdown zone grows by speed x this [s]"),
    "slowdown_margin_m": (0.08, 0.0, 2.0, "lateral margin of the slowdown zone [m]"),
    "slow_speed_mps": (0.12, 0.0, 5.0, "speed cap inside the slowdown zone [m/s]"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("safety limits (read-only over the bus unless --allow-limit-changes)")
    for name, (default, _lo, _hi, help_) in LIMITS.items():
        g.add_argument("--" + name.replace("_", "-"), dest=name, type=float, default=default, help=help_)
    g = parser.add_argument_group("safety options")
    g.add_argument("--footprint", default="", metavar="X,Y;X,Y;...",
                   help="polygon footprint, robot frame vertices [m]; empty = a disc of --footprint-radius-m")
    g.add_argument("--priorities", default="teleop,planner,explore",
                   help="command sources, highest priority first; others rank below them all")
    g.add_argument("--timeout", action="append", default=None, metavar="SOURCE=SECONDS",
                   help="per-source timeout overriding --source-timeout-s, e.g. teleop=0.6; repeatable")
    g.add_argument("--rate-hz", type=float, default=20.0, help="cmd_vel rate while anything moves [Hz]")
    g.add_argument("--max-rate-hz", type=float, default=100.0,
                   help="cap of the immediate (event-driven) cmd_vel outputs, e.g. under a command flood [Hz]")
    g.add_argument("--source-max-hz", type=float, default=200.0,
                   help="commands of one source handled at most this often; a flood beyond it is dropped [Hz]")
    g.add_argument("--pose-key", default="pose", help="key whose arrivals show that localisation is alive")
    g.add_argument("--lidar-yaw-rad", type=float, default=0.0, help="lidar front vs robot +x, CCW [rad]")
    g.add_argument("--range-min-m", type=float, default=0.05, help="scan returns closer than this are dropped [m]")
    g.add_argument("--allow-limit-changes", action="store_true",
                   help="let config patches over the bus change the limits (default: read-only)")


def parse_timeouts(items: list[str] | None) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            seconds = float(value)
        except ValueError:
            seconds = math.nan
        if not sep or not name.strip() or not (math.isfinite(seconds) and 0.0 < seconds <= 60.0):
            raise ValueError(f"--timeout {item!r}: expected SOURCE=SECONDS with 0 < SECONDS <= 60, e.g. teleop=0.5")
        out.append((name.strip(), seconds))
    return tuple(out)


def build_config(args):
    from services.config import Param, ServiceConfig

    read_only = not args.allow_limit_changes
    params = {name: Param(getattr(args, name), float, min=lo, max=hi, help=help_, read_only=read_only)
              for name, (_d, lo, hi, help_) in LIMITS.items()}
    return ServiceConfig(params, read_only_hint="safety limits: restart `lasernav safety` with new flags, "
                                                "or with --allow-limit-changes on a trusted bus")


def options_from_values(values: dict, args):
    """SafetyOptions from config values and the start-up flags (ValueError if invalid)."""
    from services.safety.collision_monitor import MonitorOptions, parse_polygon
    from services.safety.core import SafetyOptions
    from services.safety.mux import MuxOptions
    from services.safety.smoother import SmootherOptions

    priorities = tuple(p.strip() for p in args.priorities.split(",") if p.strip())
    mux = MuxOptions(priorities=priorities, default_timeout_s=values["source_timeout_s"],
                     timeouts_s=parse_timeouts(args.timeout))
    smoother = SmootherOptions(**{k: values[k] for k in (
        "max_vx_mps", "max_vy_mps", "max_wz_radps", "accel_vx_mps2", "accel_vy_mps2", "accel_wz_radps2",
        "decel_vx_mps2", "decel_vy_mps2", "decel_wz_radps2", "deadband_vx_mps", "deadband_vy_mps",
        "deadband_wz_radps")})
    monitor = MonitorOptions(radius_m=values["footprint_radius_m"], polygon=parse_polygon(args.footprint),
                             **{k: values[k] for k in ("stop_distance_m", "stop_time_s", "stop_margin_m",
                                                       "slowdown_distance_m", "slowdown_time_s",
                                                       "slowdown_margin_m", "slow_speed_mps")})
    return SafetyOptions(mux=mux, smoother=smoother, monitor=monitor, scan_timeout_s=values["scan_timeout_s"],
                         pose_timeout_s=values["pose_timeout_s"])


class SafetyService:
    """Owns the SafetyCore; callbacks store inputs and wake the output loop (one lock)."""

    def __init__(self, core, bus, args, stop: threading.Event):
        from schemas import keys

        self.core = core
        self.bus = bus
        self.args = args
        self.stop = stop
        self.lock = threading.Lock()
        self.wake = threading.Condition(self.lock)
        self._woken = False
        self.period_s = 1.0 / args.rate_hz
        self.min_gap_s = 1.0 / args.max_rate_hz
        self.status_pub = bus.latched(keys.SAFETY_STATUS)
        self._sent_signature = None
        self._last_status_s = -math.inf
        self._last_out = (0.0, 0.0, 0.0)
        self._logged: dict = {}  # status signature -> when it was last logged (monotonic) [s]
        self.published = 0
        self.prefix = bus.key(keys.CMD_VEL) + "/"

    # -- bus callbacks (zenoh threads) -------------------------------------------------------
    def _notify(self) -> None:
        self._woken = True
        self.wake.notify()

    def on_command(self, key: str, payload: bytes) -> None:
        from schemas import SchemaError, Twist

        source = key[len(self.prefix):] if key.startswith(self.prefix) else key
        try:
            twist = Twist.decode(payload, key)
        except SchemaError as exc:
            self.bus.bad.warning(key, f"dropped bad payload on '{key}': {exc}")
            return
        with self.lock:
            ok = self.core.on_command(source, twist.vx, twist.vy, twist.wz, time.monotonic())
            if ok:
                self._notify()
        if not ok:
            self.bus.bad.warning(f"{key}:nonfinite", f"ignored a Twist with non-finite values on '{key}'")

    def subscribe_sources(self, priorities: tuple[str, ...]) -> None:
        """One ring-buffered subscriber + reader thread per known source, one for all the others."""
        import zenoh

        from schemas import keys

        known = set(priorities)
        self._subscribers = []
        self._readers: list[threading.Thread] = []
        for source in priorities:
            sub = self.bus.session.declare_subscriber(self.bus.key(keys.cmd_vel_source_key(source)),
                                                      zenoh.handlers.RingChannel(4))
            self._start_reader(sub, newest_only=True, skip=frozenset(), name=source)
        sub = self.bus.session.declare_subscriber(self.bus.key(keys.cmd_vel_source_key("*")),
                                                  zenoh.handlers.RingChannel(32))
        self._start_reader(sub, newest_only=False, skip=frozenset(self.prefix + s for s in known), name="others")

    def _start_reader(self, sub, *, newest_only: bool, skip: frozenset, name: str) -> None:
        self._subscribers.append(sub)
        thread = threading.Thread(target=self._read_ring, args=(sub, newest_only, skip), daemon=True,
                                  name=f"safety-{name}")
        thread.start()
        self._readers.append(thread)

    def join_readers(self, timeout_s: float = 2.0) -> None:
        """Wait for the reader threads once the session is closed (their ``recv`` then ends): a
        thread still inside Zenoh's ``recv`` when the interpreter finalizes aborts the process."""
        end = time.monotonic() + timeout_s
        for thread in getattr(self, "_readers", []):
            thread.join(max(0.0, end - time.monotonic()))

    def _read_ring(self, sub, newest_only: bool, skip: frozenset) -> None:
        """Drain one ring: the newest command(s), then pause 1 / source_max_hz (what piles up
        meanwhile is dropped by Zenoh, not by us). Ends when the session closes."""
        gap = 1.0 / self.args.source_max_hz
        while True:
            try:
                batch = [sub.recv()]
                while (more := sub.try_recv()) is not None:
                    batch.append(more)
            except Exception:  # zenoh: channel closed (session closing)
                return
            if newest_only:
                batch = batch[-1:]
            for sample in batch:
                key = str(sample.key_expr)
                if key in skip:
                    continue
                try:
                    self.on_command(key, sample.payload.to_bytes())
                except Exception as exc:  # a bug must not end the reader
                    self.bus.bad.warning(f"handler:{key}", f"handler for '{key}' failed: {type(exc).__name__}: {exc}")
            time.sleep(gap)

    def on_scan(self, scan) -> None:
        try:
            angles, ranges = scan.to_polar(lidar_yaw_rad=self.args.lidar_yaw_rad, range_min_m=self.args.range_min_m)
        except ValueError as exc:
            self.bus.bad.warning("scan:bad", f"ignored a scan: {exc}")
            return
        with self.lock:
            self.core.on_scan(angles, ranges, time.monotonic())
            self._notify()

    def on_pose(self, payload: bytes) -> None:
        from schemas import Pose, SchemaError

        key = self.bus.key(self.args.pose_key)
        try:
            status = Pose.decode(payload, key).status
        except SchemaError as exc:
            self.bus.bad.warning(key, f"dropped bad payload on '{key}': {exc}")
            return
        with self.lock:
            self.core.on_pose(status, time.monotonic())

    def on_lock(self, payload: bytes) -> None:
        from services.safety.mux import parse_lock

        locked, reason = parse_lock(payload)
        with self.lock:
            changed = self.core.on_lock(locked, reason, time.monotonic())
            self._notify()
        if changed:
            log.warning("%s: %s", "LOCKED" if locked else "unlocked", reason or "-")

    def on_lock_query(self, _payload: bytes | None) -> bytes:
        with self.lock:
            state = self.core.mux.lock_state
        return json.dumps({"locked": state.locked, "reason": state.reason}).encode()

    def on_config_change(self, values: dict) -> None:
        from services.config import ConfigError

        try:
            options = options_from_values(values, self.args)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        with self.lock:
            self.core.set_options(options)

    # -- output ------------------------------------------------------------------------------------
    def publish_twist(self, cmd, source: str) -> None:
        from schemas import Twist, keys

        self.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=cmd[0], vy=cmd[1], wz=cmd[2],
                                             source=source or "safety"))
        self.published += 1
        self._last_out = cmd

    def publish_status(self, status) -> None:
        from schemas import SafetyStatus

        nearest = status.nearest_m if math.isfinite(status.nearest_m) else -1.0
        self.status_pub.put(SafetyStatus(stamp=time.time(), state=status.state, nearest_m=max(-1.0, nearest),
                                         source=status.source, message=status.message))
        now = time.monotonic()
        if status.signature != self._sent_signature and now - self._logged.get(status.signature, -math.inf) >= 1.0:
            # one line per kind of change per second at most (ok <-> slowed can flip at the step rate)
            self._logged[status.signature] = now
            level = logging.INFO if status.state in ("ok", "slowed") else logging.WARNING
            log.log(level, "safety: %s%s%s", status.state, f" ({status.source})" if status.source else "",
                    f" - {status.message}" if status.message else "")
        self._sent_signature = status.signature
        self._last_status_s = time.monotonic()

    def step(self) -> None:
        with self.lock:
            result = self.core.step(time.monotonic())
        if result.cmd is not None:
            self.publish_twist(result.cmd, result.status.source if result.status.state != "stopped"
                               and result.status.state != "stale" else "safety")
        if result.status.signature != self._sent_signature or time.monotonic() - self._last_status_s >= STATUS_PERIOD_S:
            self.publish_status(result.status)

    def run(self) -> None:
        next_tick = time.monotonic()
        last_step = -math.inf
        while not self.stop.is_set():
            with self.lock:
                # the periodic tick, or a timeout expiring first (deadman, stale scan / pose)
                wake_at = min(next_tick, self.core.next_deadline(time.monotonic()) + DEADLINE_SLACK_S)
                while not self._woken and not self.stop.is_set():
                    left = wake_at - time.monotonic()
                    if left <= 0:
                        break
                    self.wake.wait(min(left, 0.1))
                self._woken = False
            now = time.monotonic()
            gap = self.min_gap_s - (now - last_step)
            if gap > 0 and now < wake_at:  # an event too soon after the last step: bounded rate
                self.stop.wait(min(gap, wake_at - now))
            try:
                self.step()
            except Exception as exc:  # a bug must not kill the loop: one line, zero the base, go on
                self.bus.bad.warning("step:error", f"safety step failed: {type(exc).__name__}: {exc}")
                self._zero()
            last_step = time.monotonic()
            if self.core.braking:  # the deadman ramp: finer steps, so it ends on time
                next_tick = min(next_tick, last_step + self.min_gap_s)
            if last_step >= next_tick:
                next_tick += self.period_s
                if next_tick < last_step:  # fell behind: do not burst to catch up
                    next_tick = last_step + self.period_s

    def _zero(self) -> None:
        try:
            self.publish_twist((0.0, 0.0, 0.0), "safety")
        except Exception as exc:  # session closing
            self.bus.bad.warning("cmd_vel:error", f"zero Twist not sent: {type(exc).__name__}: {exc}")

    def shutdown(self) -> None:
        """A final zero if the base was moving (the base's own deadman covers a crash)."""
        if self._last_out != (0.0, 0.0, 0.0) or self.core.smoother.current != (0.0, 0.0, 0.0):
            self._zero()


def run(args: argparse.Namespace) -> int:
    from schemas import Scan, keys
    from services.bus import Bus
    from services.config import ConfigError
    from services.runtime import stop_event
    from services.safety.core import SafetyCore

    try:
        for name, value, lo, hi in (("--rate-hz", args.rate_hz, 1.0, 200.0),
                                    ("--source-max-hz", args.source_max_hz, 1.0, 10000.0),
                                    ("--max-rate-hz", args.max_rate_hz, 1.0, 1000.0)):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be within {lo:g}..{hi:g}, got {value}")
        if args.max_rate_hz < args.rate_hz:
            raise ValueError(f"--max-rate-hz ({args.max_rate_hz:g}) must be >= --rate-hz ({args.rate_hz:g})")
        config = build_config(args)
        overrides = getattr(args, "config_overrides", None) or {}
        if overrides:
            config.apply(overrides, allow_read_only=True)  # our own --config file, at start-up
        core = SafetyCore(options_from_values(config.get(), args))
    except (ValueError, ConfigError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE

    stop = stop_event()
    with Bus.open(args, "safety", stop, announce=False) as bus:
        service = SafetyService(core, bus, args, stop)
        config.on_change = service.on_config_change
        service.subscribe_sources(core.options.mux.priorities)
        bus.subscribe(keys.SCAN, Scan, service.on_scan)
        bus.subscribe_raw(args.pose_key, service.on_pose)
        bus.subscribe_raw(keys.SAFETY_LOCK, service.on_lock)
        bus.queryable(keys.SAFETY_LOCK, service.on_lock_query)
        bus.serve_config(config)
        bus.announce()  # alive once every key above is heard
        o = core.options
        shape = (f"polygon of {len(o.monitor.polygon)} vertices" if o.monitor.polygon
                 else f"disc r={o.monitor.radius_m:.2f} m")
        log.info("safety up: %s, stop %.2f m + v x %.2f s, limits vx %.2f vy %.2f wz %.2f, priorities %s, "
                 "limits %s over the bus", shape, o.monitor.stop_distance_m, o.monitor.stop_time_s,
                 o.smoother.max_vx_mps, o.smoother.max_vy_mps, o.smoother.max_wz_radps, ">".join(o.mux.priorities),
                 "WRITABLE" if args.allow_limit_changes else "read-only")
        try:
            service.run()
        finally:
            service.shutdown()
    service.join_readers()  # the session is closed: their channels are
    log.info("safety stopped (%d cmd_vel published, %d obstacle stops)", service.published, core.stops)
    return 0
