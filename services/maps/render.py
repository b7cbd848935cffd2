"""Map pictures: an occupancy grid with trajectories and paths drawn on it (pure, no bus).

``render_map`` turns int8 occupancy (-1 unknown, 0..100 %; row 0 = lowest y, as OccupancyGrid
and MapImage.occupancy_data) into a BGR image (top row = highest y, like map_server's PGM),
scaled by an integer factor, with polylines in map-frame metres drawn on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNKNOWN_GREY = 205
FREE_WHITE = 254
OCCUPIED_BLACK = 0


@dataclass(frozen=True)
class Overlay:
    """A polyline in the map frame: points (N, 2) [m], BGR colour, thickness [px], end markers."""

    points: np.ndarray
    color_bgr: tuple[int, int, int]
    thickness_px: int = 2
    markers: bool = True
    label: str = ""


def occupancy_to_grey(data: np.ndarray, occupied_pct: int = 65, free_pct: int = 25) -> np.ndarray:
    """uint8[H, W] picture values of int8 occupancy (vectorised; same thresholds as save_map)."""
    d = np.asarray(data).astype(np.int16)
    out = np.full(d.shape, UNKNOWN_GREY, np.uint8)
    out[(d >= 0) & (d <= free_pct)] = FREE_WHITE
    out[d >= occupied_pct] = OCCUPIED_BLACK
    between = (d > free_pct) & (d < occupied_pct)
    out[between] = (FREE_WHITE - (d[between] - free_pct) * (FREE_WHITE / (occupied_pct - free_pct))).astype(np.uint8)
    return out


def auto_scale(width: int, height: int, target_px: int = 1000) -> int:
    """The integer upscale that brings the larger side near ``target_px`` (1 for large maps)."""
    return max(1, min(8, int(target_px // max(width, height, 1))))


def render_map(data: np.ndarray, resolution_m: float, origin_x_m: float, origin_y_m: float,
               overlays: list[Overlay] = (), scale: int = 1) -> np.ndarray:
    """BGR uint8[H*scale, W*scale, 3]: the map (top row = highest y) with the overlays."""
    import cv2

    grey = np.flipud(occupancy_to_grey(data))
    if scale > 1:
        grey = np.repeat(np.repeat(grey, scale, axis=0), scale, axis=1)
    img = cv2.cvtColor(np.ascontiguousarray(grey), cv2.COLOR_GRAY2BGR)
    h = img.shape[0]
    for ov in overlays:
        pts = np.asarray(ov.points, np.float64).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            continue
        col = (pts[:, 0] - origin_x_m) / resolution_m * scale
        row = h - (pts[:, 1] - origin_y_m) / resolution_m * scale
        px = np.round(np.column_stack([col, row])).astype(np.int32)
        if len(px) > 1:
            cv2.polylines(img, [px.reshape(-1, 1, 2)], False, ov.color_bgr, ov.thickness_px, cv2.LINE_AA)
        if ov.markers:
            r = max(3, 2 * ov.thickness_px)
            cv2.circle(img, tuple(int(v) for v in px[0]), r, ov.color_bgr, -1, cv2.LINE_AA)       # start: filled
            cv2.circle(img, tuple(int(v) for v in px[-1]), r, ov.color_bgr, 1, cv2.LINE_AA)       # end: ring
    return img


def map_stats(data: np.ndarray, resolution_m: float) -> dict:
    """Cell counts and areas of an int8 occupancy grid: occupied (>= 65), free (<= 25), unknown."""
    d = np.asarray(data).astype(np.int16)
    cell_m2 = resolution_m * resolution_m
    occ = int((d >= 65).sum())
    free = int(((d >= 0) & (d <= 25)).sum())
    unknown = int((d < 0).sum())
    known = d >= 0
    if known.any():
        rows = np.flatnonzero(known.any(axis=1))
        cols = np.flatnonzero(known.any(axis=0))
        bbox = [int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])]
    else:
        bbox = None
    return {"occupied_cells": occ, "free_cells": free, "unknown_cells": unknown,
            "other_cells": int(d.size - occ - free - unknown),
            "occupied_m2": round(occ * cell_m2, 3), "free_m2": round(free * cell_m2, 3),
            "known_bbox_cells": bbox}
