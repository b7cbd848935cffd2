"""Synthetic line-segment worlds and an exact vectorised ray caster (tests and benches).

Independent of the simulator's pixel map, so the SLAM core can be tested against an exact
geometry: walls are segments (map frame, metres); ``cast`` intersects every beam with every
segment at once (beams x segments arrays).
"""

from __future__ import annotations

import math

import numpy as np


def room(width_m: float = 8.0, height_m: float = 6.0, seed: int = 0, boxes: int = 6) -> np.ndarray:
    """A rectangular room [0, width] x [0, height] with a few random boxes: segments (S, 4)."""
    rng = np.random.default_rng(seed)
    w, h = width_m, height_m
    segs = [(0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)]
    for _ in range(boxes):
        bw, bh = rng.uniform(0.2, 0.8, 2)
        cx = rng.uniform(1.0, w - 1.0)
        cy = rng.uniform(1.0, h - 1.0)
        x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
        segs += [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]
    # an inner partial wall makes the room non-symmetric
    segs.append((0.3 * w, 0.0, 0.3 * w, 0.35 * h))
    return np.array(segs, np.float64)


def grid_of_pillars(size_m: float = 100.0, spacing_m: float = 4.0, pillar_m: float = 0.4) -> np.ndarray:
    """A square hall of side size_m with square pillars every spacing_m: segments (S, 4)."""
    s = size_m
    segs = [(0, 0, s, 0), (s, 0, s, s), (s, s, 0, s), (0, s, 0, 0)]
    c = np.arange(spacing_m, s - spacing_m / 2, spacing_m)
    cx, cy = np.meshgrid(c, c)
    cx, cy = cx.ravel(), cy.ravel()
    p = pillar_m / 2
    out = [np.array(segs, np.float64)]
    for (ax, ay, bx, by) in ((-p, -p, p, -p), (p, -p, p, p), (p, p, -p, p), (-p, p, -p, -p)):
        out.append(np.column_stack([cx + ax, cy + ay, cx + bx, cy + by]))
    return np.vstack(out)


def cast(segments: np.ndarray, x: float, y: float, theta: float, angles_rad: np.ndarray,
         range_max_m: float = 8.0) -> np.ndarray:
    """Ranges [m] along robot-frame beam angles from pose (x, y, theta); inf = no return."""
    a = np.asarray(angles_rad, np.float64) + theta
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
    sx, sy = segments[None, :, 0], segments[None, :, 1]
    ex, ey = (segments[:, 2] - segments[:, 0])[None, :], (segments[:, 3] - segments[:, 1])[None, :]
    den = dx * ey - dy * ex
    qx, qy = sx - x, sy - y
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qx * ey - qy * ex) / den          # distance along the beam
        u = (qx * dy - qy * dx) / den          # position along the segment
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf).min(axis=1)
    t[t > range_max_m] = np.inf
    return t


def a1m8_angles(n: int = 600, seed: int = 0) -> np.ndarray:
    """Irregular beam angles like the A1M8's: clockwise device order, jittered, robot CCW rad."""
    rng = np.random.default_rng(seed)
    base = -np.arange(n) * (2 * math.pi / n)
    return (base + rng.normal(0.0, 0.2 * (2 * math.pi / n), n) + math.pi) % (2 * math.pi) - math.pi


def noisy_scan(segments: np.ndarray, pose: tuple[float, float, float], angles: np.ndarray,
               rng: np.random.Generator, noise_std_m: float = 0.01, range_max_m: float = 8.0) -> np.ndarray:
    """Ranges with Gaussian noise; no-return beams read 0.0 (as the device)."""
    r = cast(segments, *pose, angles, range_max_m)
    r = r + rng.normal(0.0, noise_std_m, r.shape)
    r[~np.isfinite(r)] = 0.0
    return r
