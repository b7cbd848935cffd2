"""``lasernav bench slam``: thesis table 4.1 reproduced with our code, plus our ``fast`` default.

    lasernav bench slam                 # every thesis row + fast, three maps, >= 50 m tours
    lasernav bench slam --quick         # CI: 15 m tours, fast + the thesis default row
    lasernav bench slam --maps generic --rows fast,2/2/3/20/20/60 --tour-m 30

For each bundled map a deterministic tour is driven offline with the simulator's World
(omni base, <= 0.5 m/s and 60 deg/s, A1M8 scan model at 7 Hz, seed 0): start -> far goal ->
start ... along a geodesic path, until ``--tour-m`` metres. The scans are generated once
per map and fed to every parameter set, faster than real time. Per row: median / p99 update
time [ms], ATE RMSE [m], max position error [m], mean heading error [deg], relative error
[%] = mean position error / trajectory length, map wall recall (share of observed true wall
cells within one cell of an occupied SLAM cell) and false-occupied share (observed true
free cells, farther than one cell from a wall, marked occupied). The thesis's figures
(table 4.1: time, mean relative error) are printed beside ours. Memory: peak RSS of a
separate process mapping a synthetic 100 m x 100 m hall. Last line: JSON of everything.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import platform
import subprocess
import sys
import time

import numpy as np

THESIS_ROWS = [  # (x_var/y_var/angle_var/range_x/range_y/range_angle, time ms, mean relative error %)
    ("1/1/2/40/40/100", 3000, 0.10), ("1/1/2/30/30/80", 1400, 0.20), ("1/1/2/20/20/60", 450, 0.20),
    ("2/2/3/40/40/100", 600, 0.30), ("2/2/3/30/30/80", 230, 0.38), ("2/2/3/20/20/60", 80, 0.18),
    ("2/2/4/40/40/100", 400, 0.32), ("2/2/4/30/30/80", 180, 0.41), ("2/2/4/20/20/60", 60, 0.21),
    ("3/3/4/40/40/100", 200, 0.45), ("3/3/4/30/30/80", 70, 0.24), ("3/3/4/20/20/60", 20, 0.50),
]
THESIS = {p: (t, e) for p, t, e in THESIS_ROWS}
THESIS_DEFAULT = "2/2/3/20/20/60"
MAX_V_MPS = 0.5
MAX_WZ_RADPS = math.radians(60.0)
SCAN_HZ = 7.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="CI mode: 15 m tours, fast + the thesis default row")
    parser.add_argument("--maps", default="generic,maze,complex", help="comma-separated bundled maps")
    parser.add_argument("--rows", default=None,
                        help="comma-separated parameter sets: 'fast' and/or thesis rows like 2/2/3/20/20/60 "
                             "(default: fast + all 12 thesis rows; --quick: fast + 2/2/3/20/20/60)")
    parser.add_argument("--tour-m", type=float, default=None, help="tour length per map [m] (default 50; quick 15)")
    parser.add_argument("--max-scans", type=int, default=0,
                        help="thesis rows only: use the first N scans of the tour (0 = all) to bound run time")
    parser.add_argument("--no-memory", action="store_true", help="skip the RSS probe (fresh process: after Slam(), kernel loaded, after the first map's tour) and the 100 m x 100 m memory run")
    parser.add_argument("--seed", type=int, default=0, help="scan model seed")
    g = parser.add_argument_group("real logs and drift (services/slam/bench_dataset.py)")
    g.add_argument("--dataset", action="append", default=None, metavar="FILE.log.gz",
                   help="run a CARMEN log instead of the thesis table (repeatable): ATE/RPE vs its corrected poses")
    g.add_argument("--drift-tour", action="store_true",
                   help="looped --tour-m (default 150 m) tours on --maps with injected odometry drift, "
                        "with and without loop closure")
    g.add_argument("--modes", default="odom,odom+noise,none",
                   help="dataset priors: odom (the log's), odom+noise (injected drift), none (default all)")
    g.add_argument("--closures", default="on,off", help="loop closure: on, off or on,off (default on,off)")
    g.add_argument("--odom-noise", type=float, default=0.05, help="injected odometry noise, share of each step (default 0.05)")
    g.add_argument("--odom-drift-deg-per-m", type=float, default=2.0, help="injected heading noise [deg/m] (default 2)")
    g.add_argument("--range-max-m", type=float, default=30.0, help="dataset: usable range [m] (default 30)")
    g.add_argument("--resolution-m", type=float, default=0.05, help="dataset: grid cell [m] (default 0.05)")
    g.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="dataset / drift tour: override a SlamOptions field (repeatable), e.g. search_linear_m=0.8")


# --- tour ----------------------------------------------------------------------------------
def geodesic(free: np.ndarray, goal_rc: tuple[int, int]) -> np.ndarray:
    """8-connected geodesic distance [px] from goal over ``free`` (vectorised relaxation)."""
    h, w = free.shape
    inf = np.float64(1e12)
    d = np.full((h + 2, w + 2), inf)
    d[goal_rc[0] + 1, goal_rc[1] + 1] = 0.0
    mask = np.zeros((h + 2, w + 2), bool)
    mask[1:-1, 1:-1] = free
    moves = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0), (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)),
             (1, -1, math.sqrt(2)), (1, 1, math.sqrt(2))]
    for _ in range(h * w):
        inner = d[1:-1, 1:-1]
        best = inner.copy()
        for dr, dc, cost in moves:
            np.minimum(best, d[1 + dr:h + 1 + dr, 1 + dc:w + 1 + dc] + cost, out=best)
        best[~free] = inf
        if np.array_equal(best, inner):
            break
        d[1:-1, 1:-1] = best
    return d[1:-1, 1:-1]


def path_between(map_image, clearance_m: np.ndarray, a: tuple[float, float], b: tuple[float, float],
                 margin_m: float = 0.45) -> np.ndarray:
    """Map-frame waypoints (K, 2) from a to b through cells with clearance >= margin_m."""
    free = clearance_m >= margin_m
    ra, ca = (int(v) for v in map_image.world_to_pixel(*a))
    rb, cb = (int(v) for v in map_image.world_to_pixel(*b))
    free[ra, ca] = free[rb, cb] = True
    d = geodesic(free, (rb, cb))
    if d[ra, ca] >= 1e11:
        raise RuntimeError(f"map '{map_image.name}': no path from {a} to {b} with {margin_m} m clearance")
    r, c = ra, ca
    cells = [(r, c)]
    h, w = d.shape
    while (r, c) != (rb, cb):       # steepest descent, one cell per step (bench setup, not a hot path)
        r0, r1, c0, c1 = max(r - 1, 0), min(r + 2, h), max(c - 1, 0), min(c + 2, w)
        win = d[r0:r1, c0:c1]
        i, j = np.unravel_index(int(np.argmin(win)), win.shape)
        if win[i, j] >= d[r, c]:
            raise RuntimeError(f"map '{map_image.name}': path descent stuck at cell {(r, c)}")
        r, c = r0 + int(i), c0 + int(j)
        cells.append((r, c))
    rc = np.array(cells[::4] + [cells[-1]], np.float64)
    x, y = map_image.pixel_to_world(rc[:, 0], rc[:, 1])
    return np.column_stack([x, y])


def drive_tour(name: str, tour_m: float, seed: int = 0, **scan_options):
    """Drive the scripted tour on bundled map ``name``; returns (scans, truths, map_image).

    scans: list of (angles_rad, ranges_m, stamp); truths: (N, 3) poses at the scan times.
    """
    from services.maps.map_io import bundled_map_info, bundled_map_path, load_map
    from services.sim.scan_model import ScanModelOptions
    from services.sim.world import SimOptions, World

    m = load_map(bundled_map_path(name))
    info = bundled_map_info(name)
    start = tuple(info["start"])
    world = World(m, start, SimOptions(max_vx_mps=MAX_V_MPS, max_vy_mps=MAX_V_MPS, max_wz_radps=MAX_WZ_RADPS),
                  ScanModelOptions(rate_hz=SCAN_HZ, **scan_options), seed=seed)
    clearance = world._clearance_m
    leg = None
    for margin in (0.6, 0.5, 0.4, 0.3):     # widest clearance that still connects start and goal
        try:
            leg = path_between(m, clearance, start[:2], tuple(info["goal"]), margin)
            break
        except RuntimeError:
            continue
    if leg is None:
        raise RuntimeError(f"map '{name}': no path from start to goal")
    legs = [leg, leg[::-1]]
    scans, truths = [], []
    driven = 0.0
    dt = 1.0 / SCAN_HZ
    k = 0
    stuck = 0
    while driven < tour_m:
        path = legs[k % 2]
        k += 1
        i = 0
        while i < len(path) - 1 and driven < tour_m:
            x, y, th = world.pose
            # advance the target index along the path (lookahead 0.5 m)
            while i < len(path) - 1 and math.hypot(path[i][0] - x, path[i][1] - y) < 0.3:
                i += 1
            tx, ty = path[i]
            dx, dy = tx - x, ty - y
            dist = math.hypot(dx, dy)
            v = min(MAX_V_MPS, 1.5 * dist)
            c, s = math.cos(th), math.sin(th)
            vx, vy = (c * dx + s * dy) / max(dist, 1e-9) * v, (-s * dx + c * dy) / max(dist, 1e-9) * v
            heading_err = math.atan2(dy, dx) - th
            heading_err = math.atan2(math.sin(heading_err), math.cos(heading_err))
            wz = max(-MAX_WZ_RADPS, min(MAX_WZ_RADPS, 2.0 * heading_err))
            angles, ranges, _q = world.scan()
            scans.append((angles, ranges, world.time_s))
            truths.append(world.pose)
            before = world.pose
            world.command(vx, vy, wz)
            world.step(dt)
            step = math.hypot(world.pose[0] - before[0], world.pose[1] - before[1])
            driven += step
            stuck = stuck + 1 if step < 1e-3 and abs(wz) < 1e-3 else 0
            if stuck > 50 or len(scans) > 20 * SCAN_HZ * tour_m / MAX_V_MPS:
                raise RuntimeError(f"map '{name}': scripted tour stuck at {world.pose}")
    return scans, np.array(truths), m, world.collisions


# --- evaluation ----------------------------------------------------------------------------
def map_quality(grid, map_image) -> tuple[float, float]:
    """(wall recall, false-occupied share) of a SLAM OccupancyGrid against the true map."""
    import cv2

    occ_true = map_image.occupied
    free_true = ~occ_true & ~map_image.unknown
    h, w = occ_true.shape
    rows, cols = np.mgrid[0:h, 0:w]
    x, y = map_image.pixel_to_world(rows + 0.0, cols + 0.0)
    r, c = grid.world_to_cell(x, y)
    r = np.floor(r).astype(np.int64)
    c = np.floor(c).astype(np.int64)
    inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width)
    slam = np.full((h, w), -1, np.int16)
    slam[inside] = grid.data[r[inside], c[inside]]
    occ_slam = (slam > 50).astype(np.uint8)
    known = slam >= 0
    occ_near = cv2.dilate(occ_slam, np.ones((3, 3), np.uint8)) > 0
    known_near = cv2.dilate(known.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    # true wall surface: occupied with a free 4-neighbour, observed (known within one cell)
    free_u8 = free_true.astype(np.uint8)
    surface = occ_true & (cv2.dilate(free_u8, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)) > 0)
    walls = surface & known_near
    recall = float(occ_near[walls].mean()) if walls.any() else float("nan")
    far_free = free_true & (cv2.dilate(occ_true.astype(np.uint8), np.ones((3, 3), np.uint8)) == 0) & known
    false_occ = float(occ_slam[far_free].mean()) if far_free.any() else float("nan")
    return recall, false_occ


def run_row(row: str, scans, truths, map_image, start, max_scans: int = 0) -> dict:
    from services.slam.options import SlamOptions, thesis_parameters
    from services.slam.slam import Slam

    base = dict(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2])
    if row == "fast":
        options = SlamOptions(**base)
    else:
        options = SlamOptions(matcher="bruteforce", **thesis_parameters(row), **base)
    n = len(scans) if (row == "fast" or not max_scans) else min(max_scans, len(scans))
    slam = Slam(options)
    slam.warm_up()
    est, ms, cpu = [], [], []
    for angles, ranges, stamp in scans[:n]:
        c0 = time.thread_time()
        p = slam.update(angles, ranges, stamp)
        cpu.append((time.thread_time() - c0) * 1e3)
        est.append((p.x, p.y, p.theta))
        ms.append(p.update_ms)
    est = np.array(est)
    tru = truths[:n]
    err = np.hypot(est[:, 0] - tru[:, 0], est[:, 1] - tru[:, 1])
    dth = np.abs((est[:, 2] - tru[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    length = float(np.hypot(*np.diff(tru[:, :2], axis=0).T).sum())
    slam.close()
    recall, false_occ = map_quality(slam.occupancy_grid(0.0), map_image)
    t = np.array(ms[1:]) if len(ms) > 1 else np.array(ms)
    tc = np.array(cpu[1:]) if len(cpu) > 1 else np.array(cpu)
    return {"row": row, "scans": n, "length_m": round(length, 2), "median_ms": round(float(np.median(t)), 2),
            "p99_ms": round(float(np.percentile(t, 99)), 2), "cpu_median_ms": round(float(np.median(tc)), 2),
            "cpu_p99_ms": round(float(np.percentile(tc, 99)), 2), "ate_rmse_m": round(float(np.sqrt((err ** 2).mean())), 4),
            "max_err_m": round(float(err.max()), 4), "mean_heading_err_deg": round(float(np.degrees(dth.mean())), 3),
            "rel_err_pct": round(float(100.0 * err.mean() / max(length, 1e-9)), 4),
            "wall_recall": round(recall, 4), "false_occupied": round(false_occ, 5), "rejected": slam.rejected,
            "thesis_ms": THESIS.get(row, (None, None))[0], "thesis_rel_err_pct": THESIS.get(row, (None, None))[1]}


# --- memory ----------------------------------------------------------------------------------
def memory_run(size_m: float = 100.0) -> dict:
    """Map a synthetic size_m x size_m pillar hall (perimeter drive, odometry prior); peak RSS."""
    import resource

    from services.slam.options import SlamOptions
    from services.slam.slam import Slam, relative
    from services.slam.synthetic import a1m8_angles, grid_of_pillars, noisy_scan

    segs = grid_of_pillars(size_m, spacing_m=5.0, pillar_m=0.5)
    rng = np.random.default_rng(0)
    ang = a1m8_angles(600)
    m = 2.5
    corners = [(m, m), (size_m - m, m), (size_m - m, size_m - m), (m, size_m - m), (m, m + 5.0)]
    pts = []
    for (ax, ay), (bx, by) in zip(corners[:-1], corners[1:]):
        n = int(math.hypot(bx - ax, by - ay) / 0.35)
        th = math.atan2(by - ay, bx - ax)
        pts += [(ax + (bx - ax) * k / n, ay + (by - ay) * k / n, th) for k in range(n)]
    slam = Slam(SlamOptions(initial_x_m=pts[0][0], initial_y_m=pts[0][1], initial_theta_rad=pts[0][2]))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    prev = pts[0]
    errs = []
    for k, pose in enumerate(pts):
        r = noisy_scan(segs, pose, ang, rng)
        p = slam.update(ang, r, k * 0.5, motion_prior=relative(prev, pose) if k else None)
        errs.append(math.hypot(p.x - pose[0], p.y - pose[1]))
        prev = pose
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    g = slam.grid
    return {"map_m": [round(g.width * g.resolution, 1), round(g.height * g.resolution, 1)],
            "grid_mb": round(g.nbytes / 2 ** 20, 1), "peak_rss_mb": round(rss / 1024, 1),
            "rss_before_mb": round(rss0 / 1024, 1), "scans": len(pts), "max_err_m": round(max(errs), 3)}


def _rss_now_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def rss_probe(path: str) -> dict:
    """RSS [MB] of a fresh process at each stage of a SLAM run on the tour saved at ``path``
    (pickle: scans [(angles, ranges, stamp)], start pose): after importing the core, right after ``Slam()``, after
    ``warm_up()`` (the numba kernel loaded), and after feeding every scan (loop closure on, the
    back end inline: steady state, gtsam loaded once a loop closed); MB per 1000 m^2 mapped."""
    import gc

    with open(path, "rb") as f:
        t = pickle.load(f)
    r = {"start_mb": _rss_now_mb()}
    from services.slam.options import SlamOptions
    from services.slam.slam import Slam

    r["imported_mb"] = _rss_now_mb()
    st = t["start"]
    slam = Slam(SlamOptions(initial_x_m=float(st[0]), initial_y_m=float(st[1]), initial_theta_rad=float(st[2]),
                            loop_background=False))
    r["constructed_mb"] = _rss_now_mb()
    slam.warm_up()
    r["warm_mb"] = _rss_now_mb()
    half = len(t["scans"]) // 2
    mark = None      # (RSS, known m^2) once the one-off loads are done: half way, or after gtsam's import
    for k, (a, rr, stamp) in enumerate(t["scans"]):
        slam.update(a, rr, stamp)
        if k >= half and (mark is None or (not mark[2] and "gtsam" in sys.modules)):
            gc.collect()
            g = slam.grid
            mark = (_rss_now_mb(), float((g.known > 0).sum()) * g.resolution ** 2, "gtsam" in sys.modules)
    gc.collect()
    r["end_mb"] = _rss_now_mb()
    g = slam.grid
    known = float((g.known > 0).sum()) * g.resolution ** 2
    r.update({"scans": len(t["scans"]), "mapped_m2": round(known, 1), "closures": slam.loop_closures,
              "numba_loaded": "numba" in sys.modules, "gtsam_loaded": "gtsam" in sys.modules,
              "growth_from_mb": mark[0], "growth_m2": round(known - mark[1], 1),
              "per_1000m2_mb": (round((r["end_mb"] - mark[0]) / (known - mark[1]) * 1000.0, 1)
                                if known - mark[1] >= 50.0 else None)})
    slam.close()
    return {k: (round(v, 1) if isinstance(v, float) else v) for k, v in r.items()}


def _rss_subprocess(scans, start) -> dict:
    """rss_probe in a fresh interpreter (only what the SLAM core imports is loaded)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "tour.pickle")
        with open(path, "wb") as f:
            pickle.dump({"scans": [(np.asarray(a), np.asarray(r), float(t)) for a, r, t in scans],
                         "start": tuple(float(v) for v in start)}, f)
        code = f"import json; from services.slam.bench import rss_probe; print(json.dumps(rss_probe({path!r})))"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900,
                             cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"rc {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def rss_text(r: dict) -> str:
    if "error" in r:
        return f"RSS probe failed: {r['error']}"
    return (f"RSS (fresh process): core imported {r['imported_mb']:.0f} MB, right after Slam() {r['constructed_mb']:.0f} MB, "
            f"kernel loaded (warm_up) {r['warm_mb']:.0f} MB, after {r['scans']} scans {r['end_mb']:.0f} MB "
            f"({r['mapped_m2']:.0f} m^2 mapped, {r['closures']} loop closures, gtsam "
            f"{'loaded' if r['gtsam_loaded'] else 'not loaded'}); "
            + (f"growth {r['per_1000m2_mb']:.1f} MB per 1000 m^2 (from {r['growth_from_mb']:.0f} MB over the last "
               f"{r['growth_m2']:.0f} m^2: second half, after gtsam's import)" if r["per_1000m2_mb"] is not None else
               f"growth per 1000 m^2 not measurable here (only {r['growth_m2']:.0f} m^2 mapped after the one-off loads; "
               f"see bench slam --dataset)"))


def _memory_subprocess() -> dict:
    code = "import json; from services.slam.bench import memory_run; print(json.dumps(memory_run()))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900,
                         cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"rc {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _run_dataset(args: argparse.Namespace) -> int:
    from services.logs.carmen import CarmenFormatError
    from services.maps.map_io import BUNDLED_MAPS
    from services.slam import bench_dataset as bd

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("odom", "odom+noise", "none")]
    closures = {"on": True, "off": False}
    lcs = [c.strip() for c in args.closures.split(",") if c.strip()]
    if bad or not modes or not lcs or any(c not in closures for c in lcs):
        print("bench slam: --modes takes odom,odom+noise,none and --closures on,off", file=sys.stderr)
        return 2
    lc = [closures[c] for c in lcs]
    try:
        overrides = bd.parse_overrides(args.set)
    except ValueError as exc:
        print(f"bench slam: {exc}", file=sys.stderr)
        return 2
    print(f"lasernav bench slam (datasets): {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}; injected noise {args.odom_noise:g} of each step, {args.odom_drift_deg_per_m:g} deg/m")
    print(bd.HEADER)
    results = []
    for path in args.dataset or []:
        try:
            rows = bd.dataset_runs(path, modes, lc, range_max_m=args.range_max_m, noise=args.odom_noise,
                                   drift_deg_per_m=args.odom_drift_deg_per_m, seed=args.seed,
                                   resolution_m=args.resolution_m, overrides=overrides)
        except CarmenFormatError as exc:
            print(f"bench slam: {exc}", file=sys.stderr)
            return 2
        for r in rows:
            print(bd.row_text(r), flush=True)
        results += rows
    if args.drift_tour:
        maps = [m.strip() for m in args.maps.split(",") if m.strip()]
        if any(m not in BUNDLED_MAPS for m in maps):
            print(f"bench slam: unknown map in {args.maps!r} (bundled: {', '.join(BUNDLED_MAPS)})", file=sys.stderr)
            return 2
        rows = bd.drift_tour_runs(maps, args.tour_m or 150.0, lc, noise=args.odom_noise,
                                  drift_deg_per_m=args.odom_drift_deg_per_m, seed=args.seed, overrides=overrides)
        for r in rows:
            print(bd.row_text(r), flush=True)
        results += rows
    print(json.dumps({"bench": "slam-datasets", "results": results}))
    return 0


# --- main ------------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    from services.maps.map_io import BUNDLED_MAPS, bundled_map_info
    from services.slam.options import SlamOptionsError, thesis_parameters

    import cv2

    cv2.setNumThreads(1)   # one update = one core; OpenCV's thread pool only adds contention here
    if args.dataset or args.drift_tour:
        return _run_dataset(args)
    maps = [m.strip() for m in args.maps.split(",") if m.strip()]
    for m in maps:
        if m not in BUNDLED_MAPS:
            print(f"bench slam: unknown map {m!r} (bundled: {', '.join(BUNDLED_MAPS)})", file=sys.stderr)
            return 2
    if args.rows:
        rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    else:
        rows = ["fast", THESIS_DEFAULT] if args.quick else ["fast"] + [p for p, _, _ in THESIS_ROWS]
    try:
        for r in rows:
            if r != "fast":
                thesis_parameters(r)
    except SlamOptionsError as exc:
        print(f"bench slam: {exc}", file=sys.stderr)
        return 2
    tour_m = args.tour_m if args.tour_m is not None else (15.0 if args.quick else 50.0)
    if not (tour_m > 0):
        print("bench slam: --tour-m must be > 0", file=sys.stderr)
        return 2
    machine = f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} {platform.python_version()}"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine += f", load average {load:.1f} at start"
    print(f"lasernav bench slam: {machine}; tours {tour_m:g} m at <= {MAX_V_MPS} m/s, <= 60 deg/s, {SCAN_HZ:g} Hz scans")
    header = (f"{'map':<8} {'row':<16} {'scans':>5} {'med ms':>7} {'p99 ms':>7} {'cpu med':>7} {'cpu p99':>7} "
              f"{'ATE m':>7} {'max m':>6} "
              f"{'hdg deg':>7} {'rel %':>7} {'walls':>6} {'f.occ':>6} | {'thesis ms':>9} {'thesis %':>8}")
    results = []
    first_tour = None
    for name in maps:
        t0 = time.perf_counter()
        scans, truths, m, collisions = drive_tour(name, tour_m, seed=args.seed)
        start = tuple(bundled_map_info(name)["start"])
        if first_tour is None:
            first_tour = (scans, start)
        print(f"\n{name}: {len(scans)} scans, {collisions} collisions, tour generated in "
              f"{time.perf_counter() - t0:.1f} s")
        print(header)
        for row in rows:
            res = run_row(row, scans, truths, m, start, args.max_scans)
            res["map"] = name
            results.append(res)
            tm = res["thesis_ms"]
            te = res["thesis_rel_err_pct"]
            print(f"{name:<8} {row:<16} {res['scans']:>5} {res['median_ms']:>7.2f} {res['p99_ms']:>7.2f} "
                  f"{res['cpu_median_ms']:>7.2f} {res['cpu_p99_ms']:>7.2f} "
                  f"{res['ate_rmse_m']:>7.4f} {res['max_err_m']:>6.3f} {res['mean_heading_err_deg']:>7.3f} "
                  f"{res['rel_err_pct']:>7.4f} {res['wall_recall']:>6.3f} {res['false_occupied']:>6.4f} | "
                  f"{('~%d' % tm) if tm else '-':>9} {('%.2f' % te) if te else '-':>8}", flush=True)
    rss = None
    if not args.no_memory and maps:
        rss = _rss_subprocess(first_tour[0], first_tour[1])
        print(f"\n{rss_text(rss)}")
    memory = None
    if not args.no_memory and not args.quick:
        memory = _memory_subprocess()
        print(f"\nmemory, synthetic 100 m x 100 m hall: {memory}")
    print(json.dumps({"bench": "slam", "machine": machine, "tour_m": tour_m, "quick": bool(args.quick),
                      "results": results, "rss": rss, "memory": memory}))
    return 0
