"""Rooms on a live SLAM map, so that the explorer finishes the room it is in before leaving it.

Rooms are the connected parts of the space that stay wider than a door: the free or unknown
cells farther than ``door_half_m`` from every wall (the costmap's clearance) form *cores*,
8-connected components of at least ``min_room_m2``; a door (narrower than ``2 * door_half_m``)
separates two cores. Every cell then belongs to the room of its nearest core cell (OpenCV
distance transform with labels); a cell near a wall is much nearer its own room's core than
the next room's, behind the wall. Unknown space counts as open: a lidar shadow behind a box
does not cut a room in two, only mapped walls narrower than a door do. Deterministic, vectorised. No zenoh, no printing.
"""

from __future__ import annotations

import cv2
import numpy as np

from .costmap import Costmap


def room_labels(cm: Costmap, door_half_m: float = 0.5, min_room_m2: float = 1.0) -> np.ndarray:
    """i4[H, W]: the room (1..n) of every cell, 0 everywhere when no core is large enough."""
    core = (cm.free | cm.unknown) & (cm.clearance_m > door_half_m)
    n, lab = cv2.connectedComponents(core.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(cm.shape, dtype=np.int32)
    area = np.bincount(lab.ravel(), minlength=n)
    small = area < min_room_m2 / (cm.resolution_m ** 2)
    small[0] = True
    lab = np.where(small[lab], 0, lab).astype(np.int32)
    if not (lab > 0).any():
        return np.zeros(cm.shape, dtype=np.int32)
    src = (lab == 0).astype(np.uint8)  # zero pixels = core cells
    _dist, near = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
    flat = np.flatnonzero(src.ravel() == 0)  # label k (1-based) = k-th core pixel in raster order
    return lab.ravel()[flat[near.astype(np.int64) - 1]].reshape(cm.shape)


__all__ = ["room_labels"]
