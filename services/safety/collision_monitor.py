"""Collision monitor on the RAW scan (after Nav2's collision_monitor: stop and slowdown zones).

Pure and vectorised (numpy): no map, no pose, no clock. Points are scan returns in the robot
frame (x forward, y left) [m], from ``Scan.to_polar`` (the schemas helper).

Footprint: a disc of ``radius_m`` or a polygon (robot-frame vertices [m], either order). The
clearance of a point is its signed distance to the footprint [m] (< 0 inside).

Zones follow the motion. For a command (vx, vy, wz) the footprint is swept along the path the
command traces (the SE(2) exponential of the body twist) for a LENGTH
``distance_m - margin_m + speed * time_s``: the zone grows in the direction of motion in
proportion to speed. A point is *in* a zone when its clearance to some swept footprint is
<= ``margin_m`` (so the zone reaches ``distance_m + speed * time_s`` ahead of the footprint),
and it *counts* only if the motion approaches it (its smallest clearance along the sweep is
below its clearance now): obstacles behind or beside a robot that moves away from them never
stop it, so it can always back out.

- stop zone (``stop_distance_m + v * stop_time_s``, margin ``stop_margin_m``): translation is
  cut to zero; rotation is kept only if turning in place is itself clear (it always is for a
  disc);
- slowdown zone (``slowdown_distance_m + v * slowdown_time_s``, margin ``slowdown_margin_m``):
  the command is scaled (all axes alike, the direction kept) so the speed is at most
  ``slow_speed_mps``;
- pure rotation (speed ~ 0) sweeps the footprint through ``|wz| * stop_time_s`` rad (only a
  polygon can hit anything).

``check`` returns a ``Verdict``: the command to pass on, the zone state and the nearest
obstacle (clearance from the current footprint) for the status.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Velocity3 = tuple[float, float, float]
SWEEP_STEP_M = 0.02  # footprint poses along a sweep: at most this far apart [m]
SWEEP_STEP_RAD = 0.05  # ... and this much rotation apart [rad]
MAX_SWEEP_POSES = 200
MIN_SPEED_MPS = 1e-3  # below this the command is a pure rotation
MIN_WZ_RADPS = 1e-3


@dataclass(frozen=True)
class MonitorOptions:
    """Footprint and zones. Polygon: ((x, y), ...) robot frame [m], overrides the disc."""

    radius_m: float = 0.2                               # disc footprint radius [m]
    polygon: tuple[tuple[float, float], ...] = ()       # polygon footprint vertices [m]; () = disc
    stop_distance_m: float = 0.25      # stop zone length ahead of the footprint at rest [m]
    stop_time_s: float = 0.25          # + speed x this: reaction (scan period, latency) [s]
    stop_margin_m: float = 0.03        # lateral margin around the swept footprint [m]
    slowdown_distance_m: float = 0.6   # slowdown zone length at rest [m]
    slowdown_time_s: float = 1.0       # + speed x this [s]
    slowdown_margin_m: float = 0.08    # lateral margin of the slowdown zone [m]
    slow_speed_mps: float = 0.12       # speed cap inside the slowdown zone [m/s]

    def __post_init__(self) -> None:
        for name in ("radius_m", "stop_distance_m", "stop_time_s", "stop_margin_m", "slowdown_distance_m",
                     "slowdown_time_s", "slowdown_margin_m", "slow_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"collision monitor: {name} must be finite and >= 0, got {value!r}")
        if self.polygon:
            poly = np.asarray(self.polygon, dtype=np.float64)
            if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.isfinite(poly).all():
                raise ValueError("collision monitor: a polygon footprint needs >= 3 finite (x, y) vertices")
            if abs(_polygon_area(poly)) < 1e-6:
                raise ValueError("collision monitor: the polygon footprint has no area")
        elif self.radius_m <= 0.0:
            raise ValueError("collision monitor: a disc footprint needs radius_m > 0")


def parse_polygon(text: str) -> tuple[tuple[float, float], ...]:
    """'x1,y1;x2,y2;x3,y3' [m, robot frame] -> vertices; '' -> () (disc). ValueError if malformed."""
    text = text.strip()
    if not text:
        return ()
    try:
        verts = tuple((float(a), float(b)) for a, b in (p.split(",") for p in text.split(";") if p.strip()))
    except ValueError:
        raise ValueError(f"footprint {text!r}: expected 'x1,y1;x2,y2;x3,y3' in metres (robot frame)") from None
    if len(verts) < 3:
        raise ValueError(f"footprint {text!r}: a polygon needs at least 3 vertices")
    return verts


def _polygon_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_clearance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance [m] of points (..., 2) to a simple polygon (M, 2): > 0 outside, < 0 inside."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a  # (M, 2)
    p = points[..., None, :]  # (..., 1, 2)
    ap = p - a  # (..., M, 2)
    denom = np.maximum((ab * ab).sum(-1), 1e-18)
    t = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    dist = np.sqrt(((p - closest) ** 2).sum(-1)).min(-1)
    # even-odd rule for inside
    py = points[..., 1][..., None]
    px = points[..., 0][..., None]
    ay, by = a[:, 1], b[:, 1]
    crosses = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (py - ay) * (b[:, 0] - a[:, 0]) / (by - ay)
    inside = (crosses & (px < x_at)).sum(-1) % 2 == 1
    return np.where(inside, -dist, dist)


def sweep_poses(v: Velocity3, length_m: float, rotation_time_s: float) -> np.ndarray:
    """Future robot poses (K, 3) [x, y, theta] in the current robot frame along the command's
    path: the body twist integrated exactly (SE(2) exponential) for a path of ``length_m``, or,
    for a pure rotation, for ``rotation_time_s``. Row 0 is the current pose."""
    vx, vy, wz = v
    speed = math.hypot(vx, vy)
    if speed >= MIN_SPEED_MPS:
        horizon = length_m / speed
        if abs(wz) * horizon > math.pi:  # a slow arc: half a turn is all that matters
            horizon = math.pi / abs(wz)
    elif abs(wz) >= MIN_WZ_RADPS:
        horizon = rotation_time_s
    else:
        return np.zeros((1, 3))
    n = max(speed * horizon / SWEEP_STEP_M, abs(wz) * horizon / SWEEP_STEP_RAD)
    k = int(min(MAX_SWEEP_POSES, max(2, math.ceil(n) + 1)))
    t = np.linspace(0.0, horizon, k)
    th = wz * t
    if abs(wz) < 1e-9:
        x, y = vx * t, vy * t
    else:
        s, c = np.sin(th), 1.0 - np.cos(th)
        x = (vx * s - vy * c) / wz
        y = (vx * c + vy * s) / wz
    return np.stack([x, y, th], axis=1)


@dataclass(frozen=True)
class Verdict:
    """state: ok | slowed | stopped; cmd: the command to pass on (vx, vy, wz); nearest_m:
    clearance of the nearest return from the current footprint [m] (inf = none); zone_point:
    the nearest counted point of the deciding zone (robot frame [m]) or None; message: why."""

    state: str
    cmd: Velocity3
    nearest_m: float
    zone_point: tuple[float, float] | None = None
    message: str = ""


@dataclass
class CollisionMonitor:
    """Checks a command against the latest scan points."""

    options: MonitorOptions = field(default_factory=MonitorOptions)

    def __post_init__(self) -> None:
        self._poly = np.asarray(self.options.polygon, dtype=np.float64) if self.options.polygon else None
        # farthest footprint point from the robot origin [m] (bounds what a rotation can sweep)
        self.extent_m = (float(np.hypot(self._poly[:, 0], self._poly[:, 1]).max()) * 2.0
                         if self._poly is not None else 0.0)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 2) to the footprint [m]."""
        if self._poly is None:
            return np.hypot(points[..., 0], points[..., 1]) - self.options.radius_m
        return polygon_clearance(points, self._poly)

    def sweep_clearance(self, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Clearance (K, N) of N points to the footprint at each of K poses."""
        dx = points[None, :, 0] - poses[:, None, 0]
        dy = points[None, :, 1] - poses[:, None, 1]
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        local = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)  # into each future robot frame
        return self.clearance(local)

    def zone_hits(self, points: np.ndarray, now_clear: np.ndarray, v: Velocity3, distance_m: float,
                  time_s: float, margin_m: float) -> np.ndarray:
        """Boolean mask (N,) of points inside the zone of command ``v`` that the motion approaches."""
        speed = math.hypot(v[0], v[1])
        # the margin surrounds the sweep, ahead too: sweep margin_m less, so the zone reaches
        # exactly distance_m + speed * time_s ahead of the footprint
        length = max(0.0, distance_m - margin_m) + speed * time_s
        poses = sweep_poses(v, length, time_s)
        hits = np.zeros(len(points), dtype=bool)
        if len(poses) < 2 or len(points) == 0:
            return hits
        # a swept footprint stays within `length` of the current one (rotation: within its own
        # extent): farther points cannot be in the zone, skip them
        reach = length + margin_m + (self.extent_m if abs(v[2]) >= MIN_WZ_RADPS else 0.0)
        near = np.flatnonzero(now_clear <= reach)
        if len(near) == 0:
            return hits
        swept = self.sweep_clearance(points[near], poses[1:]).min(axis=0)
        hits[near] = (swept <= margin_m) & (swept < now_clear[near] - 1e-6)
        return hits

    def check(self, points: np.ndarray, v: Velocity3) -> Verdict:
        """The verdict for command ``v`` (robot frame) given scan points (N, 2) [m]."""
        o = self.options
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        now_clear = self.clearance(points) if len(points) else np.zeros(0)
        nearest = float(now_clear.min()) if len(points) else math.inf
        if v == (0.0, 0.0, 0.0) or len(points) == 0:
            return Verdict("ok", v, nearest)
        stop = self.zone_hits(points, now_clear, v, o.stop_distance_m, o.stop_time_s, o.stop_margin_m)
        if stop.any():
            i = int(np.flatnonzero(stop)[np.argmin(now_clear[stop])])
            wz = v[2]
            if wz != 0.0 and self.zone_hits(points, now_clear, (0.0, 0.0, wz), 0.0, o.stop_time_s,
                                            o.stop_margin_m).any():
                wz = 0.0
            return Verdict("stopped", (0.0, 0.0, wz), nearest, (float(points[i, 0]), float(points[i, 1])),
                           f"obstacle {max(0.0, float(now_clear[i])):.2f} m from the footprint in the stop zone")
        speed = math.hypot(v[0], v[1])
        if speed > o.slow_speed_mps:
            slow = self.zone_hits(points, now_clear, v, o.slowdown_distance_m, o.slowdown_time_s,
                                  o.slowdown_margin_m)
            if slow.any():
                i = int(np.flatnonzero(slow)[np.argmin(now_clear[slow])])
                k = o.slow_speed_mps / speed
                return Verdict("slowed", (v[0] * k, v[1] * k, v[2] * k), nearest,
                               (float(points[i, 0]), float(points[i, 1])),
                               f"obstacle {max(0.0, float(now_clear[i])):.2f} m away: speed capped at "
                               f"{o.slow_speed_mps:.2f} m/s")
        return Verdict("ok", v, nearest)
