"""Seeded random indoor floor plans: rooms, doors, furniture, a free start pose.

``random_floor_plan(seed, ...)`` builds a walled rectangle of ``width_m`` x ``height_m``
(map frame, origin (0, 0), row 0 at the lowest y as ``MapImage``) and cuts it into rooms by
binary space partitioning: a region larger than ``max_room_m`` (or, at random, one that can
hold two rooms of ``min_room_m``) is split by a wall across it, along its longer side. Once
all walls stand, every split wall gets ONE door of a width drawn from ``door_m`` (0.7-0.9 m,
common interior doors), placed on a stretch of the wall that no other wall touches, at least
``door_margin_m`` from its ends. Each half of a split is connected by induction, so the door
of each split connects everything: every room is reachable through doors wider than the
robot (the tests check it for ``robot_radius_m``).

Furniture (tables, shelves, sofas: axis-aligned boxes, against a wall or free-standing) is
placed room by room; a piece is kept only if it stays ``door_keepout_m`` away from every
door and the space a robot of ``robot_radius_m`` can reach stays one piece that still
touches every door and every room. The start is a random pose whose centre keeps
``start_clearance_m`` more than the robot radius from every obstacle, in that space.

``FloorPlan.free_reachable`` is the free space a robot of ``robot_radius_m`` started there
can cover with its body: the connected set of centre positions with clearance >= the radius
(the simulator's collision rule), grown by the radius, restricted to free pixels. Benchmarks
measure exploration coverage against it. ``reachable_free(map, start, radius)`` computes the
same mask for any map (the bundled ones too).

Deterministic: the same arguments give the same plan (numpy ``default_rng(seed)``); vectorised
(OpenCV distance transforms and connected components), no loop over pixels. No zenoh, no
printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.maps.map_io import MapImage


@dataclass(frozen=True)
class FloorPlan:
    """A generated plan: the map, a free start pose and the robot-reachable free space."""

    map: MapImage  # walls + furniture occupied, everything else free (no unknown pixels)
    start: tuple[float, float, float]  # (x [m], y [m], theta [rad]) map frame, free for the robot
    free_reachable: np.ndarray  # bool[H, W]: free pixels a robot of the given radius can cover from start
    rooms: tuple[tuple[float, float, float, float], ...] = ()  # (x0, y0, x1, y1) [m] interior of each room
    doors: tuple[tuple[float, float, float, str], ...] = ()  # (x, y, width [m], "h" | "v" wall orientation)
    robot_radius_m: float = 0.2  # the radius free_reachable was computed for [m]


def clearance_m(occupied: np.ndarray, resolution_m: float) -> np.ndarray:
    """f8[H, W]: distance [m] from each pixel centre to the nearest occupied pixel's edge.

    The image border counts as a wall, as in the simulator (``services.sim.world``).
    """
    h, w = occupied.shape
    free = np.ones((h + 2, w + 2), dtype=np.uint8)
    free[0, :] = free[-1, :] = 0
    free[:, 0] = free[:, -1] = 0
    free[1:-1, 1:-1] = (~occupied).astype(np.uint8)
    dist_px = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return np.maximum(dist_px - 0.5, 0.0).astype(np.float64) * resolution_m


def _components(mask: np.ndarray) -> np.ndarray:
    """i4[H, W] 8-connected labels of a bool mask (0 = background)."""
    _n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    return labels


def _grow(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """Pixels within ``radius_px`` (centre to centre) of a True pixel of ``mask``."""
    if not mask.any():
        return mask.copy()
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= radius_px + 1e-6


def reachable_free(map_image: MapImage, start_xy: tuple[float, float], robot_radius_m: float) -> np.ndarray:
    """bool[H, W]: free pixels the body of a disc robot started at ``start_xy`` can cover.

    Centre positions: pixels with clearance >= ``robot_radius_m`` (the simulator's rule),
    8-connected to the start's pixel; the mask is those positions grown by the radius, minus
    occupied and unknown pixels. Empty when the start itself is not a valid centre.
    """
    clear = clearance_m(map_image.occupied, map_image.resolution) >= robot_radius_m
    row, col = map_image.world_to_pixel(*start_xy)
    r, c = int(math.floor(row)), int(math.floor(col))
    if not (0 <= r < map_image.height and 0 <= c < map_image.width) or not clear[r, c]:
        return np.zeros(map_image.occupied.shape, dtype=bool)
    labels = _components(clear)
    centres = labels == labels[r, c]
    return _grow(centres, robot_radius_m / map_image.resolution) & map_image.free


@dataclass
class _Wall:
    vertical: bool  # True: the wall runs along y (fixed columns)
    fixed0: int  # first column (vertical) or row (horizontal) of its thickness
    span0: int  # first row (vertical) or column (horizontal) it covers
    span1: int  # one past the last


def _split(region, rng, walls, rooms, p):
    """Recursive BSP over pixel regions (c0, r0, c1, r1), interior, half-open."""
    c0, r0, c1, r1 = region
    w, h = c1 - c0, r1 - r0
    can_v = w >= 2 * p["min"] + p["t"]
    can_h = h >= 2 * p["min"] + p["t"]
    big = max(w, h) > p["max"]
    if not (can_v or can_h) or (not big and rng.random() < p["stop"]):
        rooms.append(region)
        return
    vertical = can_v and (not can_h or w > h or (w == h and rng.random() < 0.5))
    if vertical:
        s = int(rng.integers(c0 + p["min"], c1 - p["min"] - p["t"] + 1))
        walls.append(_Wall(True, s, r0, r1))
        _split((c0, r0, s, r1), rng, walls, rooms, p)
        _split((s + p["t"], r0, c1, r1), rng, walls, rooms, p)
    else:
        s = int(rng.integers(r0 + p["min"], r1 - p["min"] - p["t"] + 1))
        walls.append(_Wall(False, s, c0, c1))
        _split((c0, r0, c1, s), rng, walls, rooms, p)
        _split((c0, s + p["t"], c1, r1), rng, walls, rooms, p)


def _door_for(wall: _Wall, walls: list[_Wall], rng, door_px: tuple[int, int], margin_px: int, t: int):
    """(start, width) in span pixels of a door on a stretch of ``wall`` no other wall touches."""
    blocked = []
    for other in walls:
        if other is wall or other.vertical == wall.vertical:
            continue
        # a perpendicular wall touches this one when its span ends next to our thickness
        touches = other.span1 == wall.fixed0 or other.span0 == wall.fixed0 + t
        if touches and wall.span0 <= other.fixed0 < wall.span1:
            blocked.append((other.fixed0, other.fixed0 + t))
    blocked.sort()
    segments, pos = [], wall.span0
    for b0, b1 in blocked:
        if b0 > pos:
            segments.append((pos, b0))
        pos = max(pos, b1)
    if pos < wall.span1:
        segments.append((pos, wall.span1))
    width = int(rng.integers(door_px[0], door_px[1] + 1))
    fits = [(a, b) for a, b in segments if b - a >= width + 2 * margin_px]
    if not fits:  # cannot happen with min_room_m >= door + 2 margins; keep the door anyway
        a, b = max(segments, key=lambda s: s[1] - s[0])
        width = min(width, b - a)
        return a + (b - a - width) // 2, width
    a, b = fits[int(rng.integers(len(fits)))]
    start = int(rng.integers(a + margin_px, b - margin_px - width + 1))
    return start, width


def random_floor_plan(
    seed: int,
    width_m: float = 20.0,
    height_m: float = 15.0,
    resolution_m: float = 0.05,
    door_m: tuple[float, float] = (0.7, 0.9),
    furniture: bool = True,
    *,
    robot_radius_m: float = 0.2,
    wall_m: float = 0.15,
    min_room_m: float = 2.6,
    max_room_m: float = 7.0,
    door_margin_m: float = 0.3,
    door_keepout_m: float = 1.0,
    furniture_per_room: tuple[int, int] = (0, 3),
    start_clearance_m: float = 0.3,
) -> FloorPlan:
    """A seeded random floor plan (see the module docstring). Raises ValueError on bad sizes.

    ``door_m`` is the (min, max) door width [m]; doors must be wider than the robot
    (``door_m[0] > 2 * robot_radius_m``) and rooms large enough to hold a door
    (``min_room_m >= door_m[1] + 2 * door_margin_m``).
    """
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise ValueError(f"floor plan: resolution_m must be > 0, got {resolution_m!r}")
    if not (0 < door_m[0] <= door_m[1]):
        raise ValueError(f"floor plan: door_m must be (min, max) with 0 < min <= max, got {door_m!r}")
    if door_m[0] <= 2 * robot_radius_m:
        raise ValueError(f"floor plan: doors ({door_m[0]:g} m) must be wider than the robot ({2 * robot_radius_m:g} m)")
    if min_room_m < door_m[1] + 2 * door_margin_m:
        raise ValueError(f"floor plan: min_room_m {min_room_m:g} m cannot hold a {door_m[1]:g} m door "
                         f"with {door_margin_m:g} m margins; raise it")
    if width_m < min_room_m + 2 * wall_m or height_m < min_room_m + 2 * wall_m:
        raise ValueError(f"floor plan: {width_m:g} x {height_m:g} m is smaller than one room "
                         f"({min_room_m:g} m + walls)")
    rng = np.random.default_rng(int(seed))
    W = int(round(width_m / resolution_m))
    H = int(round(height_m / resolution_m))
    t = max(1, int(round(wall_m / resolution_m)))
    p = {"t": t, "min": int(math.ceil(min_room_m / resolution_m)), "max": int(max_room_m / resolution_m),
         "stop": 0.35}
    occ = np.zeros((H, W), dtype=bool)
    occ[:t, :] = occ[-t:, :] = True
    occ[:, :t] = occ[:, -t:] = True
    walls: list[_Wall] = []
    rooms_px: list[tuple[int, int, int, int]] = []
    _split((t, t, W - t, H - t), rng, walls, rooms_px, p)
    for wall in walls:
        if wall.vertical:
            occ[wall.span0:wall.span1, wall.fixed0:wall.fixed0 + t] = True
        else:
            occ[wall.fixed0:wall.fixed0 + t, wall.span0:wall.span1] = True
    door_px = (int(math.ceil(door_m[0] / resolution_m)), int(math.floor(door_m[1] / resolution_m)))
    door_px = (door_px[0], max(door_px))
    margin_px = int(math.ceil(door_margin_m / resolution_m))
    doors_px = []  # (row, col) of the door centre pixel, and the metre description
    doors = []
    for wall in walls:
        start, width = _door_for(wall, walls, rng, door_px, margin_px, t)
        mid = start + width / 2.0
        if wall.vertical:
            occ[start:start + width, wall.fixed0:wall.fixed0 + t] = False
            doors_px.append((int(mid), wall.fixed0 + t // 2))
            doors.append(((wall.fixed0 + t / 2.0) * resolution_m, mid * resolution_m, width * resolution_m, "v"))
        else:
            occ[wall.fixed0:wall.fixed0 + t, start:start + width] = False
            doors_px.append((wall.fixed0 + t // 2, int(mid)))
            doors.append((mid * resolution_m, (wall.fixed0 + t / 2.0) * resolution_m, width * resolution_m, "h"))

    def connected(candidate: np.ndarray) -> bool:
        """One robot-reachable piece touching every door and every room."""
        clear = clearance_m(candidate, resolution_m) >= robot_radius_m
        labels = _components(clear)
        ids = {int(labels[r, c]) for r, c in doors_px} if doors_px else set()
        if 0 in ids or len(ids) > 1:
            return False
        label = ids.pop() if ids else None
        for c0, r0, c1, r1 in rooms_px:
            sub = labels[r0:r1, c0:c1]
            if label is None:
                label = int(sub.max())
                if label == 0:
                    return False
            if not (sub == label).any():
                return False
        return True

    if furniture:
        keep = int(math.ceil(door_keepout_m / resolution_m))
        door_zone = np.zeros((H, W), dtype=bool)
        for r, c in doors_px:
            door_zone[max(0, r - keep):r + keep + 1, max(0, c - keep):c + keep + 1] = True
        for c0, r0, c1, r1 in rooms_px:
            count = int(rng.integers(furniture_per_room[0], furniture_per_room[1] + 1))
            for _ in range(count):
                for _attempt in range(8):
                    fw = int(rng.integers(int(0.4 / resolution_m), int(1.6 / resolution_m) + 1))
                    fh = int(rng.integers(int(0.4 / resolution_m), int(1.0 / resolution_m) + 1))
                    if rng.random() < 0.5:
                        fw, fh = fh, fw
                    if fw >= (c1 - c0) // 2 or fh >= (r1 - r0) // 2:
                        continue
                    if rng.random() < 0.5:  # against a wall
                        side = int(rng.integers(4))
                        if side == 0:
                            fr, fc = r0, int(rng.integers(c0, c1 - fw + 1))
                        elif side == 1:
                            fr, fc = r1 - fh, int(rng.integers(c0, c1 - fw + 1))
                        elif side == 2:
                            fr, fc = int(rng.integers(r0, r1 - fh + 1)), c0
                        else:
                            fr, fc = int(rng.integers(r0, r1 - fh + 1)), c1 - fw
                    else:  # free-standing, with room to pass on every side
                        gap = int(math.ceil((2 * robot_radius_m + 0.2) / resolution_m))
                        if c1 - c0 - fw - 2 * gap <= 0 or r1 - r0 - fh - 2 * gap <= 0:
                            continue
                        fr = int(rng.integers(r0 + gap, r1 - fh - gap + 1))
                        fc = int(rng.integers(c0 + gap, c1 - fw - gap + 1))
                    if door_zone[fr:fr + fh, fc:fc + fw].any():
                        continue
                    candidate = occ.copy()
                    candidate[fr:fr + fh, fc:fc + fw] = True
                    if connected(candidate):
                        occ = candidate
                        break

    map_image = MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=float(resolution_m),
                         name=f"floorplan-{int(seed)}")
    clear_m = clearance_m(occ, resolution_m)
    labels = _components(clear_m >= robot_radius_m)
    if doors_px:
        main = int(labels[doors_px[0]])
    else:
        counts = np.bincount(labels.ravel())
        counts[0] = 0
        main = int(np.argmax(counts))
    centres = labels == main
    candidates = np.flatnonzero((centres & (clear_m >= robot_radius_m + start_clearance_m)).ravel())
    if len(candidates) == 0:
        candidates = np.flatnonzero(centres.ravel())
    pick = int(candidates[int(rng.integers(len(candidates)))])
    row, col = divmod(pick, W)
    sx, sy = map_image.pixel_to_world(row, col)
    theta = float(rng.uniform(-math.pi, math.pi))
    free_reachable = _grow(centres, robot_radius_m / resolution_m) & ~occ
    rooms = tuple((c0 * resolution_m, r0 * resolution_m, c1 * resolution_m, r1 * resolution_m)
                  for c0, r0, c1, r1 in rooms_px)
    return FloorPlan(map=map_image, start=(float(sx), float(sy), theta), free_reachable=free_reachable,
                     rooms=rooms, doors=tuple(doors), robot_radius_m=float(robot_radius_m))
