"""The bundled maps are valid: start and goal free, far apart, reachable; maze blocks the line."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from services.maps.map_io import BUNDLED_MAPS, MAPS_DIR, bundled_map_info, bundled_map_path, load_map
from services.sim.world import World

ROBOT_RADIUS_M = 0.2
PLANNER_CLEARANCE_M = 0.4  # robot radius + margin: every gap on the route >= 0.8 m


def reachable(free: np.ndarray, start_rc, goal_rc) -> bool:
    """Breadth-first flood fill over free pixels (8-connected), via connected components."""
    _n, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
    return labels[start_rc] != 0 and labels[start_rc] == labels[goal_rc]


def clearance_m(m):
    free = (~m.occupied).astype(np.uint8)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = 0
    return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution


def rc(m, x, y):
    row, col = m.world_to_pixel(x, y)
    return int(math.floor(row)), int(math.floor(col))


@pytest.mark.parametrize("name", BUNDLED_MAPS)
def test_start_and_goal_are_free_far_and_reachable(name):
    m = load_map(bundled_map_path(name))
    info = bundled_map_info(name)
    (sx, sy, _sth), (gx, gy) = info["start"], info["goal"]
    dist = clearance_m(m)
    assert dist[rc(m, sx, sy)] >= 0.5 and dist[rc(m, gx, gy)] >= 0.5
    assert math.hypot(gx - sx, gy - sy) >= 0.6 * max(m.width_m, m.height_m)
    for radius in (ROBOT_RADIUS_M, PLANNER_CLEARANCE_M):
        assert reachable(dist >= radius, rc(m, sx, sy), rc(m, gx, gy)), f"{name}: goal unreachable at {radius} m"
    World(m, info["start"])  # the sim accepts the start pose


def test_walls_at_least_3_px_thick():
    for name in BUNDLED_MAPS:
        occ = load_map(bundled_map_path(name)).occupied.astype(np.uint8)
        n, labels = cv2.connectedComponents(occ, connectivity=8)
        core = cv2.erode(occ, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE) > 0
        assert len(np.unique(labels[core])) == n - 1, f"{name} has an obstacle thinner than 3 px"
        opened = cv2.morphologyEx(occ, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        assert opened.sum() >= 0.99 * occ.sum()  # only staircase pixels on slanted edges are thinner


def test_maze_walls_block_the_straight_line():
    m = load_map(bundled_map_path("maze"))
    (sx, sy, _), (gx, gy) = bundled_map_info("maze")["start"], bundled_map_info("maze")["goal"]
    t = np.linspace(0.0, 1.0, 2000)
    rows, cols = m.world_to_pixel(sx + t * (gx - sx), sy + t * (gy - sy))
    assert m.occupied[np.floor(rows).astype(int), np.floor(cols).astype(int)].any()


def test_make_maps_reproduces_the_committed_maps(tmp_path):
    out = subprocess.run([sys.executable, os.path.join(MAPS_DIR, "make_maps.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for n in BUNDLED_MAPS:
        committed = cv2.imread(os.path.join(MAPS_DIR, f"{n}.png"), cv2.IMREAD_UNCHANGED)
        fresh = cv2.imread(str(tmp_path / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(committed, fresh), f"maps/{n}.png differs from what make_maps.py draws"
        assert (tmp_path / f"{n}.yaml").read_text() == open(os.path.join(MAPS_DIR, f"{n}.yaml")).read()
