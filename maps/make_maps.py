#!/usr/bin/env python3
"""Draw the three bundled test maps (after the thesis's figures 4.1-4.3, re-drawn by us).

    python maps/make_maps.py              # rewrites maps/{generic,maze,complex}.{png,yaml}
    python maps/make_maps.py --out DIR    # writes them to DIR instead

Deterministic: fixed seeds, OpenCV/numpy drawing only. All maps are 0.05 m/px, origin
(0, 0), closed outer walls 0.2 m (4 px) thick, occupied = 0 (black), free = 254.

- generic (20 x 15 m): a room with a few pseudo-random objects (boxes, round and rotated
  tables), at least 1.5 m apart.
- maze (20 x 18 m): a 6 x 6 perfect maze of 3 m cells (one route between any two cells),
  whose only exit, at its top-right, opens into a 1.7 m corridor along the east wall where
  the goal is (buttresses on its outer wall keep it from being featureless). Walls block
  the straight line between start and goal.
- complex (22 x 18 m): three zones split by partition walls with 1.1 m doorways, filled with
  many varied obstacles (boxes, pillars, rotated shelves, triangles, L-shapes) placed with
  >= 1.0 m clearance from each other and from the walls, so every gap is passable for a
  0.2 m-radius robot whose planner keeps a 0.3 m safety distance.

Start and goal of each map are in ``services.maps.map_io.bundled_map_info``; this script
checks that both are free with >= 0.5 m clearance and connected for a 0.4 m-radius disc
(every gap on the way >= 0.8 m).
"""

from __future__ import annotations

import os
import sys

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from services.maps.map_io import bundled_map_info, write_map_yaml  # noqa: E402

RES_M = 0.05
WALL_PX = 4  # 0.2 m walls
OCCUPIED, FREE = 0, 254


class Canvas:
    """A world-aligned drawing surface: row 0 = lowest y, col 0 = lowest x; all inputs in metres."""

    def __init__(self, width_m: float, height_m: float):
        self.w = int(round(width_m / RES_M))
        self.h = int(round(height_m / RES_M))
        self.occ = np.zeros((self.h, self.w), dtype=np.uint8)  # 1 = occupied

    @staticmethod
    def px(v_m: float) -> int:
        return int(round(v_m / RES_M))

    def blank(self) -> np.ndarray:
        return np.zeros_like(self.occ)

    def rect(self, x0, y0, x1, y1, target=None):
        t = self.occ if target is None else target
        cv2.rectangle(t, (self.px(x0), self.px(y0)), (self.px(x1) - 1, self.px(y1) - 1), 1, thickness=-1)
        return t

    def wall(self, x0, y0, x1, y1, target=None):
        """Axis-aligned wall segment centred on the line, WALL_PX thick."""
        half = WALL_PX * RES_M / 2
        return self.rect(min(x0, x1) - half, min(y0, y1) - half, max(x0, x1) + half, max(y0, y1) + half, target)

    def border(self):
        t = self.occ
        t[:WALL_PX, :] = 1
        t[-WALL_PX:, :] = 1
        t[:, :WALL_PX] = 1
        t[:, -WALL_PX:] = 1

    def circle(self, x, y, r, target=None):
        t = self.occ if target is None else target
        cv2.circle(t, (self.px(x), self.px(y)), max(1, self.px(r)), 1, thickness=-1)
        return t

    def poly(self, pts_m, target=None):
        t = self.occ if target is None else target
        pts = np.array([[self.px(x), self.px(y)] for x, y in pts_m], dtype=np.int32)
        cv2.fillPoly(t, [pts], 1)
        return t

    def rotated_rect(self, x, y, w, h, angle_deg, target=None):
        t = self.occ if target is None else target
        box = cv2.boxPoints(((x / RES_M, y / RES_M), (w / RES_M, h / RES_M), angle_deg))
        cv2.fillPoly(t, [np.round(box).astype(np.int32)], 1)
        return t

    def clearance_px(self) -> np.ndarray:
        """Distance [px] from every pixel to the nearest occupied pixel."""
        return cv2.distanceTransform((1 - self.occ).astype(np.uint8), cv2.DIST_L2, 5)

    def try_place(self, shape: np.ndarray, gap_m: float, keepout: list[tuple[float, float, float]]) -> bool:
        """Add ``shape`` if it stays ``gap_m`` from everything drawn and outside the keep-out discs."""
        if not shape.any():
            return False
        dist = self.clearance_px()
        if dist[shape > 0].min() < gap_m / RES_M:
            return False
        rows, cols = np.nonzero(shape)
        for kx, ky, kr in keepout:
            d = np.hypot(cols * RES_M - kx, rows * RES_M - ky).min()
            if d < kr:
                return False
        self.occ |= shape
        return True

    def save(self, name: str, out_dir: str = HERE) -> None:
        img = np.where(self.occ > 0, OCCUPIED, FREE).astype(np.uint8)
        img = np.flipud(img)  # image row 0 = highest y (ROS map_server convention)
        cv2.imwrite(os.path.join(out_dir, f"{name}.png"), np.ascontiguousarray(img))
        write_map_yaml(os.path.join(out_dir, f"{name}.yaml"), f"{name}.png", RES_M, 0.0, 0.0)


def random_object(c: Canvas, rng: np.random.Generator, x0, y0, x1, y1, kinds) -> np.ndarray:
    """One pseudo-random obstacle of a random kind with its centre in the box [m]."""
    kind = kinds[rng.integers(len(kinds))]
    x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
    t = c.blank()
    if kind == "box":
        w, h = rng.uniform(0.5, 2.0), rng.uniform(0.5, 1.5)
        c.rect(x - w / 2, y - h / 2, x + w / 2, y + h / 2, t)
    elif kind == "round":
        c.circle(x, y, rng.uniform(0.3, 0.7), t)
    elif kind == "pillar":
        c.circle(x, y, rng.uniform(0.12, 0.25), t)
    elif kind == "shelf":
        c.rotated_rect(x, y, rng.uniform(1.2, 2.8), rng.uniform(0.3, 0.6), rng.uniform(0, 180), t)
    elif kind == "triangle":
        r = rng.uniform(0.5, 1.0)
        a0 = rng.uniform(0, 2 * np.pi)
        c.poly([(x + r * np.cos(a0 + k * 2.1), y + r * np.sin(a0 + k * 2.1)) for k in range(3)], t)
    elif kind == "ell":
        a, b, th = rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), 0.25
        sx, sy = rng.choice([-1, 1]), rng.choice([-1, 1])
        c.rect(min(x, x + sx * a), y - th, max(x, x + sx * a), y + th, t)
        c.rect(x - th, min(y, y + sy * b), x + th, max(y, y + sy * b), t)
    return t


def scatter(c: Canvas, rng, count, box, kinds, gap_m, keepout, max_tries=400) -> int:
    placed = tries = 0
    while placed < count and tries < max_tries:
        tries += 1
        if c.try_place(random_object(c, rng, *box, kinds), gap_m, keepout):
            placed += 1
    return placed


def make_generic() -> Canvas:
    c = Canvas(20.0, 15.0)
    c.border()
    info = bundled_map_info("generic")
    keep = [(info["start"][0], info["start"][1], 1.5), (info["goal"][0], info["goal"][1], 1.5)]
    rng = np.random.default_rng(4101)
    scatter(c, rng, 8, (2.0, 2.0, 18.0, 13.0), ["box", "round", "shelf"], 1.5, keep)
    return c


def make_maze() -> Canvas:
    cells, cell_m = 6, 3.0
    c = Canvas(20.0, 18.0)
    c.border()
    rng = np.random.default_rng(4102)
    # Perfect maze by iterative depth-first search; walls between all cells first.
    east = np.ones((cells, cells), dtype=bool)  # wall on the east side of cell (row, col)
    north = np.ones((cells, cells), dtype=bool)  # wall on the north side
    seen = np.zeros((cells, cells), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        r, k = stack[-1]
        options = [(r + dr, k + dk) for dr, dk in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= r + dr < cells and 0 <= k + dk < cells and not seen[r + dr, k + dk]]
        if not options:
            stack.pop()
            continue
        nr, nk = options[rng.integers(len(options))]
        if nr != r:
            north[min(r, nr), k] = False
        else:
            east[r, min(k, nk)] = False
        seen[nr, nk] = True
        stack.append((nr, nk))
    for r in range(cells):
        for k in range(cells):
            x0, y0 = k * cell_m, r * cell_m
            if east[r, k] and not (k == cells - 1 and r == cells - 1):  # the one exit: top-right, east
                c.wall(x0 + cell_m, y0, x0 + cell_m, y0 + cell_m)
            if north[r, k] and r < cells - 1:
                c.wall(x0, y0 + cell_m, x0 + cell_m, y0 + cell_m)
    # Buttresses on the corridor's outer wall: without them the 18 m corridor is featureless
    # for an 8 m lidar and SLAM cannot tell where along it the robot is.
    for y in (2.5, 5.5, 11.5, 14.5):
        c.rect(19.5, y - 0.2, 20.0, y + 0.2)
    return c


def make_complex() -> Canvas:
    c = Canvas(22.0, 18.0)
    c.border()
    door = 1.1
    # West partition (x = 7): doorways at y 4..5.1 and 13..14.1.
    c.wall(7.0, 0.0, 7.0, 4.0)
    c.wall(7.0, 4.0 + door, 7.0, 13.0)
    c.wall(7.0, 13.0 + door, 7.0, 18.0)
    # East partition (x = 15): doorways at y 8..9.1 and 15.5..16.6.
    c.wall(15.0, 0.0, 15.0, 8.0)
    c.wall(15.0, 8.0 + door, 15.0, 15.5)
    c.wall(15.0, 15.5 + door, 15.0, 18.0)
    # A short corridor wall in the middle zone with a gap against each partition.
    c.wall(7.0 + door + 0.1, 9.5, 15.0 - door - 0.1, 9.5)
    info = bundled_map_info("complex")
    keep = [(info["start"][0], info["start"][1], 1.2), (info["goal"][0], info["goal"][1], 1.2)]
    # Keep doorways' approaches clear so the partitions stay passable.
    for dx, dy in ((7.0, 4.55), (7.0, 13.55), (15.0, 8.55), (15.0, 16.05)):
        keep.append((dx, dy, 1.6))
    rng = np.random.default_rng(4103)
    kinds = ["box", "round", "pillar", "shelf", "triangle", "ell"]
    for zone in ((0.8, 0.8, 6.2, 17.2), (7.8, 0.8, 14.2, 17.2), (15.8, 0.8, 21.2, 17.2)):
        scatter(c, rng, 9, zone, kinds, 1.0, keep)
    return c


def check(c: Canvas, name: str, robot_radius_m: float = 0.4) -> None:
    """Start/goal free with >= 0.5 m clearance and connected for a ``robot_radius_m`` disc."""
    info = bundled_map_info(name)
    dist_m = c.clearance_px() * RES_M
    ok = dist_m >= robot_radius_m
    n, labels = cv2.connectedComponents(ok.astype(np.uint8), connectivity=8)
    (sx, sy, _), (gx, gy) = info["start"], info["goal"]
    s = (int(sy / RES_M), int(sx / RES_M))
    g = (int(gy / RES_M), int(gx / RES_M))
    for label, (r, k) in (("start", s), ("goal", g)):
        if dist_m[r, k] < 0.5:
            raise SystemExit(f"{name}: {label} has only {dist_m[r, k]:.2f} m clearance")
    if labels[s] != labels[g]:
        raise SystemExit(f"{name}: goal not reachable from start for radius {robot_radius_m} m")
    print(f"{name}: {c.w}x{c.h} px ({c.w * RES_M:g} x {c.h * RES_M:g} m), "
          f"{100.0 * c.occ.mean():.1f} % occupied, start/goal connected")


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="Draw the bundled maps (generic, maze, complex).")
    parser.add_argument("--out", default=HERE, help="output folder (default: this maps/ folder)")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    for name, maker in (("generic", make_generic), ("maze", make_maze), ("complex", make_complex)):
        canvas = maker()
        check(canvas, name)
        canvas.save(name, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
