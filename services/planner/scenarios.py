"""Test and benchmark worlds for the planner: rotated corridors, big open buildings.

``corridor_map(width_m, angle_rad, offset_m, ...)``: two round rooms joined by a straight
corridor of free width ``width_m`` at ``angle_rad``, the whole layout shifted by ``offset_m``
(sub-pixel shifts change how the walls rasterise); start in one room, goal in the other.
A pixel is free when its centre lies inside a room or the corridor strip. Vectorised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.maps.map_io import MapImage


@dataclass(frozen=True)
class Scenario:
    """A map with a start pose (x, y, theta) and a goal (x, y), map frame [m]."""

    map: MapImage
    start: tuple[float, float, float]
    goal: tuple[float, float]


def corridor_map(width_m: float, angle_rad: float, offset_m: tuple[float, float] = (0.0, 0.0), *,
                 length_m: float = 3.0, room_radius_m: float = 0.9, resolution_m: float = 0.05,
                 name: str = "corridor") -> Scenario:
    """See the module docstring; the corridor's centre line passes through the map centre + offset."""
    half = length_m / 2.0 + room_radius_m + 0.6
    size_m = 2.0 * half + 0.5
    n = int(math.ceil(size_m / resolution_m))
    centre = np.array([n * resolution_m / 2.0 + offset_m[0], n * resolution_m / 2.0 + offset_m[1]])
    t = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    nrm = np.array([-t[1], t[0]])
    coords = (np.arange(n) + 0.5) * resolution_m
    px, py = np.meshgrid(coords, coords)  # px[row, col] = x of the column, py = y of the row
    rel_x, rel_y = px - centre[0], py - centre[1]
    along = rel_x * t[0] + rel_y * t[1]
    across = rel_x * nrm[0] + rel_y * nrm[1]
    free = (np.abs(across) < width_m / 2.0) & (np.abs(along) <= length_m / 2.0 + room_radius_m * 0.5)
    room_c = length_m / 2.0 + room_radius_m * 0.9
    for sign in (-1.0, 1.0):
        cx, cy = centre + sign * room_c * t
        free |= (px - cx) ** 2 + (py - cy) ** 2 < room_radius_m ** 2
    start_xy = centre - room_c * t
    goal_xy = centre + room_c * t
    occupied = ~free
    img = MapImage(occupied=occupied, unknown=np.zeros_like(occupied), resolution=resolution_m, name=name)
    return Scenario(map=img, start=(float(start_xy[0]), float(start_xy[1]), float(angle_rad)),
                    goal=(float(goal_xy[0]), float(goal_xy[1])))


def random_corridors(diameter_m: float, factor: float, n: int, seed: int, resolution_m: float = 0.05):
    """``n`` corridor scenarios of width ``factor * diameter_m`` at random angles and sub-pixel offsets."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        angle = float(rng.uniform(-math.pi, math.pi))
        off = (float(rng.uniform(0, resolution_m)), float(rng.uniform(0, resolution_m)))
        out.append(corridor_map(factor * diameter_m, angle, off, resolution_m=resolution_m,
                                name=f"corridor {factor:.2f}x"))
    return out


def sim_passable(scenario: Scenario, robot_radius_m: float = 0.2, samples_per_px: int = 3) -> bool:
    """Can the simulator's disc get from start to goal at all? Its collision rule (exact clearance
    to the occupied pixel squares >= radius, ``services.sim.world``) on centre positions sampled
    ``samples_per_px`` times per pixel side, 4-connected."""
    import cv2

    from services.sim.world import disc_clearance_many, wall_grid

    img = scenario.map
    occ_pad, centre_px = wall_grid(img.occupied)
    k = int(samples_per_px)
    h, w = img.occupied.shape
    t_r = (np.arange(h * k) + 0.5) / k
    t_c = (np.arange(w * k) + 0.5) / k
    rows, cols = np.meshgrid(t_r, t_c, indexing="ij")
    r_px = robot_radius_m / img.resolution
    clear = disc_clearance_many(occ_pad, centre_px, rows, cols, r_px + 1.0).reshape(rows.shape)
    ok = (clear >= r_px).astype(np.uint8)
    _n, labels = cv2.connectedComponents(ok, connectivity=4)

    def sample(x, y):
        row, col = img.world_to_pixel(x, y)
        return min(int(row * k), h * k - 1), min(int(col * k), w * k - 1)

    a, b = labels[sample(*scenario.start[:2])], labels[sample(*scenario.goal)]
    return bool(a > 0 and a == b)
