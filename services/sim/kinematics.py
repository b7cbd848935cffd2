"""Robot base kinematics: velocity clamping and pose integration. Pure functions, no state.

Velocities are robot frame (x forward, y left): vx, vy [m/s], wz [rad/s, CCW]. Poses are map
frame (x, y [m], theta [rad]).
- omni: an omnidirectional base (the thesis's robot) follows (vx, vy, wz);
- diff: a differential-drive base ignores vy (it cannot move sideways).
Integration is exact for constant velocities over a step (arc / rotated-translation form),
so results do not depend on the physics rate for constant commands.
"""

from __future__ import annotations

import math

KINEMATICS = ("omni", "diff")


def wrap_angle(theta: float) -> float:
    """Angle [rad] wrapped to (-pi, pi]."""
    wrapped = math.atan2(math.sin(theta), math.cos(theta))
    return math.pi if wrapped == -math.pi else wrapped


def clamp_velocity(
    vx: float, vy: float, wz: float, kinematics: str, max_vx_mps: float, max_vy_mps: float, max_wz_radps: float
) -> tuple[float, float, float]:
    """Clamp each component to its limit; vy -> 0 for a diff base."""
    vx = max(-max_vx_mps, min(max_vx_mps, vx))
    vy = 0.0 if kinematics == "diff" else max(-max_vy_mps, min(max_vy_mps, vy))
    wz = max(-max_wz_radps, min(max_wz_radps, wz))
    return vx, vy, wz


def integrate(x: float, y: float, theta: float, vx: float, vy: float, wz: float, dt_s: float) -> tuple[float, float, float]:
    """Pose after moving ``dt_s`` seconds at constant robot-frame velocity (vx, vy, wz)."""
    dth = wz * dt_s
    if abs(dth) < 1e-9:
        # straight line; use the mid heading for second-order accuracy
        mid = theta + 0.5 * dth
        c, s = math.cos(mid), math.sin(mid)
        dx_r, dy_r = vx * dt_s, vy * dt_s
    else:
        # exact: integrate R(theta + w t) [vx, vy] over t in [0, dt]
        s0, c0 = math.sin(theta), math.cos(theta)
        s1, c1 = math.sin(theta + dth), math.cos(theta + dth)
        ix = (s1 - s0) / wz  # integral of cos
        iy = (c0 - c1) / wz  # integral of sin
        return (x + vx * ix - vy * iy, y + vx * iy + vy * ix, wrap_angle(theta + dth))
    return (x + c * dx_r - s * dy_r, y + s * dx_r + c * dy_r, wrap_angle(theta + dth))
