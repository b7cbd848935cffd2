"""The simulated world: one round robot on a map, its base kinematics and its lidar.

- Time is SIM time (``time_s``), advanced only by ``step(dt_s)``; the service scales wall
  time by its speed factor, tests call ``step`` directly.
- ``command(vx, vy, wz, now_s)`` sets the robot-frame velocity (clamped to the limits; vy
  ignored by a diff base). Non-finite values are rejected (returns False, no change).
  Deadman: once ``deadman_s`` of sim time passed since the last command, the robot stops.
- ``step`` integrates in sub-steps of at most 1 / ``physics_hz`` s (>= 50 Hz).
- Collision: the robot is a disc of ``robot_radius_m``. A sub-step whose end position (or
  a point along it, for long sub-steps) is closer than the radius to an occupied pixel, or
  leaves the image (the image border counts as a wall), does not translate; the rotation
  still happens (a disc can always turn in place). Unknown pixels are obstacle-free.
  Clearance is a distance transform of the occupied pixels, accurate to about half a pixel.
- ``collisions`` counts blocked-move EPISODES: it increments when a commanded translation
  gets blocked after the previous one moved (or after a stop), not once per physics step;
  pushing against a wall for 3 s counts 1, backing off and hitting it again counts 2.
No zenoh, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.sim import kinematics as kin
from services.maps.map_io import MapImage
from services.sim.scan_model import ScanModel, ScanModelOptions


class StartPoseError(ValueError):
    """The requested robot pose is inside (or too close to) an obstacle or outside the map."""


@dataclass(frozen=True)
class SimOptions:
    """Robot base and physics parameters."""

    kinematics: str = "omni"  # "omni" (vx, vy, wz; the thesis's base) or "diff" (vx, wz)
    robot_radius_m: float = 0.2  # collision disc radius [m]
    max_vx_mps: float = 0.5  # |vx| limit [m/s]
    max_vy_mps: float = 0.5  # |vy| limit [m/s] (omni only)
    max_wz_radps: float = 1.5  # |wz| limit [rad/s]
    deadman_s: float = 0.5  # stop when no command arrived for this long [s, sim time]
    physics_hz: float = 50.0  # integration rate [Hz, sim time], >= 50

    def __post_init__(self) -> None:
        if self.kinematics not in kin.KINEMATICS:
            raise ValueError(f"sim: kinematics must be one of {', '.join(kin.KINEMATICS)}, got {self.kinematics!r}")
        for name in ("robot_radius_m", "max_vx_mps", "max_vy_mps", "max_wz_radps", "deadman_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"sim: {name} must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.physics_hz) and self.physics_hz >= 50.0):
            raise ValueError(f"sim: physics_hz must be >= 50, got {self.physics_hz!r}")


class World:
    """Robot + map + lidar, advanced in sim time."""

    def __init__(
        self,
        map_image: MapImage,
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
        sim_options: SimOptions | None = None,
        scan_options: ScanModelOptions | None = None,
        seed: int = 0,
    ):
        import cv2

        self.map = map_image
        self.options = sim_options or SimOptions()
        self.scan_model = ScanModel(map_image, scan_options or ScanModelOptions(), seed=seed)
        # Clearance [m] from each pixel centre to the nearest occupied pixel's edge; the image
        # border is a wall (a ring of occupied pixels just outside the image).
        h, w = map_image.occupied.shape
        free = np.ones((h + 2, w + 2), dtype=np.uint8)
        free[0, :] = free[-1, :] = 0
        free[:, 0] = free[:, -1] = 0
        free[1:-1, 1:-1] = (~map_image.occupied).astype(np.uint8)
        dist_px = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
        self._clearance_m = np.maximum(dist_px - 0.5, 0.0).astype(np.float64) * map_image.resolution
        self.time_s = 0.0
        self.collisions = 0
        self._cmd = (0.0, 0.0, 0.0)
        self._last_cmd_s = -math.inf
        self._vel = (0.0, 0.0, 0.0)
        self._blocked = False
        x, y, theta = (float(v) for v in start)
        self._check_pose(x, y, "start pose", theta)
        self._pose = (x, y, kin.wrap_angle(theta))

    # -- state ---------------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        """(x [m], y [m], theta [rad]) in the map frame."""
        return self._pose

    @property
    def velocity(self) -> tuple[float, float, float]:
        """Achieved robot-frame (vx, vy, wz) of the last physics sub-step (0 translation if blocked)."""
        return self._vel

    @property
    def commanded(self) -> tuple[float, float, float]:
        """The current (clamped) command, zero after the deadman expired."""
        return self._command_at(self.time_s)

    def _command_at(self, t_s: float) -> tuple[float, float, float]:
        if t_s - self._last_cmd_s > self.options.deadman_s:
            return (0.0, 0.0, 0.0)
        return self._cmd

    def clearance_m(self, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the nearest obstacle edge (0 outside the image)."""
        row, col = self.map.world_to_pixel(x, y)
        r, c = int(math.floor(row)), int(math.floor(col))
        if not (0 <= r < self.map.height and 0 <= c < self.map.width):
            return 0.0
        return float(self._clearance_m[r, c])

    def collides(self, x: float, y: float) -> bool:
        """True when a robot disc centred at (x, y) would overlap an obstacle or leave the map."""
        return self.clearance_m(x, y) < self.options.robot_radius_m

    def _check_pose(self, x: float, y: float, what: str, theta: float = 0.0) -> None:
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            raise StartPoseError(f"{what} ({x}, {y}, {theta}) is not finite")
        row, col = self.map.world_to_pixel(x, y)
        if not (0 <= row < self.map.height and 0 <= col < self.map.width):
            raise StartPoseError(
                f"{what} ({x:.2f}, {y:.2f}) is outside the map (x {self.map.origin_x:.2f}..{self.map.origin_x + self.map.width_m:.2f}, "
                f"y {self.map.origin_y:.2f}..{self.map.origin_y + self.map.height_m:.2f} m); pick a point inside it"
            )
        if self.collides(x, y):
            raise StartPoseError(
                f"{what} ({x:.2f}, {y:.2f}) is inside or within the robot radius "
                f"({self.options.robot_radius_m:g} m) of an obstacle (clearance {self.clearance_m(x, y):.2f} m); "
                "pick a free point"
            )

    # -- control -------------------------------------------------------------------------------
    def set_options(self, sim_options: SimOptions) -> None:
        """Replace base/physics options at run time (limits, radius, kinematics)."""
        self.options = sim_options
        self._cmd = kin.clamp_velocity(*self._cmd, sim_options.kinematics, sim_options.max_vx_mps,
                                       sim_options.max_vy_mps, sim_options.max_wz_radps)

    def update_options(self, **changes) -> SimOptions:
        """``set_options(replace(options, **changes))``; returns the new options."""
        self.set_options(replace(self.options, **changes))
        return self.options

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Teleport the robot; raises StartPoseError if the pose is not free."""
        self._check_pose(float(x), float(y), "pose", float(theta))
        self._pose = (float(x), float(y), kin.wrap_angle(float(theta)))

    def command(self, vx: float, vy: float, wz: float, now_s: float | None = None) -> bool:
        """Set the robot-frame velocity command at sim time ``now_s`` (default: ``time_s``).

        Returns False (and changes nothing) when any value is not finite.
        """
        if not all(math.isfinite(float(v)) for v in (vx, vy, wz)):
            return False
        o = self.options
        self._cmd = kin.clamp_velocity(float(vx), float(vy), float(wz), o.kinematics, o.max_vx_mps, o.max_vy_mps, o.max_wz_radps)
        self._last_cmd_s = self.time_s if now_s is None else float(now_s)
        return True

    def stop(self) -> None:
        """Zero the command at once."""
        self._cmd = (0.0, 0.0, 0.0)

    # -- physics -------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance sim time by ``dt_s`` seconds, in sub-steps of at most 1 / physics_hz."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            return
        n = max(1, int(math.ceil(dt_s * self.options.physics_hz - 1e-9)))
        h = dt_s / n
        for _ in range(n):
            self._substep(h)

    def _substep(self, h: float) -> None:
        vx, vy, wz = self._command_at(self.time_s + 0.5 * h)  # deadman judged mid-step: stops on time
        x, y, theta = self._pose
        self.time_s += h
        if vx == 0.0 and vy == 0.0:
            self._blocked = False
            if wz == 0.0:
                self._vel = (0.0, 0.0, 0.0)
                return
        nx, ny, nth = kin.integrate(x, y, theta, vx, vy, wz, h)
        if (vx != 0.0 or vy != 0.0) and self._path_blocked(x, y, nx, ny):
            if not self._blocked:
                self.collisions += 1
            self._blocked = True
            self._pose = (x, y, kin.wrap_angle(theta + wz * h))
            self._vel = (0.0, 0.0, wz)
            return
        if vx != 0.0 or vy != 0.0:
            self._blocked = False
        self._pose = (nx, ny, nth)
        self._vel = (vx, vy, wz)

    def _path_blocked(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        length = math.hypot(x1 - x0, y1 - y0)
        pieces = max(1, int(math.ceil(length / (0.5 * self.map.resolution))))
        radius = self.options.robot_radius_m
        before = self.clearance_m(x0, y0)
        for k in range(1, pieces + 1):
            f = k / pieces
            c = self.clearance_m(x0 + f * (x1 - x0), y0 + f * (y1 - y0))
            # a move that ends closer than the radius is blocked, unless it increases the
            # clearance (lets a robot that got too close, e.g. after a radius change, back off)
            if c < radius and (c <= before or c == 0.0):
                return True
        return False

    # -- sensing -------------------------------------------------------------------------------
    def scan(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One lidar revolution at the current pose: (angles_rad, ranges_m, quality); see ScanModel."""
        return self.scan_model.scan(*self._pose)
