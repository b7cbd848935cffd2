"""``lasernav bench sim``: speed of the scan model and of the physics.

For each bundled map: scans/s of ScanModel.scan (600 samples per revolution, 8 m range)
over 64 seeded random free poses, the time per scan, the same rays cast with the
alternative fixed-step marcher, and World physics steps/s (omni base driving in circles,
collision checks included). Each call is repeated ``--reps`` times and its fastest run
counts (the least disturbed on a shared machine). Prints a table, then one JSON line as
the very last line.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--poses", type=int, default=64, help="seeded random free poses per map")
    parser.add_argument("--reps", type=int, default=5, help="repetitions per pose (the fastest counts)")
    parser.add_argument("--samples", type=int, default=600, help="samples per revolution")
    parser.add_argument("--range-m", type=float, default=8.0, help="effective lidar range [m]")
    parser.add_argument("--seed", type=int, default=0, help="random seed for the poses")
    parser.add_argument("--log-level", default="WARNING", help=argparse.SUPPRESS)


def random_free_poses(world, rng: np.random.Generator, count: int) -> list[tuple[float, float, float]]:
    """Seeded random poses where the robot fits."""
    m = world.map
    poses = []
    while len(poses) < count:
        x = rng.uniform(m.origin_x, m.origin_x + m.width_m)
        y = rng.uniform(m.origin_y, m.origin_y + m.height_m)
        if not world.collides(x, y):
            poses.append((x, y, rng.uniform(-np.pi, np.pi)))
    return poses


def mean_best_s(calls, reps: int) -> float:
    """Mean over ``calls`` of each call's shortest wall time in ``reps`` repetitions [s].

    Per-call minima are the timings least disturbed by other processes on a shared machine.
    """
    total = 0.0
    for fn in calls:
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        total += best
    return total / len(calls)


def bench_map(name: str, poses_n: int, reps: int, samples: int, range_m: float, seed: int) -> dict:
    from services.maps.map_io import bundled_map_info, bundled_map_path, load_map
    from services.sim.scan_model import RayCaster, ScanModelOptions
    from services.sim.world import World

    m = load_map(bundled_map_path(name))
    opts = ScanModelOptions(samples_min=samples, samples_max=samples, range_max_m=range_m)
    world = World(m, bundled_map_info(name)["start"], scan_options=opts, seed=seed)
    poses = random_free_poses(world, np.random.default_rng(seed), poses_n)
    model = world.scan_model
    march = RayCaster(m, method="march")
    model.scan(*poses[0])  # warm-up
    hits = [int((model.scan(*pose)[1] > 0).sum()) for pose in poses]
    scan_calls = [lambda p=pose: model.scan(*p) for pose in poses]
    angles = model.device_angles_deg() * (-np.pi / 180.0)
    march_calls = [lambda p=pose: march.cast(p[0], p[1], angles + p[2], range_m) for pose in poses]
    dda_calls = [lambda p=pose: model.caster.cast(p[0], p[1], angles + p[2], range_m) for pose in poses]
    dt = 1.0 / world.options.physics_hz
    world.command(0.5, 0.2, 0.8)

    def physics_100() -> None:
        for k in range(100):
            if k % 10 == 0:  # keep the deadman from stopping the robot
                world.command(0.5, 0.2, 0.8)
            world.step(dt)

    scan_s = mean_best_s(scan_calls, reps)
    march_s = mean_best_s(march_calls, reps)
    dda_s = mean_best_s(dda_calls, reps)
    step_s = mean_best_s([physics_100] * 10, reps) / 100
    return {
        "map": name,
        "size_px": [m.width, m.height],
        "scans_per_s": 1.0 / scan_s,
        "ms_per_scan": 1000.0 * scan_s,
        "hit_fraction": sum(hits) / (len(poses) * samples),
        "dda_ms_per_cast": 1000.0 * dda_s,
        "march_ms_per_cast": 1000.0 * march_s,
        "physics_steps_per_s": 1.0 / step_s,
        "collisions": world.collisions,
    }


def run(args: argparse.Namespace) -> int:
    from services.maps.map_io import BUNDLED_MAPS

    try:
        rows = [bench_map(n, max(1, args.poses), max(1, args.reps), args.samples, args.range_m, args.seed)
                for n in BUNDLED_MAPS]
    except ValueError as exc:  # bad --samples / --range-m / --seed: one line, exit 2
        print(f"lasernav bench sim: {exc}", file=sys.stderr)
        return 2
    print(f"lasernav bench sim: {args.samples} samples/revolution, {args.range_m:g} m range, "
          f"{platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"{'map':<9} {'pixels':>9} {'scans/s':>9} {'ms/scan':>8} {'dda ms':>7} {'march ms':>9} {'hits':>6} "
          f"{'steps/s':>10}")
    for r in rows:
        print(f"{r['map']:<9} {r['size_px'][0]:>4}x{r['size_px'][1]:<4} {r['scans_per_s']:>9.0f} "
              f"{r['ms_per_scan']:>8.2f} {r['dda_ms_per_cast']:>7.2f} {r['march_ms_per_cast']:>9.2f} "
              f"{100 * r['hit_fraction']:>5.0f}% {r['physics_steps_per_s']:>10.0f}")
    print("scans/s, ms/scan: full ScanModel.scan (exact DDA ray casting + noise + quality); dda ms / march ms: "
          "ray casting alone, exact traversal vs fixed-step marcher; steps/s: World physics sub-steps (moving)")
    result = {
        "bench": "sim",
        "samples": args.samples,
        "range_m": args.range_m,
        "maps": {r["map"]: {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items() if k != "map"}
                 for r in rows},
        "min_scans_per_s": round(min(r["scans_per_s"] for r in rows), 1),
        "min_physics_steps_per_s": round(min(r["physics_steps_per_s"] for r in rows), 1),
    }
    print(json.dumps(result))
    return 0
