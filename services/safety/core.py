"""The safety pipeline: mux -> smoother -> collision monitor, plus staleness and the lock.

Pure: no bus; the caller passes ``now_s`` (a monotonic clock [s]) to every call and publishes
what ``step`` returns. Order per step:

1. lock (``{ns}/safety/lock``): output zero at once, state ``stopped``;
2. the mux picks the fresh source of highest priority; while the pose is stale (poses were
   seen, then none for ``pose_timeout_s``, or the last one says ``lost``), the autonomous
   sources (planner, explore: they drive on that pose) are held; teleop still drives;
3. the smoother ramps towards it (None: deadman, brake to zero at the decel limits);
4. no scan for ``scan_timeout_s`` (or none yet): output zero at once, state ``stale``; a
   held autonomous source: zero at once, state ``stale``;
5. the collision monitor checks the smoothed command against the newest scan: stop (zero
   translation), slow (speed cap) or pass. What is sent is fed back to the smoother.

Publishing: every step while anything moves (a non-zero output, or a fresh non-zero target
held back to zero), then ``final_zeros`` zero commands, then silence until the next motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .collision_monitor import CollisionMonitor, MonitorOptions
from .mux import Command, MuxOptions, TwistMux
from .smoother import ZERO, SmootherOptions, Velocity3, VelocitySmoother

AUTONOMOUS_SOURCES = ("planner", "explore")


@dataclass(frozen=True)
class SafetyOptions:
    """The whole layer. Timeouts [s]; 0 disables the pose watch."""

    mux: MuxOptions = field(default_factory=MuxOptions)
    smoother: SmootherOptions = field(default_factory=SmootherOptions)
    monitor: MonitorOptions = field(default_factory=MonitorOptions)
    scan_timeout_s: float = 0.25    # no scan for this long -> stale: stop [s]
    pose_timeout_s: float = 0.25    # poses seen, then none for this long -> hold autonomous sources [s]; 0 = off
    autonomous_sources: tuple[str, ...] = AUTONOMOUS_SOURCES
    final_zeros: int = 3            # zero commands sent when motion ends

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scan_timeout_s) and self.scan_timeout_s > 0.0):
            raise ValueError(f"safety: scan_timeout_s must be > 0, got {self.scan_timeout_s!r}")
        if not (math.isfinite(self.pose_timeout_s) and self.pose_timeout_s >= 0.0):
            raise ValueError(f"safety: pose_timeout_s must be >= 0, got {self.pose_timeout_s!r}")
        if self.final_zeros < 1:
            raise ValueError("safety: final_zeros must be >= 1")


@dataclass(frozen=True)
class Status:
    """What ``{ns}/safety/status`` says. reason: lock | scan | pose | obstacle | slow | "" (ok)."""

    state: str
    source: str
    nearest_m: float
    message: str
    reason: str = ""

    @property
    def signature(self) -> tuple[str, str, str]:
        """What counts as a change (published at once): state, source and reason."""
        return (self.state, self.source, self.reason)


@dataclass(frozen=True)
class StepResult:
    """cmd: the Twist to publish now, or None (nothing to send); status: the layer's state."""

    cmd: Velocity3 | None
    status: Status


class SafetyCore:
    """One robot's safety layer; not thread-safe (the service serialises calls)."""

    def __init__(self, options: SafetyOptions | None = None) -> None:
        self.options = options or SafetyOptions()
        self.mux = TwistMux(self.options.mux)
        self.smoother = VelocitySmoother(self.options.smoother)
        self.monitor = CollisionMonitor(self.options.monitor)
        self._points = np.zeros((0, 2))
        self._nearest = math.inf
        self._scan_s: float | None = None
        self._pose_s: float | None = None
        self._pose_lost = False
        self._zeros_left = 0
        self.stops = 0  # steps the monitor cut translation
        self.steps = 0
        self.braking = False  # the last step ramped down with no source driving (the deadman)

    def set_options(self, options: SafetyOptions) -> None:
        """New limits at run time; sources, the lock, the scan and the current velocity are kept."""
        self.options = options
        self.mux.options = options.mux
        current = self.smoother.current
        self.smoother.options = options.smoother
        self.smoother.set_current(current)
        self.monitor = CollisionMonitor(options.monitor)
        if len(self._points):
            self._nearest = float(self.monitor.clearance(self._points).min())

    # -- inputs --------------------------------------------------------------------------------
    def on_command(self, source: str, vx: float, vy: float, wz: float, now_s: float) -> bool:
        return self.mux.command(source, vx, vy, wz, now_s)

    def on_scan(self, angles_rad: np.ndarray, ranges_m: np.ndarray, now_s: float) -> None:
        """A revolution's valid returns, robot frame (``Scan.to_polar``) [rad, m]."""
        a = np.asarray(angles_rad, dtype=np.float64)
        r = np.asarray(ranges_m, dtype=np.float64)
        self._points = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        self._nearest = float(self.monitor.clearance(self._points).min()) if len(r) else math.inf
        self._scan_s = now_s

    def on_pose(self, status: str, now_s: float) -> None:
        """A Pose arrived (only its arrival and its ``status`` matter here, never its values)."""
        self._pose_s = now_s
        self._pose_lost = status == "lost"

    def on_lock(self, locked: bool, reason: str, now_s: float) -> bool:
        return self.mux.set_lock(locked, reason, now_s)

    # -- state -----------------------------------------------------------------------------------
    def scan_age_s(self, now_s: float) -> float:
        return math.inf if self._scan_s is None else now_s - self._scan_s

    def pose_stale(self, now_s: float) -> bool:
        o = self.options
        if o.pose_timeout_s <= 0.0 or self._pose_s is None:
            return False  # no pose watch, or no localisation running at all (teleop-only robot)
        return self._pose_lost or now_s - self._pose_s > o.pose_timeout_s

    def next_deadline(self, now_s: float) -> float:
        """The next time after ``now_s`` at which a timeout expires (a source's, the scan's, the
        pose's) [s], or inf: the service steps then too, so a stop is not late by a tick."""
        o = self.options
        times = [c.arrived_s + o.mux.timeout_of(c.source) for c in self.mux.fresh(now_s)]
        if self._scan_s is not None:
            times.append(self._scan_s + o.scan_timeout_s)
        if o.pose_timeout_s > 0.0 and self._pose_s is not None:
            times.append(self._pose_s + o.pose_timeout_s)
        return min((t for t in times if t > now_s), default=math.inf)

    @property
    def nearest_m(self) -> float:
        return self._nearest

    # -- the step ----------------------------------------------------------------------------------
    def step(self, now_s: float) -> StepResult:
        o = self.options
        self.steps += 1
        lock = self.mux.lock_state
        pose_stale = self.pose_stale(now_s)
        held = frozenset(o.autonomous_sources) if pose_stale else frozenset()
        chosen = self.mux.select(now_s, held)
        # the source that WOULD drive if the pose were fine (to report that it is held)
        wanted = self.mux.select(now_s) if pose_stale and not lock.locked else chosen
        target = None if chosen is None else (chosen.vx, chosen.vy, chosen.wz)
        smoothed = self.smoother.step(target, now_s)
        source = chosen.source if chosen is not None else ""
        nearest = self._nearest
        if lock.locked:
            out, status = ZERO, Status("stopped", "", nearest, f"locked: {lock.reason}", "lock")
        elif self.scan_age_s(now_s) > o.scan_timeout_s:
            age = self.scan_age_s(now_s)
            why = "no scan yet" if math.isinf(age) else f"no scan for {age:.2f} s"
            out, status = ZERO, Status("stale", source, nearest, f"{why}: stopped", "scan")
        elif wanted is not None and chosen is not wanted and wanted.source in held:
            why = "pose lost" if self._pose_lost else f"no pose for {now_s - self._pose_s:.2f} s"
            out = ZERO
            status = Status("stale", wanted.source, nearest, f"{why}: {wanted.source} held, stopped", "pose")
        else:
            verdict = self.monitor.check(self._points, smoothed)
            out = verdict.cmd
            reason = {"stopped": "obstacle", "slowed": "slow"}.get(verdict.state, "")
            if verdict.state == "stopped":
                self.stops += 1
            status = Status(verdict.state, source, nearest, verdict.message, reason)
        self.smoother.set_current(out)
        self.braking = chosen is None and out != ZERO
        # anything moves: the output, or a fresh source asking for motion (held, locked or cut to
        # zero: the base then gets zeros at the full rate, not silence)
        moving = out != ZERO or any(not c.is_zero for c in self.mux.fresh(now_s))
        if moving:
            self._zeros_left = o.final_zeros
            return StepResult(out, status)
        if self._zeros_left > 0:
            self._zeros_left -= 1
            return StepResult(ZERO, status)
        return StepResult(None, status)

    def selected(self, now_s: float) -> Command | None:
        return self.mux.select(now_s)
