"""Key frames of the pose graph: each keeps its scan (robot-frame points, no-return directions),
so submaps and the whole map can be re-rendered at optimised poses.

Memory: float32 points, ~4 KB per A1M8 key frame (a 150 m tour at 0.3 m spacing: ~2 MB).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .occupancy_grid import GridMap
from .options import SlamOptions


@dataclass(frozen=True)
class KeyFrame:
    """One key frame's scan: ``points`` (N, 2) f4 robot frame [m] (mount offset applied),
    ``no_return`` (K,) f4 beam directions, robot frame [rad], ``sensor_xy`` the lidar's
    position in the robot frame [m], ``stamp`` [s]."""

    points: np.ndarray
    no_return: np.ndarray
    sensor_xy: tuple[float, float]
    stamp: float

    def to_dict(self) -> dict:
        return {"points": np.ascontiguousarray(self.points, np.float32).tobytes(),
                "no_return": np.ascontiguousarray(self.no_return, np.float32).tobytes(),
                "sensor_xy": list(self.sensor_xy), "stamp": self.stamp}

    @classmethod
    def from_dict(cls, d: dict) -> "KeyFrame":
        return cls(np.frombuffer(d["points"], np.float32).reshape(-1, 2).copy(),
                   np.frombuffer(d["no_return"], np.float32).copy(),
                   (float(d["sensor_xy"][0]), float(d["sensor_xy"][1])), float(d["stamp"]))


def new_grid(o: SlamOptions, cx: float, cy: float, size_m: float | None = None, cap: bool = True) -> GridMap:
    """An empty grid with the options' update model, centred on (cx, cy)."""
    return GridMap(o.resolution_m, cx, cy, o.initial_size_m if size_m is None else size_m, mode=o.grid_update,
                   w=o.w, hit_prob=o.hit_prob, miss_prob=o.miss_prob, clamp=o.logodds_clamp, grow=True,
                   grow_step_m=o.grow_step_m, max_cells=o.max_grid_cells if cap else None)


def integrate_keyframe(grid: GridMap, o: SlamOptions, pose, kf: KeyFrame) -> None:
    """Integrate one key frame's scan at map-frame ``pose`` (rays from the sensor)."""
    x, y, t = (float(v) for v in pose)
    c, s = math.cos(t), math.sin(t)
    p = kf.points.astype(np.float64)
    hits = np.column_stack([c * p[:, 0] - s * p[:, 1] + x, s * p[:, 0] + c * p[:, 1] + y])
    sx = x + c * kf.sensor_xy[0] - s * kf.sensor_xy[1]
    sy = y + s * kf.sensor_xy[0] + c * kf.sensor_xy[1]
    free = None
    if o.no_return_free_m > 0 and len(kf.no_return):
        d = o.no_return_free_m
        a = kf.no_return.astype(np.float64) + t
        free = np.column_stack([sx + d * np.cos(a), sy + d * np.sin(a)])
    reach = max(o.range_max_m, o.no_return_free_m) + 1.0
    grid.ensure_contains(x - reach, y - reach, x + reach, y + reach)
    grid.integrate(sx, sy, hits, free, o.free_stop_m)


def render(o: SlamOptions, poses: np.ndarray, frames: list[KeyFrame], indices=None,
           size_m: float | None = None, cap: bool = True) -> GridMap:
    """A grid of the key frames ``indices`` (default all) at ``poses`` (N, 3)."""
    idx = range(len(frames)) if indices is None else indices
    idx = list(idx)
    if not idx:
        return new_grid(o, o.initial_x_m, o.initial_y_m, size_m, cap)
    cx, cy = poses[idx[0], 0], poses[idx[0], 1]
    g = new_grid(o, cx, cy, size_m, cap)
    for k in idx:
        integrate_keyframe(g, o, poses[k], frames[k])
    return g
