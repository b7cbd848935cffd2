"""A free start pose on a map: where the simulator and the A1M8 emulator put the robot.

A bundled map (``generic``, ``maze``, ``complex``), given by name or by any path to its YAML
or image, starts at its documented pose (if free on the map as loaded); any other map at the free pixel
farthest from every obstacle and from the image border (OpenCV's exact L2 distance
transform), facing +x. Map frame, metres / radians.
"""

from __future__ import annotations

import os

import numpy as np


def _bundled_start(map_path: str) -> tuple[float, float, float] | None:
    from services.maps.map_io import BUNDLED_MAPS, bundled_map_info, bundled_map_path

    stem = os.path.splitext(os.path.abspath(map_path))[0]
    for name in BUNDLED_MAPS:
        if stem == os.path.splitext(os.path.abspath(bundled_map_path(name)))[0]:  # .yaml, .png or .pgm
            start = bundled_map_info(name)["start"]
            return float(start[0]), float(start[1]), float(start[2])
    return None


def free_start_pose(map_image, map_path: str) -> tuple[float, float, float]:
    """(x, y, theta) [m, m, rad]: the bundled map's start, else the free pixel farthest from obstacles."""
    bundled = _bundled_start(map_path)
    if bundled is not None and map_image.is_free_at(bundled[0], bundled[1]):
        return bundled
    import cv2

    free = map_image.free.astype(np.uint8)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = 0
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 5)
    row, col = np.unravel_index(int(np.argmax(dist)), dist.shape)
    x, y = map_image.pixel_to_world(row, col)
    return float(x), float(y), 0.0
