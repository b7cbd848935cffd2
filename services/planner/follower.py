"""Path following for omnidirectional and differential-drive bases (pure, no I/O).

Both controllers chase a *look-ahead point*: the point ``lookahead_m`` further along
the path than the robot's projection on it. When a ``segment_ok`` check is given
(the navigator passes the decomposition's clearance field), the look-ahead is shortened
until the straight line robot -> look-ahead point keeps the robot's clearance, so
shortcuts never cut a corner into a wall.

- omni (the thesis's robot): velocity straight towards the look-ahead point in the
  robot frame (vx, vy); heading held (wz = 0), which suits a 360-degree lidar.
- diff: regulated pure pursuit (Coulter, "Implementation of the Pure Pursuit Path Tracking
  Algorithm", CMU-RI-TR-92-01, 1992; Macenski et al., "Regulated Pure Pursuit for Robot
  Path Tracking", 2023, Nav2's controller) on the same shortcut: the local path is the
  straight line robot -> look-ahead point, and the robot steers onto it with pure pursuit
  at a *steering look-ahead* scaled with speed (Nav2's velocity-scaled look-ahead:
  ``speed * steer_lookahead_s``, at least ``min_steer_lookahead_m``, at most the point's
  distance): curvature 2 sin(alpha) / l, alpha the point's bearing, wz = v * curvature. The
  speed is regulated down on tight arcs (radius below ``regulated_min_radius_m``: v scales
  with radius / that) and never lets wz exceed its limit; rotation in place when the point
  is more than ``rotate_in_place_rad`` off the heading (Nav2's rotate-to-heading: a diff
  base cannot move sideways, it turns first, then drives).
  Why the two look-aheads: with one (curvature 2 sin(alpha) / L to the 1 m point) the robot
  turns onto a new shortcut along a wide arc tangent to its heading, which is longer than
  the shortcut (L alpha / sin(alpha)) and, at every corner of a maze, gave back most of what
  the shortcut saved: +5.6 % over the optimum on the maze against +0.4 % for omni, the same
  plans (``lasernav bench planner --parts costmap --no-slam --kinematics diff``). Steering
  at l = 0.2 m (0.4 m/s x 0.5 s) joins the shortcut within ~l: +1.0 %, no turns in place
  on the way, the same time.

Speed: ``max_speed_mps``, scaled down linearly within ``slow_down_m`` of the goal
(never below ``min_speed_mps``), and zero inside ``goal_tolerance_m`` (``at_goal``), so
the robot does not oscillate around the goal: it stops once and the navigator latches
``reached``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

KINEMATICS = ("omni", "diff")


@dataclass(frozen=True)
class FollowerOptions:
    """Controller parameters."""

    kinematics: str = "omni"  # omni | diff
    max_speed_mps: float = 0.40  # translational speed limit [m/s]
    min_speed_mps: float = 0.06  # floor of the slow-down ramp [m/s]
    max_wz_radps: float = 1.0  # rotation speed limit [rad/s]
    lookahead_m: float = 1.0  # look-ahead distance along the path [m]
    goal_tolerance_m: float = 0.10  # distance to the goal that counts as reached [m]
    slow_down_m: float = 0.60  # ramp speed down within this distance of the goal [m]
    rotate_in_place_rad: float = 0.9  # diff: turn in place above this heading error [rad]
    regulated_min_radius_m: float = 0.9  # diff: arcs tighter than this slow down proportionally [m]
    steer_lookahead_s: float = 0.5  # diff: steering look-ahead = speed x this (Nav2's lookahead_time) [s]
    min_steer_lookahead_m: float = 0.15  # diff: ... but never shorter than this [m]

    def __post_init__(self) -> None:
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be omni or diff, got {self.kinematics!r}")
        for name in ("max_speed_mps", "max_wz_radps", "lookahead_m", "goal_tolerance_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not (0 <= self.min_speed_mps <= self.max_speed_mps):
            raise ValueError("min_speed_mps must be within 0..max_speed_mps")
        for name in ("steer_lookahead_s", "min_steer_lookahead_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0")


@dataclass(frozen=True)
class FollowCommand:
    """One control step.

    vx, vy [m/s] robot frame; wz [rad/s]; target (x, y) the look-ahead point [m, map];
    remaining_m: path length from the robot's projection to the end [m];
    at_goal: the end is within goal tolerance (the command is zero).
    """

    vx: float
    vy: float
    wz: float
    target: tuple[float, float]
    remaining_m: float
    at_goal: bool


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def project_on_path(points: np.ndarray, x: float, y: float) -> tuple[float, np.ndarray]:
    """Arc length [m] of the closest point of the polyline to (x, y), and cumulative lengths."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    seg = np.diff(p, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    if len(p) < 2:
        return 0.0, cum
    rel = np.array([x, y]) - p[:-1]
    denom = np.where(seg_len > 0, seg_len ** 2, 1.0)
    t = np.clip((rel * seg).sum(axis=1) / denom, 0.0, 1.0)
    closest = p[:-1] + seg * t[:, None]
    d2 = ((closest - np.array([x, y])) ** 2).sum(axis=1)
    i = int(np.argmin(d2))
    return float(cum[i] + t[i] * seg_len[i]), cum


def point_at(points: np.ndarray, cum: np.ndarray, s: float) -> tuple[float, float]:
    """Point at arc length s [m] along the polyline (clamped to its ends)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) == 1 or s <= 0:
        return float(p[0, 0]), float(p[0, 1])
    if s >= cum[-1]:
        return float(p[-1, 0]), float(p[-1, 1])
    i = int(np.searchsorted(cum, s, side="right") - 1)
    i = min(i, len(p) - 2)
    seg = cum[i + 1] - cum[i]
    t = 0.0 if seg <= 0 else (s - cum[i]) / seg
    q = p[i] + t * (p[i + 1] - p[i])
    return float(q[0]), float(q[1])


def follow(
    pose: tuple[float, float, float],
    points: np.ndarray,
    options: FollowerOptions,
    segment_ok: Callable[[float, float, float, float], bool] | None = None,
) -> FollowCommand:
    """Velocity command that moves the robot at ``pose`` (x, y, theta) along ``points`` (f[N, 2], map)."""
    x, y, theta = pose
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    end = (float(pts[-1, 0]), float(pts[-1, 1]))
    s_robot, cum = project_on_path(pts, x, y)
    d_end = math.hypot(end[0] - x, end[1] - y)
    remaining = max(float(cum[-1] - s_robot), d_end if cum[-1] - s_robot < 1e-6 else 0.0)
    if d_end <= options.goal_tolerance_m:
        return FollowCommand(0.0, 0.0, 0.0, end, d_end, True)

    # look-ahead point, shortened until the straight line to it is clear
    look = options.lookahead_m
    target = point_at(pts, cum, s_robot + look)
    if segment_ok is not None:
        while look > 0.05 and not segment_ok(x, y, target[0], target[1]):
            look *= 0.5
            target = point_at(pts, cum, s_robot + look)
    dx, dy = target[0] - x, target[1] - y
    dist = math.hypot(dx, dy)
    if dist < 1e-9:
        target = end
        dx, dy = end[0] - x, end[1] - y
        dist = math.hypot(dx, dy)

    ramp = min(1.0, min(remaining, d_end) / options.slow_down_m) if options.slow_down_m > 0 else 1.0
    speed = max(options.min_speed_mps, options.max_speed_mps * ramp)
    speed = min(speed, options.max_speed_mps)
    c, s = math.cos(theta), math.sin(theta)
    lx, ly = c * dx + s * dy, -s * dx + c * dy  # look-ahead point in the robot frame
    if options.kinematics == "omni":
        return FollowCommand(speed * lx / dist, speed * ly / dist, 0.0, target, remaining, False)

    alpha = math.atan2(ly, lx)
    if abs(alpha) > options.rotate_in_place_rad:
        wz = math.copysign(options.max_wz_radps, alpha)
        return FollowCommand(0.0, 0.0, wz, target, remaining, False)
    # steer onto the straight line robot -> look-ahead point (the shortcut omni drives) with a
    # look-ahead along it scaled with speed: curvature 2 sin(alpha) / l (module docstring)
    steer = min(dist, max(options.min_steer_lookahead_m, speed * options.steer_lookahead_s))
    curvature = 2.0 * math.sin(alpha) / max(steer, 1e-9)
    v = speed
    radius = 1.0 / abs(curvature) if abs(curvature) > 1e-9 else math.inf
    if radius < options.regulated_min_radius_m:  # regulated: slower on tight arcs
        v = max(options.min_speed_mps, v * radius / options.regulated_min_radius_m)
    wz = v * curvature
    if abs(wz) > options.max_wz_radps:  # keep the arc: slow down instead of saturating
        v *= options.max_wz_radps / abs(wz)
        wz = math.copysign(options.max_wz_radps, wz)
    return FollowCommand(v, 0.0, wz, target, remaining, False)


def simulate(
    start: tuple[float, float, float],
    points: np.ndarray,
    options: FollowerOptions,
    dt_s: float = 0.05,
    max_steps: int = 4000,
) -> tuple[np.ndarray, bool]:
    """Integrate an ideal base under ``follow`` (tests, docs): (poses f[M, 3], reached)."""
    x, y, th = start
    out = [(x, y, th)]
    for _ in range(max_steps):
        cmd = follow((x, y, th), points, options)
        if cmd.at_goal:
            return np.array(out), True
        c, s = math.cos(th), math.sin(th)
        x += (c * cmd.vx - s * cmd.vy) * dt_s
        y += (s * cmd.vx + c * cmd.vy) * dt_s
        th = _wrap(th + cmd.wz * dt_s)
        out.append((x, y, th))
    return np.array(out), False
