"""``lasernav bench planner``: the thesis's table 4.2, raw A* speed vs other libraries, a random suite.

    lasernav bench planner            # full run (several minutes on 2 cores)
    lasernav bench planner --quick    # CI-sized: one map, few queries (~30 s)

1. Table 4.2 with our code: each bundled map x heuristic, closed loop offline and
   deterministic (simulator core + SLAM core + planner core, no bus, sim time), from the
   map's start to its far goal: A* time per replan (median, p99), optimal path in cells
   (octile A* on the decomposition of the TRUE map), cells actually traversed (distinct
   cells the true trajectory crossed), path length [cm], collisions, overhead vs optimal
   (travelled length / optimal length - 1). The thesis's figures are printed beside ours.
2. Raw A* speed, same grids and queries in one run: ours (numba kernel, and the pure-Python
   kernel) vs ``pathfinding`` (DiagonalMovement.only_when_no_obstacle), networkx (sqrt 2
   diagonals only where both side cells are free; graph built outside the timing) and
   pyastar2d (compiled; prices diagonals at 1 and cuts corners: a speed reference only),
   8-connected octile, on the bundled maps' cell grids and a 512 x 512 maze. Peers that are
   not installed are skipped with a line (``pip install -r requirements-bench.txt``).
3. Random suite: random reachable goals per bundled map from its start, closed loop:
   success rate, collisions, mean path overhead vs optimal. By default on the true map and
   true pose (planner + simulator cores, with the scan-based obstacle stop); ``--suite-slam``
   adds the SLAM core (slower).
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from .astar import astar, available_kernels, warm_up
from .decomposition import DecompositionOptions, decompose
from .follower import FollowerOptions
from .navigator import Navigator, NavigatorOptions

HEURISTIC_ROWS = ("manhattan", "euclidean", "octile")
# thesis table 4.2: map -> heuristic -> (A* ms, optimal cells, path cells, path cm, collisions)
THESIS = {
    "generic": {"manhattan": (0.16, 72, 72, 1441, 0), "euclidean": (1.62, 72, 72, 1441, 0)},
    "maze": {"manhattan": (0.17, 185, 191, 3821, 0), "euclidean": (1.87, 185, 187, 3741, 0)},
    "complex": {"manhattan": (0.04, 92, 96, 1921, 0), "euclidean": (0.72, 92, 97, 1941, 0)},
}
CONTROL_HZ = 15.0
SCAN_HZ = 7.0
MAP_HZ = 2.0
CELL_M = DecompositionOptions().safety_distance_m  # the thesis's "path size (cells)" = length / cell side
SUITE_SCAN_HZ = 2.0  # random suite on the true map: scans only feed the obstacle stop (the scan model is the cost)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="CI-sized run: one map, one heuristic, few queries")
    parser.add_argument("--maps", default="generic,maze,complex",
                        help="comma-separated bundled maps or map .yaml/.pgm/.png paths")
    parser.add_argument("--map", action="append", default=[], metavar="FILE.yaml",
                        help="a map_server map to run the costmap suite on (repeatable); with it, only the "
                             "costmap suite runs unless --parts says otherwise")
    parser.add_argument("--start", default=None, metavar="X,Y[,THETA]",
                        help="start pose on --map maps [m, m, rad]; default a seeded random free pose")
    parser.add_argument("--parts", default="",
                        help="comma-separated parts to run: table,speed,suite,costmap,corridors,floorplans,scale "
                             "(default: all; with --map: costmap)")
    parser.add_argument("--costmap-goals", type=int, default=10, help="costmap suite: random goals per map")
    parser.add_argument("--floorplans", type=int, default=3, help="floor plans in the floor-plan suite")
    parser.add_argument("--corridors", type=int, default=10, help="corridor sweep: corridors per width")
    parser.add_argument("--corridor-res", default="0.05,0.025",
                        help="corridor sweep map resolutions [m/px], comma-separated")
    parser.add_argument("--no-slam", action="store_true", help="costmap / floor-plan suites on the true map + pose")
    parser.add_argument("--premap", action="store_true",
                        help="floor-plan part on buildings SLAM has mapped first: per plan the explorer + SLAM map "
                             "it (services/explore/loop.py), then, the same SLAM still in the loop, the robot drives "
                             "the random reachable goals one after another from where it is; each leg's length "
                             "against the optimum with clearance from the leg's true start (default: each goal "
                             "from an EMPTY map, the reach test)")
    parser.add_argument("--scale-px", type=int, default=2000, help="scale part: costmap side [px]")
    parser.add_argument("--kinematics", choices=("omni", "diff"), default="omni", help="robot base")
    parser.add_argument("--queries", type=int, default=20, help="raw speed: queries per grid")
    parser.add_argument("--suite-goals", type=int, default=50, help="random suite: goals per map")
    parser.add_argument("--suite-slam", action="store_true", help="random suite with the SLAM core too")
    parser.add_argument("--skip", default="", help="comma-separated parts to skip: table,speed,suite")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--log-level", default="WARNING", help="logging level")


# --------------------------------------------------------------------------------- closed loop


@dataclass
class RunResult:
    """One closed-loop run (figures from ground truth)."""

    map_name: str
    heuristic: str
    state: str
    message: str
    sim_time_s: float
    collisions: int
    length_m: float
    cells_traversed: int
    optimal_cells: int
    optimal_m: float
    plan_ms: list[float] = field(default_factory=list)
    final_error_m: float = math.nan
    slam_max_error_m: float = 0.0
    start_xy: tuple | None = None  # true start and goal (set by bench_costmap.drive_legs)
    goal_xy: tuple | None = None

    @property
    def success(self) -> bool:
        return self.state == "reached" and self.final_error_m <= 0.3 and self.collisions == 0

    @property
    def overhead_pct(self) -> float:
        return (self.length_m / self.optimal_m - 1.0) * 100.0 if self.optimal_m > 0 else math.nan


def true_decomposition(map_image, options: DecompositionOptions):
    grid = map_image.to_occupancy_grid()
    return decompose(grid.data, grid.resolution, grid.origin_x, grid.origin_y, options)


def optimal_path(decomp, start_xy, goal_xy):
    """Octile A* (8-connected) on a decomposition: (cells, length m) or (0, nan) if unreachable."""
    s = decomp.world_to_cell(*start_xy)
    g = decomp.world_to_cell(*goal_xy)
    res = astar(decomp.traversable, s, g, connectivity=8, heuristic="octile")
    if res is None:
        return 0, math.nan
    return len(res.cells), res.cost * decomp.cell_m


def closed_loop(map_name: str, heuristic: str = "octile", *, goal=None, start=None, use_slam: bool = True,
                kinematics: str = "omni", max_time_s: float = 300.0, seed: int = 0, map_image=None,
                scan_hz: float = SCAN_HZ, connectivity: int = 8, planner: str = "cells",
                trace=None, time_per_optimum_m: float = 0.0) -> RunResult:
    """Simulator core + (SLAM core) + navigator, in sim time; deterministic for a seed.

    planner: ``cells`` (the thesis's, table 4.2) or ``costmap``; the optimum is measured on the
    true map with the planner's own clearance (cells: octile A* on the decomposition; costmap:
    the shortest path keeping the lethal clearance, string-pulled, see bench_costmap).
    trace: optional ``trace(t, world, nav)`` called after every control step (analysis of a run).
    time_per_optimum_m: the time limit is at least this x the optimum's length [s/m] (long goals).
    """
    from services.maps.map_io import bundled_map_info, bundled_map_path, load_map
    from services.sim.world import SimOptions, World

    if map_image is None:
        map_image = load_map(bundled_map_path(map_name))
    if start is None or goal is None:
        info = bundled_map_info(map_name)
        start = start or info["start"]
        goal = goal or info["goal"]
    margin = 2.0 if use_slam else 0.0
    from .costmap_planner import CostmapPlannerOptions

    opts = NavigatorOptions(planner=planner, heuristic=heuristic, connectivity=connectivity,
                            follower=FollowerOptions(kinematics=kinematics), map_margin_m=margin,
                            costmap=CostmapPlannerOptions(map_margin_m=margin))
    world = World(map_image, start, SimOptions(kinematics=kinematics), seed=seed)
    nav = Navigator(opts)
    truth_map = map_image.to_occupancy_grid()
    slam = None
    if use_slam:
        from services.slam.options import SlamOptions
        from services.slam.slam import Slam

        slam = Slam(SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2]))
    else:
        nav.set_map(truth_map.data, truth_map.resolution, truth_map.origin_x, truth_map.origin_y, 0.0)
    decomp = true_decomposition(map_image, opts.decomposition)
    if planner == "cells":
        opt_cells, opt_m = optimal_path(decomp, start[:2], goal)
    else:
        from .bench_costmap import optimum_with_clearance

        opt_cells, opt_m = optimum_with_clearance(map_image, start[:2], goal, opts.costmap.costmap)
    if time_per_optimum_m > 0 and math.isfinite(opt_m):
        max_time_s = max(max_time_s, time_per_optimum_m * opt_m)
    nav.set_goal(goal[0], goal[1], 0.0)
    t, dt = 0.0, 1.0 / CONTROL_HZ
    next_scan, next_map = 0.0, 0.0
    traj = [world.pose[:2]]
    slam_err = 0.0
    while t < max_time_s:
        if t >= next_scan - 1e-9:
            angles, ranges, _q = world.scan()
            ok = ranges > 0
            if slam is not None:
                p = slam.update(angles, ranges, t)
                pose = (p.x, p.y, p.theta)
                slam_err = max(slam_err, math.hypot(p.x - world.pose[0], p.y - world.pose[1]))
                if t >= next_map - 1e-9:
                    g = slam.occupancy_grid(t)
                    nav.set_map(g.data, g.resolution, g.origin_x, g.origin_y, t)
                    next_map += 1.0 / MAP_HZ
            else:
                pose = world.pose
            nav.set_pose(*pose, t)
            nav.set_scan(angles[ok], ranges[ok], t)
            next_scan += 1.0 / scan_hz
        out = nav.update(t)
        if nav.state != "navigating":
            break
        if out.cmd is not None:
            world.command(*out.cmd, t)
        world.step(dt)
        t += dt
        traj.append(world.pose[:2])
        if trace is not None:
            trace(t, world, nav)
    xy = np.asarray(traj)
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    rows = np.floor((xy[:, 1] - decomp.origin_y) / decomp.cell_m).astype(np.int64)
    cols = np.floor((xy[:, 0] - decomp.origin_x) / decomp.cell_m).astype(np.int64)
    cells = len(np.unique(rows * 100000 + cols))
    x, y, _ = world.pose
    return RunResult(map_name=map_name, heuristic=heuristic, state=nav.state, message=nav.message, sim_time_s=t,
                     collisions=world.collisions, length_m=length, cells_traversed=cells, optimal_cells=opt_cells,
                     optimal_m=opt_m, plan_ms=list(nav.plan_times_ms),
                     final_error_m=math.hypot(x - goal[0], y - goal[1]), slam_max_error_m=slam_err)


QUICK_MAP, QUICK_GOAL = "generic", (8.0, 6.5)  # the CI-sized closed loop: ~7.8 m, around two objects


def quick_closed_loop(heuristic: str = "octile", kinematics: str = "omni") -> RunResult:
    """The reduced closed loop of ``--quick`` (and of the CI test): sim + SLAM + planner cores."""
    return closed_loop(QUICK_MAP, heuristic, goal=QUICK_GOAL, start=None, kinematics=kinematics)


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else math.nan


def table_42(maps, heuristics, kinematics: str, quick: bool = False) -> list[dict]:
    rows = []
    print("\n== Table 4.2 (closed loop: sim core + SLAM core + planner core, sim time) ==")
    hdr = (f"{'map':8} {'heur':9} {'state':8} {'A* med ms':>9} {'p99 ms':>7} {'opt cells':>9} {'cells':>6} "
           f"{'len/cell':>8} {'len cm':>7} {'opt cm':>7} {'over %':>7} {'coll':>4} {'sim s':>6} {'wall s':>6}"
           " | thesis: ms/opt/cells/cm")
    print(hdr)
    for m in maps:
        for h in heuristics:
            t0 = time.perf_counter()
            r = quick_closed_loop(h, kinematics) if quick else closed_loop(m, h, kinematics=kinematics)
            wall = time.perf_counter() - t0
            th = THESIS.get(m, {}).get(h)
            ths = f"{th[0]}/{th[1]}/{th[2]}/{th[3]}" if th else "-"
            row = {"map": m, "heuristic": h, "state": r.state, "success": r.success,
                   "astar_median_ms": statistics.median(r.plan_ms) if r.plan_ms else math.nan,
                   "astar_p99_ms": _pct(r.plan_ms, 99), "replans": len(r.plan_ms), "optimal_cells": r.optimal_cells,
                   "cells_traversed": r.cells_traversed, "length_cells": r.length_m / CELL_M,
                   "length_cm": r.length_m * 100, "optimal_cm": r.optimal_m * 100,
                   "overhead_pct": r.overhead_pct, "collisions": r.collisions, "sim_time_s": r.sim_time_s,
                   "final_error_m": r.final_error_m, "slam_max_error_m": r.slam_max_error_m, "wall_s": wall,
                   "thesis": th}
            rows.append(row)
            print(f"{m:8} {h:9} {r.state:8} {row['astar_median_ms']:9.3f} {row['astar_p99_ms']:7.3f} "
                  f"{r.optimal_cells:9d} {r.cells_traversed:6d} {row['length_cells']:8.1f} {row['length_cm']:7.0f} "
                  f"{row['optimal_cm']:7.0f} "
                  f"{r.overhead_pct:7.2f} {r.collisions:4d} {r.sim_time_s:6.1f} {wall:6.1f} | {ths}")
    return rows


# --------------------------------------------------------------------------------- raw speed


def maze_grid(size: int = 512, corridor: int = 3, wall: int = 1, seed: int = 0) -> np.ndarray:
    """A perfect maze (iterative DFS, seeded) as bool[size, size], corridors ``corridor`` cells wide."""
    rng = np.random.default_rng(seed)
    pitch = corridor + wall
    n = (size - wall) // pitch
    visited = np.zeros((n, n), dtype=bool)
    free = np.zeros((size, size), dtype=bool)

    def open_cell(r, c):
        r0, c0 = wall + r * pitch, wall + c * pitch
        free[r0:r0 + corridor, c0:c0 + corridor] = True

    def open_between(r, c, r2, c2):
        r0, c0 = wall + min(r, r2) * pitch, wall + min(c, c2) * pitch
        if r != r2:
            free[r0:r0 + 2 * corridor + wall, c0:c0 + corridor] = True
        else:
            free[r0:r0 + corridor, c0:c0 + 2 * corridor + wall] = True

    stack = [(0, 0)]
    visited[0, 0] = True
    open_cell(0, 0)
    while stack:
        r, c = stack[-1]
        nbrs = [(r + dr, c + dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= r + dr < n and 0 <= c + dc < n and not visited[r + dr, c + dc]]
        if not nbrs:
            stack.pop()
            continue
        nr, nc = nbrs[int(rng.integers(len(nbrs)))]
        visited[nr, nc] = True
        open_between(r, c, nr, nc)
        stack.append((nr, nc))
    return free


def _queries(free: np.ndarray, k: int, seed: int, min_sep: int):
    """k (start, goal) pairs of connected free cells at least min_sep apart (Chebyshev)."""
    import cv2

    n_lab, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    big = int(np.argmax(sizes))
    cells = np.argwhere(labels == big)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < k:
        a, b = cells[rng.integers(len(cells))], cells[rng.integers(len(cells))]
        if max(abs(a - b)) >= min_sep:
            out.append(((int(a[0]), int(a[1])), (int(b[0]), int(b[1]))))
    return out


def _octile(a, b):
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dr, dc) + (math.sqrt(2) - 1) * min(dr, dc)


def _nx_graph(free: np.ndarray):
    import networkx as nx

    g = nx.Graph()
    h, w = free.shape
    cells = [tuple(map(int, c)) for c in np.argwhere(free)]
    g.add_nodes_from(cells)
    for r, c in cells:
        for dr, dc in ((0, 1), (1, 0)):
            if r + dr < h and c + dc < w and free[r + dr, c + dc]:
                g.add_edge((r, c), (r + dr, c + dc), weight=1.0)
        for dc in (1, -1):
            r2, c2 = r + 1, c + dc
            if r2 < h and 0 <= c2 < w and free[r2, c2] and free[r2, c] and free[r, c2]:
                g.add_edge((r, c), (r2, c2), weight=math.sqrt(2))
    return g


def _time(fn, repeat: int = 1) -> tuple[float, object]:
    best = math.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3, out


COLUMNS = ["ours jps", "ours numba", "ours python", "pathfinding", "networkx", "pyastar2d"]


def raw_speed(grids: dict[str, np.ndarray], queries: int, seed: int, slow_queries: int) -> dict:
    """Per-query median ms of each implementation on each grid; ratios; cost checks."""
    peers = {}
    try:
        from pathfinding.core.diagonal_movement import DiagonalMovement
        from pathfinding.core.grid import Grid
        from pathfinding.finder.a_star import AStarFinder

        peers["pathfinding"] = True
    except ImportError:
        print("pathfinding: not installed, skipped (pip install -r requirements-bench.txt)")
    try:
        import networkx as nx

        peers["networkx"] = True
    except ImportError:
        print("networkx: not installed, skipped (pip install -r requirements-bench.txt)")
    try:
        import pyastar2d

        peers["pyastar2d"] = True
    except ImportError:
        print("pyastar2d: not installed, skipped (pip install -r requirements-bench.txt)")
    kernels = available_kernels()
    if "numba" in kernels:
        kernels = ("jps", *kernels)
    if "numba" not in kernels:
        print("numba: not installed, our compiled kernel skipped")
    print("\n== Raw A* speed: 8-connected, octile, no corner cutting (pyastar2d: corner cutting, diagonal 1) ==")
    print(f"{'grid':14} {'size':>9} {'q':>3} " + " ".join(f"{n:>12}" for n in COLUMNS)
          + "   ratios (peer / ours jps; > 1: ours faster)")
    results = {}
    for name, free in grids.items():
        h, w = free.shape
        qs = _queries(free, queries, seed, min_sep=max(4, min(h, w) // 3))
        n_slow = min(slow_queries, len(qs))
        times: dict[str, list[float]] = {}
        costs: dict[str, list[float]] = {}
        for kern in kernels:
            label = f"ours {kern}"
            use = qs if kern in ("numba", "jps") else qs[:n_slow]
            for s, g in use:
                ms, res = _time(lambda: astar(free, s, g, connectivity=8, heuristic="octile", kernel=kern),
                                repeat=3 if kern in ("numba", "jps") else 1)
                times.setdefault(label, []).append(ms)
                costs.setdefault(label, []).append(res.cost)
        if "pathfinding" in peers:
            matrix = free.astype(np.int32).tolist()
            grid = Grid(matrix=matrix)
            finder = AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
            for s, g in qs[:n_slow]:
                grid.cleanup()
                ms, (path, _runs) = _time(lambda: finder.find_path(grid.node(s[1], s[0]), grid.node(g[1], g[0]), grid))
                times.setdefault("pathfinding", []).append(ms)
                pts = [(n.y, n.x) for n in path]
                costs.setdefault("pathfinding", []).append(
                    sum(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(pts[:-1], pts[1:])))
        if "networkx" in peers:
            graph = _nx_graph(free)
            for s, g in qs[:n_slow]:
                ms, path = _time(lambda: nx.astar_path(graph, s, g, heuristic=_octile, weight="weight"))
                times.setdefault("networkx", []).append(ms)
                costs.setdefault("networkx", []).append(nx.path_weight(graph, path, "weight"))
        if "pyastar2d" in peers:
            weights = np.where(free, 1.0, np.inf).astype(np.float32)
            for s, g in qs:
                ms, _path = _time(lambda: pyastar2d.astar_path(weights, s, g, allow_diagonal=True), repeat=3)
                times.setdefault("pyastar2d", []).append(ms)
        med = {k: statistics.median(v) for k, v in times.items()}
        base = "ours jps" if "ours jps" in med else "ours python"
        # cost check: ours == networkx / pathfinding on the common queries (all exactly optimal)
        exact = True
        for peer in ("networkx", "pathfinding", "ours python", "ours numba"):
            if peer in costs and peer != base:
                k = len(costs[peer])
                exact &= bool(np.allclose(costs[base][:k], costs[peer], atol=1e-6))
        # ratio on the same queries: a peer timed on the first k queries vs ours on those k
        ratios = {k: statistics.median(v) / statistics.median(times[base][:len(v)])
                  for k, v in times.items() if k != base}
        results[name] = {"shape": [h, w], "queries": len(qs), "slow_queries": n_slow, "median_ms": med,
                         "ratio_vs_ours": ratios, "costs_equal_to_optimal_peers": exact}
        cols = " ".join(f"{med[n]:12.3f}" if n in med else f"{'-':>12}" for n in COLUMNS)
        rat = ", ".join(f"{k} {v:.1f}x" for k, v in ratios.items())
        print(f"{name:14} {h:4d}x{w:<4d} {len(qs):3d} {cols}   {rat}; costs exact: {exact}")
    return results


# --------------------------------------------------------------------------------- random suite


def random_goals(map_image, start, n: int, seed: int, min_dist_m: float = 2.0):
    """n goals on traversable cells reachable from the start (true-map decomposition)."""
    d = true_decomposition(map_image, DecompositionOptions())
    import cv2

    _n, labels = cv2.connectedComponents(d.traversable.astype(np.uint8), connectivity=4)
    sr, sc = d.world_to_cell(*start[:2])
    lab = labels[sr, sc]
    cells = np.argwhere((labels == lab) & d.traversable)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r, c = cells[rng.integers(len(cells))]
        x, y = d.cell_to_world(r, c)
        if math.hypot(x - start[0], y - start[1]) >= min_dist_m:
            out.append((float(x), float(y)))
    return out


def random_suite(maps, n_goals: int, seed: int, use_slam: bool, kinematics: str) -> dict:
    from services.maps.map_io import bundled_map_info, bundled_map_path, load_map

    print(f"\n== Random suite: {n_goals} reachable goals per map, closed loop "
          f"({'SLAM core' if use_slam else 'true map + true pose'}) ==")
    print(f"{'map':8} {'goals':>5} {'success %':>9} {'collisions':>10} {'mean over %':>11} {'max over %':>10} {'wall s':>7}")
    out = {}
    for m in maps:
        img = load_map(bundled_map_path(m))
        start = bundled_map_info(m)["start"]
        t0 = time.perf_counter()
        runs = [closed_loop(m, "octile", goal=g, start=start, use_slam=use_slam, kinematics=kinematics,
                            map_image=img, seed=seed + i, scan_hz=SCAN_HZ if use_slam else SUITE_SCAN_HZ)
                for i, g in enumerate(random_goals(img, start, n_goals, seed))]
        wall = time.perf_counter() - t0
        ok = [r for r in runs if r.success]
        over = [r.overhead_pct for r in ok if math.isfinite(r.overhead_pct)]
        failures = [(r.state, r.message) for r in runs if not r.success]
        out[m] = {"goals": len(runs), "success_pct": 100.0 * len(ok) / len(runs),
                  "collisions": sum(r.collisions for r in runs),
                  "mean_overhead_pct": statistics.mean(over) if over else math.nan,
                  "max_overhead_pct": max(over) if over else math.nan, "failures": failures[:5], "wall_s": wall}
        o = out[m]
        print(f"{m:8} {len(runs):5d} {o['success_pct']:9.1f} {o['collisions']:10d} {o['mean_overhead_pct']:11.2f} "
              f"{o['max_overhead_pct']:10.2f} {wall:7.1f}")
        for state, msg in failures[:5]:
            print(f"    failed: {state}: {msg}")
    return out


# --------------------------------------------------------------------------------- main


def machine() -> str:
    import os

    return f"{platform.machine()} {os.cpu_count()} cpu(s), {platform.python_implementation()} {platform.python_version()}"


PARTS = ("table", "speed", "suite", "costmap", "corridors", "floorplans", "scale")
CORRIDOR_FACTORS = (1.1, 1.25, 1.5, 2.0, 3.0)


def _load_maps(names):
    """name -> (MapImage, start or None): bundled names or map files (one-line errors)."""
    import os

    from services.maps.map_io import BUNDLED_MAPS, MapError, bundled_map_info, bundled_map_path, load_map

    out = {}
    for m in names:
        if m in BUNDLED_MAPS and not os.path.exists(m):
            out[m] = (load_map(bundled_map_path(m)), bundled_map_info(m)["start"])
        else:
            try:
                out[os.path.basename(m)] = (load_map(m), None)
            except MapError as exc:
                raise ValueError(str(exc)) from exc
    return out


def run(args: argparse.Namespace) -> int:
    from services.maps.map_io import BUNDLED_MAPS, bundled_map_path, load_map

    maps = [m.strip() for m in args.maps.split(",") if m.strip()]
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    parts = {p.strip() for p in args.parts.split(",") if p.strip()} or (
        {"costmap"} if args.map else set(PARTS))
    if args.premap and args.no_slam:
        print("bench planner: --premap maps each floor plan with SLAM first; it cannot go with --no-slam")
        return 2
    bad = (parts | skip) - set(PARTS)
    if bad:
        print(f"bench planner: unknown part(s) {', '.join(sorted(bad))}; use {', '.join(PARTS)}")
        return 2
    skip |= set(PARTS) - parts
    try:
        loaded = _load_maps(maps)
        extra = _load_maps(args.map)
        if args.start is not None:
            start = tuple(float(v) for v in args.start.split(","))
            if len(start) == 2:
                start = (*start, 0.0)
            if len(start) != 3 or not all(math.isfinite(v) for v in start):
                raise ValueError(f"--start must be X,Y[,THETA] finite numbers, got {args.start!r}")
            extra = {k: (img, start) for k, (img, _s) in extra.items()}
        corridor_res = [float(v) for v in args.corridor_res.split(",") if v.strip()]
    except ValueError as exc:
        print(f"bench planner: {exc}")
        return 2
    bundled = [m for m in maps if m in BUNDLED_MAPS]
    heuristics = HEURISTIC_ROWS
    queries, slow, goals = args.queries, max(3, args.queries // 4), args.suite_goals
    if args.quick:
        maps, heuristics, queries, slow, goals = ["generic"], ("octile",), 5, 2, 3
        bundled = ["generic"]
    t0 = time.perf_counter()
    warm_up()
    from . import search, smooth

    search.warm_up()
    smooth.warm_up()
    print(f"lasernav bench planner on {machine()}; A* kernels: {', '.join(available_kernels())}"
          f" (warm-up {time.perf_counter() - t0:.2f} s)")
    report: dict = {"bench": "planner", "machine": machine(), "quick": bool(args.quick)}
    if "table" not in skip and bundled:
        report["table_4_2"] = table_42(bundled, heuristics, args.kinematics, quick=args.quick)
    if "speed" not in skip:
        grids = {}
        for m in bundled:
            img = load_map(bundled_map_path(m))
            grids[f"{m} cells"] = true_decomposition(img, DecompositionOptions()).traversable
        grids["maze 512" if not args.quick else "maze 128"] = maze_grid(128 if args.quick else 512, seed=args.seed)
        report["raw_speed"] = raw_speed(grids, queries, args.seed, slow)
    if "suite" not in skip and bundled:
        report["random_suite"] = random_suite(bundled, goals, args.seed, args.suite_slam, args.kinematics)
    from . import bench_costmap as bc

    n_cm = 2 if args.quick else args.costmap_goals
    if "costmap" not in skip:
        chosen = dict(extra) if args.map else {}
        if not args.map:
            chosen.update({k: v for k, v in loaded.items() if not args.quick or k == "generic"})
        report["costmap_suite"] = bc.map_suite(chosen, n_cm, args.seed, not args.no_slam, args.kinematics)
    if "corridors" not in skip:
        factors = (1.25,) if args.quick else CORRIDOR_FACTORS
        report["corridor_sweep"] = {f"{r:g}": bc.corridor_sweep(factors, 3 if args.quick else args.corridors,
                                                                 args.seed, args.kinematics, r)
                                    for r in corridor_res}
    if "floorplans" not in skip and args.premap:
        report["floorplan_premap"] = bc.premap_suite(1 if args.quick else args.floorplans, n_cm, args.seed,
                                                     args.kinematics, size_m=(10.0, 8.0) if args.quick else (20.0, 15.0))
    elif "floorplans" not in skip:
        report["floorplan_suite"] = bc.floorplan_suite(1 if args.quick else args.floorplans, n_cm, args.seed,
                                                       not args.no_slam, args.kinematics)
    if "scale" not in skip:
        report["scale"] = bc.scale(400 if args.quick else args.scale_px, args.seed,
                                   steps=30 if args.quick else 120)
    report["wall_s"] = time.perf_counter() - t0
    print(json.dumps(report, default=_json_default, allow_nan=True))
    return 0


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
