"""Why a goal cannot work, judged on the SLAM map before the planner tries (pure, numpy + OpenCV).

A goal on a wall, inside a closed box, or walled off from the robot makes the planner answer
"no free route" (or wander into unknown space first); the TUI says the real reason at once.
Map frame [m]; ``classes`` is ``tui.render``'s class image, row 0 = lowest y.
"""

from __future__ import annotations

import math

import numpy as np

from . import render


def goal_problem(classes: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float,
                 goal_xy: tuple[float, float], robot_xy: tuple[float, float] | None = None) -> str | None:
    """One sentence saying why the goal is doubtful, or None when it looks reachable."""
    gx, gy = goal_xy
    h, w = classes.shape
    where = f"goal ({gx:.2f}, {gy:.2f})"
    col, row = math.floor((gx - origin_x_m) / resolution_m), math.floor((gy - origin_y_m) / resolution_m)
    if not (0 <= row < h and 0 <= col < w):
        return (f"{where} is outside the map ({origin_x_m:.1f}..{origin_x_m + w * resolution_m:.1f}, "
                f"{origin_y_m:.1f}..{origin_y_m + h * resolution_m:.1f} m)")
    if classes[row, col] == render.OCCUPIED:
        return f"{where} is inside an obstacle"
    import cv2

    open_mask = (classes != render.OCCUPIED).astype(np.uint8)
    _n, labels = cv2.connectedComponents(open_mask, connectivity=4)
    region = labels == labels[row, col]
    if not np.any(region & (classes == render.FREE)):
        return f"{where} is inside an obstacle (a region closed by walls with no free space)"
    if robot_xy is not None:
        rc = math.floor((robot_xy[0] - origin_x_m) / resolution_m)
        rr = math.floor((robot_xy[1] - origin_y_m) / resolution_m)
        if 0 <= rr < h and 0 <= rc < w and labels[rr, rc] != labels[row, col] and classes[rr, rc] != render.OCCUPIED:
            return f"{where} is walled off from the robot: no route on the map"
    if classes[row, col] == render.UNKNOWN:
        return f"{where} is in unexplored space; the planner may not find a route"
    return None
