"""Velocity smoother: speed, acceleration and deadband limits per axis, and the deadman
(after Nav2's velocity_smoother, open loop).

Pure: ``step(target, now_s)`` with any monotonic clock [s]. Axes are the robot frame's
vx, vy [m/s] and wz [rad/s].

1. target: None (no fresh command: the deadman) -> zero; otherwise each axis with
   ``|value| < deadband`` -> 0, then clamped to ``[-max, max]``;
2. from the current velocity, each axis may change by at most ``accel * dt`` when its speed
   grows (same sign, larger magnitude) and ``decel * dt`` when it shrinks or reverses;
3. all axes move the SAME fraction of the way to the target (the most limited axis sets it),
   so an omnidirectional robot keeps its commanded direction while it speeds up or brakes;
4. ``dt`` is the time since the previous step, capped at ``max_dt_s`` (a long gap is not
   a licence for a big jump; the first step counts as such a gap).

``set_current`` tells the smoother what the base was actually commanded (the collision
monitor may have cut or scaled the output), so the next ramp starts from there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

Velocity3 = tuple[float, float, float]
ZERO: Velocity3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SmootherOptions:
    """Per-axis limits (vx, vy [m/s]; wz [rad/s]); accelerations [m/s^2, rad/s^2]."""

    max_vx_mps: float = 0.5          # |vx| limit [m/s]
    max_vy_mps: float = 0.5          # |vy| limit [m/s] (0 on a differential base)
    max_wz_radps: float = 1.5        # |wz| limit [rad/s]
    accel_vx_mps2: float = 1.0       # speeding up, vx [m/s^2]
    accel_vy_mps2: float = 1.0       # speeding up, vy [m/s^2]
    accel_wz_radps2: float = 3.0     # speeding up, wz [rad/s^2]
    decel_vx_mps2: float = 2.0       # braking, vx [m/s^2] (also the deadman's)
    decel_vy_mps2: float = 2.0       # braking, vy [m/s^2]
    decel_wz_radps2: float = 6.0     # braking, wz [rad/s^2]
    deadband_vx_mps: float = 0.01    # |vx| below this -> 0 [m/s]
    deadband_vy_mps: float = 0.01    # |vy| below this -> 0 [m/s]
    deadband_wz_radps: float = 0.02  # |wz| below this -> 0 [rad/s]
    max_dt_s: float = 0.1            # longest step used for the ramp [s]

    def __post_init__(self) -> None:
        for name in ("max_vx_mps", "max_vy_mps", "max_wz_radps", "deadband_vx_mps", "deadband_vy_mps",
                     "deadband_wz_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"smoother: {name} must be finite and >= 0, got {value!r}")
        for name in ("accel_vx_mps2", "accel_vy_mps2", "accel_wz_radps2", "decel_vx_mps2", "decel_vy_mps2",
                     "decel_wz_radps2", "max_dt_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"smoother: {name} must be finite and > 0, got {value!r}")

    @property
    def limits(self) -> Velocity3:
        return (self.max_vx_mps, self.max_vy_mps, self.max_wz_radps)

    @property
    def accels(self) -> Velocity3:
        return (self.accel_vx_mps2, self.accel_vy_mps2, self.accel_wz_radps2)

    @property
    def decels(self) -> Velocity3:
        return (self.decel_vx_mps2, self.decel_vy_mps2, self.decel_wz_radps2)

    @property
    def deadbands(self) -> Velocity3:
        return (self.deadband_vx_mps, self.deadband_vy_mps, self.deadband_wz_radps)

    def stop_time_s(self, v: Velocity3) -> float:
        """Time the deadman ramp needs to bring ``v`` to zero [s]."""
        return max(abs(x) / d for x, d in zip(v, self.decels))


def limit_target(target: Velocity3 | None, options: SmootherOptions) -> Velocity3:
    """Deadband then clamp (step 1); None -> zero."""
    if target is None:
        return ZERO
    out = []
    for value, band, lim in zip(target, options.deadbands, options.limits):
        value = 0.0 if abs(value) < band else value
        out.append(max(-lim, min(lim, value)))
    return (out[0], out[1], out[2])


@dataclass
class VelocitySmoother:
    """Ramps the output towards the (limited) target; ``current`` is the last output."""

    options: SmootherOptions = field(default_factory=SmootherOptions)

    def __post_init__(self) -> None:
        self.current: Velocity3 = ZERO
        self._last_s: float | None = None

    def reset(self) -> None:
        self.current = ZERO
        self._last_s = None

    def set_current(self, v: Velocity3) -> None:
        self.current = (float(v[0]), float(v[1]), float(v[2]))

    def step(self, target: Velocity3 | None, now_s: float) -> Velocity3:
        """One smoothing step at ``now_s`` towards ``target`` (None = deadman: brake to zero)."""
        o = self.options
        dt = o.max_dt_s if self._last_s is None else min(max(0.0, now_s - self._last_s), o.max_dt_s)
        self._last_s = now_s
        goal = limit_target(target, o)
        cur = self.current
        fraction = 1.0
        for c, g, acc, dec in zip(cur, goal, o.accels, o.decels):
            delta = g - c
            if delta == 0.0:
                continue
            speeding_up = c * g >= 0.0 and abs(g) > abs(c)
            allowed = (acc if speeding_up else dec) * dt
            fraction = min(fraction, allowed / abs(delta))
        out = tuple(c + fraction * (g - c) for c, g in zip(cur, goal))
        # snap tiny residues (float noise) so "stopped" is exactly zero
        out = tuple(0.0 if abs(v) < 1e-9 else v for v in out)
        self.current = (out[0], out[1], out[2])
        return self.current
