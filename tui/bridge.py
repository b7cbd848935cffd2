"""Bus -> Textual: subscriptions on Zenoh threads, handed to the UI loop as messages.

Zenoh callbacks never touch widgets. High-rate keys (scan, pose, truth, path,
cmd_vel, map, planner cells) are *coalesced*: the callback stores the newest
value in a slot and posts one ``BusData(key)`` only if the previous one was not
consumed yet; the UI then ``take(key)``s the newest value, so stale scans are
dropped instead of queueing. Low-rate state changes (nav status, A1M8 status,
liveliness) are posted one message each, so no transition is lost.

Big maps are classified and pyramided (``render.GridLayer``) on a worker
thread, not on the UI thread and not on the Zenoh thread.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from textual.message import Message

from schemas import (CellGrid, DeviceStatus, ExploreStatus, Goal, NavStatus, OccupancyGrid, Path, Pose, SafetyStatus, Scan, Truth,
                     Twist, keys)

from . import render

log = logging.getLogger("lasernav.tui")

# key -> message class, for subscriptions and the per-key stats table
COALESCED: dict[str, type] = {
    keys.SCAN: Scan, keys.POSE: Pose, keys.SIM_TRUTH: Truth, keys.PATH: Path, keys.CMD_VEL: Twist,
    keys.MAP: OccupancyGrid, keys.PLANNER_CELLS: CellGrid,
}
EVENTS: dict[str, type] = {keys.NAV_STATUS: NavStatus, keys.A1M8_STATUS: DeviceStatus, keys.GOAL: Goal,
                           keys.SAFETY_STATUS: SafetyStatus, keys.EXPLORE_STATUS: ExploreStatus}
HEAVY = (keys.MAP, keys.PLANNER_CELLS)  # processed on the worker thread
LATE_JOIN = (keys.MAP, keys.PLANNER_CELLS, keys.PATH, keys.NAV_STATUS, keys.A1M8_STATUS, keys.POSE,
             keys.SIM_TRUTH, keys.SAFETY_STATUS, keys.EXPLORE_STATUS)
STATS_KEYS = (keys.SCAN, keys.POSE, keys.MAP, keys.SIM_TRUTH, keys.CMD_VEL, keys.PATH, keys.NAV_STATUS,
              keys.PLANNER_CELLS, keys.A1M8_STATUS)
TRUE_MAP_KEY = "sim/map"  # optional: a simulator answering a get with its true OccupancyGrid


class BusData(Message):
    """Newer data is waiting on ``key``; call ``Bridge.take(key)``."""

    def __init__(self, key: str) -> None:
        super().__init__()
        self.key = key

    def can_replace(self, message: Message) -> bool:
        return isinstance(message, BusData) and message.key == self.key


class BusEvent(Message):
    """One state message (NavStatus, DeviceStatus, Goal) from ``key``."""

    def __init__(self, key: str, msg: Any) -> None:
        super().__init__()
        self.key = key
        self.msg = msg


class AliveChanged(Message):
    """A service's liveliness token appeared (alive=True) or went away."""

    def __init__(self, service: str, alive: bool) -> None:
        super().__init__()
        self.service = service
        self.alive = alive


class ServiceInfo(Message):
    """Facts learnt from services at start-up (e.g. the simulator's kinematics, its true map)."""

    def __init__(self, kinematics: str | None = None, true_map: render.GridLayer | None = None) -> None:
        super().__init__()
        self.kinematics = kinematics
        self.true_map = true_map


@dataclass
class ScanPoints:
    """A scan in the robot frame: angles [rad, CCW], ranges [m]; stamp [s]."""

    angles_rad: Any
    ranges_m: Any
    stamp: float
    seq: int


@dataclass
class KeyStats:
    """Receive statistics of one key (monotonic clock)."""

    count: int = 0
    last_rx_s: float | None = None
    times: collections.deque = field(default_factory=lambda: collections.deque(maxlen=64))

    def add(self, now_s: float) -> None:
        self.count += 1
        self.last_rx_s = now_s
        self.times.append(now_s)

    def age_s(self, now_s: float) -> float | None:
        return None if self.last_rx_s is None else max(0.0, now_s - self.last_rx_s)

    def rate_hz(self, now_s: float, window_s: float = 3.0) -> float:
        recent = [t for t in self.times if now_s - t <= window_s]
        if len(recent) < 2:
            return 0.0
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0


class Bridge:
    """Owns the TUI's subscriptions. ``target`` is the Textual App (thread-safe post_message)."""

    def __init__(self, bus, target, *, clock: Callable[[], float] = time.monotonic,
                 free_threshold: int = 25, occupied_threshold: int = 65) -> None:
        self.bus = bus
        self.target = target
        self.clock = clock
        self.free_threshold = free_threshold
        self.occupied_threshold = occupied_threshold
        self.stats: dict[str, KeyStats] = {k: KeyStats() for k in STATS_KEYS}
        self._lock = threading.Lock()
        self._latest: dict[str, Any] = {}
        self._pending: set[str] = set()
        self._heavy_raw: dict[str, Any] = {}
        self._heavy_event = threading.Event()
        self._closed = threading.Event()
        self._threads: list[threading.Thread] = []
        self._live_seen: set[str] = set()
        from services.tools.publishers import PublisherTracker

        self.publishers = PublisherTracker(bus.namespace)  # keys with more than one publisher

    # --- life cycle -----------------------------------------------------------------
    def start(self, *, late_join: bool = True, probe_services: bool = True) -> None:
        for key, cls in COALESCED.items():
            self.bus.subscribe(key, cls, self._make_callback(key))
        for key, cls in EVENTS.items():
            self.bus.subscribe(key, cls, self._make_event_callback(key))
        self.bus.watch_alive(self._on_alive)
        self.bus.watch_publishers("**", lambda key, source: self.publishers.on_sample(key, source, self.clock()))
        self.bus.subscribe_raw(keys.LOG, self._on_log)
        self._spawn(self._heavy_worker, "tui-maps")
        if late_join or probe_services:
            self._spawn(lambda: self._startup(late_join, probe_services), "tui-startup")

    def close(self) -> None:
        self._closed.set()
        self._heavy_event.set()

    def _spawn(self, fn, name: str) -> None:
        t = threading.Thread(target=fn, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def _post(self, message: Message) -> None:
        if not self._closed.is_set():
            self.target.post_message(message)

    # --- receive ------------------------------------------------------------------
    def _make_callback(self, key: str):
        def callback(msg) -> None:
            self._receive(key, msg, live=True)
        return callback

    def _make_event_callback(self, key: str):
        def callback(msg) -> None:
            if key in self.stats:
                with self._lock:
                    self.stats[key].add(self.clock())
                    self._live_seen.add(key)
            self._post(BusEvent(key, msg))
        return callback

    def _receive(self, key: str, msg, *, live: bool) -> None:
        if self._closed.is_set():
            return
        if key == keys.SCAN:
            angles, ranges = msg.to_polar()
            msg = ScanPoints(angles, ranges, msg.stamp, msg.seq)
        with self._lock:
            if live:
                self._live_seen.add(key)
                if key in self.stats:
                    self.stats[key].add(self.clock())
            elif key in self._live_seen:
                return  # a live sample already arrived: the latched one is older
            if key in HEAVY:
                self._heavy_raw[key] = msg
                self._heavy_event.set()
                return
            self._latest[key] = msg
            post = key not in self._pending
            self._pending.add(key)
        if post:
            self._post(BusData(key))

    def take(self, key: str) -> Any:
        """The newest value on ``key`` (and mark it consumed). Maps come as render.GridLayer,
        planner cells as render.CellLayer, scans as ScanPoints."""
        with self._lock:
            self._pending.discard(key)
            return self._latest.get(key)

    def latest(self, key: str) -> Any:
        with self._lock:
            return self._latest.get(key)

    def _heavy_worker(self) -> None:
        while not self._closed.is_set():
            self._heavy_event.wait(0.5)
            self._heavy_event.clear()
            with self._lock:
                raw = dict(self._heavy_raw)
                self._heavy_raw.clear()
            for key, msg in raw.items():
                try:
                    if key == keys.MAP:
                        value = render.GridLayer.from_grid(msg, free_threshold=self.free_threshold,
                                                           occupied_threshold=self.occupied_threshold)
                        value = (value, msg)
                    else:
                        value = render.CellLayer.from_cellgrid(msg)
                except Exception as exc:  # a valid-schema but unusable grid: log, drop, keep running
                    log.warning("dropped unusable '%s' message: %s: %s", self.bus.key(key), type(exc).__name__, exc)
                    continue
                with self._lock:
                    self._latest[key] = value
                    post = key not in self._pending
                    self._pending.add(key)
                if post:
                    self._post(BusData(key))

    def _on_log(self, payload: bytes) -> None:
        """A service's bad-input line on {ns}/log (JSON) -> BusEvent(LOG, {service, message})."""
        try:
            body = json.loads(payload)
            if not isinstance(body, dict):
                return
            self._post(BusEvent(keys.LOG, {"service": str(body.get("service", "?")),
                                           "message": str(body.get("message", ""))[:300]}))
        except (ValueError, UnicodeDecodeError):
            return

    def _on_alive(self, service: str, alive: bool) -> None:
        self._post(AliveChanged(service, alive))

    # --- start-up: late joiner + service probing ---------------------------------------
    def _startup(self, late_join: bool, probe_services: bool) -> None:
        if late_join:
            for key in LATE_JOIN:
                if self._closed.is_set():
                    return
                cls = COALESCED.get(key) or EVENTS.get(key)
                try:
                    msg = self.bus.get_latest(key, cls, timeout_s=1.0)
                except Exception as exc:  # session closing, router gone
                    log.info("late-join get on '%s' failed: %s", self.bus.key(key), exc)
                    continue
                if msg is None:
                    continue
                if key in EVENTS:
                    with self._lock:
                        if key in self._live_seen:
                            continue
                    self._post(BusEvent(key, msg))
                else:
                    self._receive(key, msg, live=False)
        if probe_services:
            kinematics = None
            true_layer = None
            try:
                cfg = self.get_config("sim", timeout_s=1.0)
                if cfg and isinstance(cfg.get("kinematics"), str):
                    kinematics = cfg["kinematics"]
                grid = self.bus.get_latest(TRUE_MAP_KEY, OccupancyGrid, timeout_s=1.0)
                if grid is not None:
                    true_layer = render.GridLayer.from_grid(grid)
            except Exception as exc:
                log.info("probing the simulator failed: %s", exc)
            self._post(ServiceInfo(kinematics=kinematics, true_map=true_layer))

    # --- queries used by screens (call from worker threads) ----------------------------
    def get_config(self, service: str, patch: dict | None = None, timeout_s: float = 2.0) -> dict | None:
        """A service's config (or the result of applying ``patch``); raises ValueError with the
        service's error text when it refuses the patch; None when nobody answers."""
        payload = json.dumps(patch).encode() if patch is not None else None
        replies = self.bus.query(keys.config_key(service), payload, timeout_s=timeout_s)
        for r in replies:
            if not r.ok:
                raise ValueError(error_text(r.payload))
        for r in replies:
            try:
                body = json.loads(r.payload)
            except (ValueError, UnicodeDecodeError):
                continue
            if isinstance(body, dict):
                return body
        return None

    def describe_config(self, service: str, timeout_s: float = 2.0) -> dict | None:
        """``{name: {value, type, min, max, choices, help}}`` or None."""
        for payload in self.bus.get(keys.config_key(service) + "/describe", timeout_s=timeout_s):
            try:
                body = json.loads(payload)
            except (ValueError, UnicodeDecodeError):
                continue
            if isinstance(body, dict):
                return body
        values = self.get_config(service, timeout_s=timeout_s)
        if values is None:
            return None
        return {k: {"value": v, "type": type(v).__name__, "help": "", "min": None, "max": None, "choices": None}
                for k, v in values.items()}

    def alive_services(self, timeout_s: float = 1.0) -> set[str]:
        return self.bus.alive_services(timeout_s)


def error_text(payload: bytes) -> str:
    try:
        body = json.loads(payload)
        if isinstance(body, dict) and "error" in body:
            return str(body["error"])
    except (ValueError, UnicodeDecodeError):
        pass
    return payload.decode("utf-8", "replace")[:200] or "error reply"
