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
  Clearance is exact: the distance from the disc's centre (wherever it is inside its pixel)
  to the nearest occupied pixel SQUARE (side = the resolution), not rounded to pixel centres
  (``disc_clearance_px``). A distance transform of the pixel centres only bounds it, so that
  only poses near a wall look at the pixels around them.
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


SQRT_HALF = math.sqrt(0.5)


def wall_grid(occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(occ_pad bool[H+2, W+2]: occupied pixels with a ring of wall around the image,
    centre_px f4[H, W]: distance from each pixel centre to the nearest occupied pixel centre [px])."""
    import cv2

    h, w = occupied.shape
    occ = np.ones((h + 2, w + 2), dtype=bool)
    occ[1:-1, 1:-1] = occupied
    centre = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return occ, centre


def disc_clearance_px(occ_pad: np.ndarray, centre_px: np.ndarray, row: float, col: float, cap_px: float) -> float:
    """Exact distance [px] from the point (row, col) (continuous pixel coordinates: pixel (r, c)
    is the square [r, r+1] x [c, c+1]) to the nearest occupied pixel square of ``occ_pad``
    (``wall_grid``), when it is below ``cap_px``; otherwise a lower bound >= ``cap_px``.
    0 outside the image.

    The pixel centre's distance D to the nearest occupied centre bounds it (the point lies
    ``off`` from its pixel centre; a square reaches sqrt(1/2) from its centre):
    D - off - sqrt(1/2) <= clearance <= D + off. Only within that reach are squares examined.
    """
    h, w = centre_px.shape
    r = math.floor(row)
    c = math.floor(col)
    if not (0 <= r < h and 0 <= c < w):
        return 0.0
    d = float(centre_px[r, c])
    off = math.hypot(row - (r + 0.5), col - (c + 0.5))
    low = d - off - SQRT_HALF
    if low >= cap_px:
        return low
    reach = min(d + off, cap_px)
    pr = row + 1.0  # padded coordinates
    pc = col + 1.0
    i0 = max(int(math.floor(pr - reach)), 0)
    i1 = min(int(math.floor(pr + reach)), h + 1)
    j0 = max(int(math.floor(pc - reach)), 0)
    j1 = min(int(math.floor(pc + reach)), w + 1)
    ii, jj = np.nonzero(occ_pad[i0:i1 + 1, j0:j1 + 1])
    if len(ii) == 0:
        return max(low, cap_px)
    ii = ii + i0
    jj = jj + j0
    dy = np.maximum(np.maximum(ii - pr, pr - (ii + 1)), 0.0)
    dx = np.maximum(np.maximum(jj - pc, pc - (jj + 1)), 0.0)
    best = math.sqrt(float(np.min(dx * dx + dy * dy)))
    return best if best < cap_px else max(low, cap_px)


def disc_clearance_many(occ_pad: np.ndarray, centre_px: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                        cap_px: float) -> np.ndarray:
    """``disc_clearance_px`` for many points at once (vectorised; same values)."""
    h, w = centre_px.shape
    rows = np.asarray(rows, dtype=np.float64).ravel()
    cols = np.asarray(cols, dtype=np.float64).ravel()
    r = np.floor(rows).astype(np.int64)
    c = np.floor(cols).astype(np.int64)
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    out = np.zeros(len(rows))
    d = centre_px[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)].astype(np.float64)
    off = np.hypot(rows - (r + 0.5), cols - (c + 0.5))
    low = d - off - SQRT_HALF
    out[inside] = low[inside]
    todo = np.flatnonzero(inside & (low < cap_px))
    k = int(math.ceil(cap_px)) + 1
    span = np.arange(-k, k + 1)
    for start in range(0, len(todo), 4096):
        idx = todo[start:start + 4096]
        pr = rows[idx] + 1.0
        pc = cols[idx] + 1.0
        ii = np.floor(pr).astype(np.int64)[:, None, None] + span[None, :, None]
        jj = np.floor(pc).astype(np.int64)[:, None, None] + span[None, None, :]
        ii_c = np.clip(ii, 0, h + 1)
        jj_c = np.clip(jj, 0, w + 1)
        occ = occ_pad[ii_c, jj_c]
        dy = np.maximum(np.maximum(ii - pr[:, None, None], pr[:, None, None] - (ii + 1)), 0.0)
        dx = np.maximum(np.maximum(jj - pc[:, None, None], pc[:, None, None] - (jj + 1)), 0.0)
        d2 = np.where(occ, dx * dx + dy * dy, np.inf).reshape(len(idx), -1)
        best = np.sqrt(d2.min(axis=1))
        out[idx] = np.where(best < cap_px, best, np.maximum(low[idx], cap_px))
    return out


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
        self.map = map_image
        self.options = sim_options or SimOptions()
        self.scan_model = ScanModel(map_image, scan_options or ScanModelOptions(), seed=seed)
        # Exact clearance (``disc_clearance_px``): occupied pixel squares, the image border a wall
        # (a ring of occupied pixels just outside the image); the centres' distance transform
        # bounds it. _clearance_m [m]: per pixel centre, centre distance - half a pixel (an
        # approximation used by benches to pick free poses and paths, not by the physics).
        self._occ_pad, self._centre_px = wall_grid(map_image.occupied)
        self._clearance_m = np.maximum(self._centre_px - 0.5, 0.0).astype(np.float64) * map_image.resolution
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
        """Exact distance [m] from (x, y) to the nearest occupied pixel square (0 outside the
        image), when below robot radius + 0.5 m; beyond that a lower bound of at least that."""
        row, col = self.map.world_to_pixel(x, y)
        res = self.map.resolution
        cap = (self.options.robot_radius_m + 0.5) / res
        return disc_clearance_px(self._occ_pad, self._centre_px, row, col, cap) * res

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
