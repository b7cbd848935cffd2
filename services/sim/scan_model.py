"""A1M8-true scan model: one lidar revolution cast against a map image.

What a revolution looks like (as the RPLIDAR A1M8 reports it, standard/HQ node format):
- a random number of samples N, uniform in [samples_min, samples_max] (530..630),
  drawn anew for every revolution;
- device angles in degrees CLOCKWISE from the lidar front, strictly increasing over the
  revolution in [0, 360): the revolution starts at the zero crossing with a random phase
  in [0.2, 0.8) step and every sample carries a small angular jitter (+-0.2 step), where
  step = 360 / N;
- range from the lidar centre to the first occupied pixel along the ray; no hit within
  ``range_max_m`` (8 m) or a hit closer than ``range_min_m`` (0.15 m) -> 0.0 ("no return",
  as the device: it never reports a phantom max-range wall);
- gaussian range noise, std = ``noise_std_m + noise_std_frac * range`` (defaults 5 mm +
  0.5 %: 1 cm at 1 m, 4.5 cm at 8 m; the A1M8 datasheet gives 1 % below 3 m, 2-2.5 %
  beyond);
- quality byte as the SDK's HQ node: (6-bit quality) << 2, ``quality_hit`` (47 << 2 = 188,
  the value an A1M8 reports for a solid return) for hits, 0 for no return.

Angles returned are ROBOT frame, CCW radians in (-pi, pi], in the order the device measured
them (``robot = lidar_yaw - device``), ready for ``schemas.Scan.from_polar``. An obstacle on
the robot's left (+y) is at device angle 270 deg.

Ray casting (``raycast="dda"``, the default): exact grid traversal of all rays at once, in
chunks of 32 px of ray length, starting at the free radius around the lidar (from a
distance transform of the map): each chunk's column and row boundary crossings are
generated arithmetically, the pixel entered at each crossing looked up, and the earliest
crossing into an occupied pixel is the range - exact for square pixels. The alternative
``"march"`` (fixed 0.5 px steps + 5 bisection steps, ~1.3-1.8x faster) clips pixel corners
on about 0.3 % of rays and is kept for comparison (``lasernav bench sim`` measures both); a
distance-transform sphere tracer was 3-6x slower than marching on these maps, because rays
running along walls take many tiny steps. Rays that leave the image
see nothing. Unknown pixels are transparent. No motion distortion: the whole revolution is
cast from one pose. No zenoh, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.maps.map_io import MapImage

QUALITY_HIT = 47 << 2  # 188: A1M8 quality byte of a solid return
RAYCAST_METHODS = ("dda", "march")


@dataclass(frozen=True)
class ScanModelOptions:
    """Scan model parameters."""

    samples_min: int = 530  # fewest samples per revolution
    samples_max: int = 630  # most samples per revolution (inclusive)
    range_min_m: float = 0.15  # closer hits are reported as no return (0.0)
    range_max_m: float = 8.0  # effective range; nothing hit within it -> no return (0.0)
    noise_std_m: float = 0.005  # constant part of the gaussian range noise std [m]
    noise_std_frac: float = 0.005  # range-proportional part of the noise std [fraction of range]
    rate_hz: float = 7.0  # revolutions per second (scan_time = 1 / rate_hz)
    lidar_yaw_rad: float = 0.0  # lidar front relative to robot +x, CCW [rad]
    angle_jitter_frac: float = 0.2  # per-sample angular jitter, fraction of the angular step
    dropout_prob: float = 0.0  # chance that a hit is reported as no return anyway
    quality_hit: int = QUALITY_HIT  # quality byte of a hit (0 for no return)
    raycast: str = "dda"  # "dda" (exact grid traversal) or "march" (fixed step + bisection)
    step_px: float = 0.5  # ray-marching step [px] ("march" only)

    def __post_init__(self) -> None:
        if not (1 <= self.samples_min <= self.samples_max):
            raise ValueError(f"scan model: need 1 <= samples_min <= samples_max, got {self.samples_min}, {self.samples_max}")
        if not (0.0 <= self.range_min_m < self.range_max_m) or not math.isfinite(self.range_max_m):
            raise ValueError(f"scan model: need 0 <= range_min_m < range_max_m (finite), got {self.range_min_m}, {self.range_max_m}")
        if self.noise_std_m < 0 or self.noise_std_frac < 0:
            raise ValueError("scan model: noise std must be >= 0")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"scan model: rate_hz must be > 0, got {self.rate_hz}")
        if not math.isfinite(self.lidar_yaw_rad):
            raise ValueError(f"scan model: lidar_yaw_rad must be finite, got {self.lidar_yaw_rad}")
        if not (0.0 <= self.angle_jitter_frac <= 0.25):
            raise ValueError("scan model: angle_jitter_frac must be in [0, 0.25] (keeps angles increasing)")
        if not (0.0 <= self.dropout_prob <= 1.0):
            raise ValueError("scan model: dropout_prob must be in [0, 1]")
        if not (0 <= self.quality_hit <= 255):
            raise ValueError("scan model: quality_hit must be a byte")
        if self.raycast not in RAYCAST_METHODS:
            raise ValueError(f"scan model: raycast must be one of {', '.join(RAYCAST_METHODS)}")
        if not (0.05 <= self.step_px <= 1.0):
            raise ValueError("scan model: step_px must be in [0.05, 1]")

    @property
    def scan_time_s(self) -> float:
        """Duration of one revolution [s]."""
        return 1.0 / self.rate_hz


class RayCaster:
    """Vectorised ray casting against the occupied pixels of a MapImage."""

    def __init__(self, map_image: MapImage, step_px: float = 0.5, chunk_steps: int = 48, method: str = "dda",
                 chunk_px: float = 32.0):
        import cv2

        if method not in RAYCAST_METHODS:
            raise ValueError(f"ray casting method must be one of {', '.join(RAYCAST_METHODS)}, got {method!r}")
        self.method = method
        self.chunk_px = chunk_px
        self.map = map_image
        self.step_px = float(step_px)
        self.chunk_steps = int(chunk_steps)
        h, w = map_image.occupied.shape
        self.h, self.w = h, w
        # One ring of free padding: clipped out-of-image indices land on it and see nothing.
        pad = np.zeros((h + 2, w + 2), dtype=bool)
        pad[1:-1, 1:-1] = map_image.occupied
        self._pad = pad
        self._flat = pad.ravel()
        self._pw = w + 2
        # Free radius [px] around every pixel centre (distance to the nearest occupied pixel centre).
        if map_image.occupied.any():
            self._dist_px = cv2.distanceTransform((~map_image.occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        else:
            self._dist_px = np.full((h, w), float(h + w), dtype=np.float32)

    def _occ(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Occupancy at continuous pixel coordinates (out of image -> False)."""
        r = np.clip(np.floor(rows).astype(np.int64) + 1, 0, self.h + 1)
        c = np.clip(np.floor(cols).astype(np.int64) + 1, 0, self.w + 1)
        return self._flat[r * self._pw + c]

    def _occ_idx(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Occupancy at integer-valued pixel indices given as floats (out of image -> False)."""
        r = np.clip(rows.astype(np.int64) + 1, 0, self.h + 1)
        c = np.clip(cols.astype(np.int64) + 1, 0, self.w + 1)
        return self._flat[r * self._pw + c]

    def free_radius_px(self, row: float, col: float) -> float:
        """Lower bound on the distance [px] from (row, col) to any occupied pixel boundary."""
        r, c = int(math.floor(row)), int(math.floor(col))
        if not (0 <= r < self.h and 0 <= c < self.w):
            return 0.0
        # pixel-centre distance, minus the offset to our centre and half a pixel diagonal
        return max(0.0, float(self._dist_px[r, c]) - 1.5)

    def cast(self, x: float, y: float, angles_world_rad: np.ndarray, max_range_m: float) -> np.ndarray:
        """Distance [m] to the first occupied pixel along each ray from (x, y); inf = no hit."""
        if self.method == "march":
            return self.cast_march(x, y, angles_world_rad, max_range_m)
        return self.cast_dda(x, y, angles_world_rad, max_range_m)

    def cast_dda(self, x: float, y: float, angles_world_rad: np.ndarray, max_range_m: float) -> np.ndarray:
        """Exact grid traversal, all rays at once, in chunks of ``chunk_px`` of ray length.

        Per chunk, every ray's crossings of vertical and of horizontal pixel boundaries are
        generated arithmetically; the pixel entered at each crossing is looked up, and the
        earliest crossing into an occupied pixel (over both kinds) is the range: exact for
        square pixels, no corner is ever skipped, no sorting needed.
        """
        res = self.map.resolution
        row0, col0 = self.map.world_to_pixel(x, y)
        n = angles_world_rad.shape[0]
        out = np.full(n, np.inf)
        if n == 0:
            return out
        if self._occ(np.array([row0]), np.array([col0]))[0]:
            out[:] = 0.0  # inside an obstacle: everything is "hit" at zero range
            return out
        dc = np.cos(angles_world_rad)
        dr = np.sin(angles_world_rad)
        fin_c = np.abs(dc) > 1e-12
        fin_r = np.abs(dr) > 1e-12
        inv_c = np.where(fin_c, 1.0 / np.where(fin_c, np.abs(dc), 1.0), 1.0)  # ray length per column crossed
        inv_r = np.where(fin_r, 1.0 / np.where(fin_r, np.abs(dr), 1.0), 1.0)
        fx, fy = col0 - math.floor(col0), row0 - math.floor(row0)
        tx0 = np.where(fin_c, np.where(dc > 0, 1.0 - fx, fx) * inv_c, np.inf)  # first column boundary
        ty0 = np.where(fin_r, np.where(dr > 0, 1.0 - fy, fy) * inv_r, np.inf)  # first row boundary
        max_px = max_range_m / res
        chunk = float(self.chunk_px)
        ks = np.arange(int(math.ceil(chunk)) + 2, dtype=np.float64)
        active = np.arange(n)
        t0 = min(self.free_radius_px(row0, col0), max_px)
        while active.size and t0 < max_px:
            t1 = min(t0 + chunk, max_px)
            a = active
            kx = np.maximum(0.0, np.ceil((t0 - tx0[a]) / inv_c[a]))
            ky = np.maximum(0.0, np.ceil((t0 - ty0[a]) / inv_r[a]))
            with np.errstate(invalid="ignore"):
                tx = tx0[a, None] + (kx[:, None] + ks[None, :]) * inv_c[a, None]
                ty = ty0[a, None] + (ky[:, None] + ks[None, :]) * inv_r[a, None]
            tx[~fin_c[a]] = np.inf
            ty[~fin_r[a]] = np.inf
            tx[(tx > t1) | (tx < t0)] = np.inf
            ty[(ty > t1) | (ty < t0)] = np.inf
            # pixel entered at each column crossing / row crossing (exact boundary by rounding)
            with np.errstate(invalid="ignore"):
                bx = np.rint(col0 + dc[a, None] * tx)
                cols_x = bx - (dc[a, None] < 0)
                rows_x = np.floor(row0 + dr[a, None] * tx)
                by = np.rint(row0 + dr[a, None] * ty)
                rows_y = by - (dr[a, None] < 0)
                cols_y = np.floor(col0 + dc[a, None] * ty)
            ok_x, ok_y = np.isfinite(tx), np.isfinite(ty)
            hit_x = self._occ_idx(np.where(ok_x, rows_x, -1), np.where(ok_x, cols_x, -1)) & ok_x
            hit_y = self._occ_idx(np.where(ok_y, rows_y, -1), np.where(ok_y, cols_y, -1)) & ok_y
            t_hit = np.minimum(np.where(hit_x, tx, np.inf).min(axis=1), np.where(hit_y, ty, np.inf).min(axis=1))
            any_hit = np.isfinite(t_hit)
            out[a[any_hit]] = t_hit[any_hit] * res
            end_r, end_c = row0 + dr[a] * t1, col0 + dc[a] * t1
            inside = (end_r > -1.0) & (end_r < self.h + 1.0) & (end_c > -1.0) & (end_c < self.w + 1.0)
            active = a[~any_hit & inside]
            t0 = t1
        out[out > max_range_m] = np.inf
        return out

    def cast_march(self, x: float, y: float, angles_world_rad: np.ndarray, max_range_m: float) -> np.ndarray:
        """Fixed-step marching + bisection (kept for comparison; can clip pixel corners)."""
        res = self.map.resolution
        row0, col0 = self.map.world_to_pixel(x, y)
        n = angles_world_rad.shape[0]
        out = np.full(n, np.inf)
        if n == 0:
            return out
        dc = np.cos(angles_world_rad)
        dr = np.sin(angles_world_rad)
        max_px = max_range_m / res
        step = self.step_px
        if self._occ(np.array([row0]), np.array([col0]))[0]:
            out[:] = 0.0  # inside an obstacle: everything is "hit" at zero range
            return out
        t_start = min(self.free_radius_px(row0, col0), max_px)
        active = np.arange(n)
        t0 = t_start
        inside_rows = (-1.0, self.h + 1.0)
        inside_cols = (-1.0, self.w + 1.0)
        while active.size and t0 < max_px + step:
            ts = t0 + step * np.arange(1, self.chunk_steps + 1)
            ts = ts[ts <= max_px + step]
            if ts.size == 0:
                break
            rr = row0 + dr[active, None] * ts[None, :]
            cc = col0 + dc[active, None] * ts[None, :]
            hit = self._occ(rr, cc)
            any_hit = hit.any(axis=1)
            if any_hit.any():
                first = hit.argmax(axis=1)
                idx = np.nonzero(any_hit)[0]
                t_hi = ts[first[idx]]
                rays = active[idx]
                t_lo = np.maximum(t_hi - step, t0 if t0 > 0 else 0.0)
                # bisection: t_lo free, t_hi occupied
                for _ in range(5):
                    mid = 0.5 * (t_lo + t_hi)
                    occ = self._occ(row0 + dr[rays] * mid, col0 + dc[rays] * mid)
                    t_hi = np.where(occ, mid, t_hi)
                    t_lo = np.where(occ, t_lo, mid)
                out[rays] = t_hi * res
            # keep rays without a hit that are still inside the image
            last_r, last_c = rr[:, -1], cc[:, -1]
            inside = (last_r > inside_rows[0]) & (last_r < inside_rows[1]) & (last_c > inside_cols[0]) & (last_c < inside_cols[1])
            active = active[~any_hit & inside]
            t0 = float(ts[-1])
        out[out > max_range_m] = np.inf
        return out


class ScanModel:
    """Simulated A1M8 revolutions on a map. Seeded; one RNG stream per model."""

    def __init__(self, map_image: MapImage, options: ScanModelOptions | None = None, seed: int = 0):
        self.map = map_image
        self.options = options or ScanModelOptions()
        self.rng = np.random.default_rng(seed)
        self.caster = RayCaster(map_image, step_px=self.options.step_px, method=self.options.raycast)

    def device_angles_deg(self) -> np.ndarray:
        """One revolution's device angles: clockwise degrees in [0, 360), strictly increasing."""
        o = self.options
        n = int(self.rng.integers(o.samples_min, o.samples_max + 1))
        step = 360.0 / n
        j = o.angle_jitter_frac
        # phase in [j, 1 - j) steps keeps every angle, jitter included, inside [0, 360)
        phase = self.rng.uniform(j * step, (1.0 - j) * step) if j < 0.5 else 0.5 * step
        jitter = self.rng.uniform(-o.angle_jitter_frac, o.angle_jitter_frac, n)
        return phase + (np.arange(n) + jitter) * step

    def scan(self, x: float, y: float, theta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One revolution at map pose (x [m], y [m], theta [rad]).

        Returns (angles_rad f8[N] robot frame CCW in (-pi, pi] in measurement order,
        ranges_m f8[N] with 0.0 = no return, quality u1[N]).
        """
        o = self.options
        device_deg = self.device_angles_deg()
        robot_rad = o.lidar_yaw_rad - np.deg2rad(device_deg)
        true_m = self.caster.cast(x, y, robot_rad + theta, o.range_max_m)
        hit = np.isfinite(true_m) & (true_m >= o.range_min_m)
        std = o.noise_std_m + o.noise_std_frac * np.where(hit, true_m, 0.0)
        noisy = true_m + self.rng.standard_normal(true_m.shape[0]) * std
        if o.dropout_prob > 0.0:
            hit &= self.rng.random(true_m.shape[0]) >= o.dropout_prob
        hit &= (noisy >= o.range_min_m) & (noisy <= o.range_max_m)
        ranges = np.where(hit, noisy, 0.0)
        quality = np.where(hit, o.quality_hit, 0).astype(np.uint8)
        angles = np.angle(np.exp(1j * robot_rad))  # wrap to (-pi, pi]
        angles = np.where(angles <= -math.pi, angles + 2 * math.pi, angles)
        return angles, ranges, quality
