"""``lasernav bench explore``: frontier exploration, ours against Yamauchi's nearest frontier.

    lasernav bench explore                 # bundled maps + 2 random floor plans, both strategies
    lasernav bench explore --quick         # CI-sized: one small floor plan, both strategies (~20 s)
    lasernav bench explore --plans 5 --seed 7 --kinematics diff

Each world is explored twice, side by side with the same seed: by our explorer (``--strategy
tour``, the default: the first frontier of a short tour over grid path distances through the
region near the robot, the robot's room first, frontiers of small enclosed unknown pockets skipped; ``cost``: path distance against expected gain; targets dropped once
observed either way) and by the
nearest-frontier baseline (Yamauchi 1997: the nearest frontier by path distance, driven to
until reached), in the closed loop of loop.py (simulator + SLAM + planner + explorer cores,
sim time, no bus). Worlds: the bundled maps from their suggested start, and seeded random
floor plans (services/maps/floorplan.py: rooms, doors, furniture) from their start; plus
``glass``, a room whose far side lies behind a lidar-transparent glass wall (ours only), whose
frontiers must be blacklisted, not retried.

Figures from ground truth per run: distance driven, coverage (share of the robot-reachable
free space the final SLAM map knows; "+0.1m": of the space reachable with 0.1 m spare clearance),
wall recall (true walls bordering it mapped occupied
within 0.1 m), collisions, frontiers selected / blacklisted / deferred, re-selections (a
frontier selected again after it was reached or blacklisted: oscillation), SLAM's loop
closures ("loops"; the back end runs as in ``lasernav slam`` unless ``--no-loop-closure``) and
its final position error ("err m"), sim and wall time. The planner is built exactly as
``lasernav planner`` builds it with its defaults (the costmap planner; loop.make_navigator).
Targets (issue 17): coverage >= 95 %, 0 collisions, 0 re-selections, >= 10 % less distance
than the baseline, wall recall >= 95 %. Distances are compared only on worlds that both runs
mapped to >= 95 % (a run that stopped early drove less); the others are listed as n/a. Runs go to ``--workers`` processes. The last line
printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import platform
import time

TARGETS = {"coverage": 0.95, "wall_recall": 0.95, "saving": 0.10}
DEFAULT_MAPS = "generic,maze,complex"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="CI-sized: one small floor plan, both strategies")
    parser.add_argument("--maps", default=DEFAULT_MAPS, help="comma-separated bundled maps ('' = none)")
    parser.add_argument("--plans", type=int, default=2, help="random floor plans (20 x 15 m) to explore")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first floor plan (and of the simulator)")
    parser.add_argument("--door-m", default="0.8,0.9", metavar="MIN,MAX",
                        help="floor-plan door widths [m] (the generator's own default is 0.7,0.9; the bench keeps "
                             "0.8,0.9, the worlds of its earlier figures)")
    parser.add_argument("--strategy", choices=("tour", "cost"), default="tour",
                        help="ours: tour (first frontier of the shortest tour, the default) or cost (the greedy "
                             "distance-against-gain rule of the earlier figures); the baseline is always nearest")
    parser.add_argument("--kinematics", choices=("omni", "diff"), default="omni", help="robot base")
    parser.add_argument("--no-loop-closure", action="store_true",
                        help="SLAM front end only (default: its back end with loop closure, as `lasernav slam` runs, "
                             "inline so runs stay deterministic)")
    parser.add_argument("--max-time-s", type=float, default=1500.0, help="sim-time limit per run [s]")
    parser.add_argument("--no-glass", action="store_true", help="skip the glass-wall world")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (one run each)")
    parser.add_argument("--log-level", default="WARNING", help="logging level")


def _world(spec: dict):
    """(map_image, start, glass or None) of a world spec."""
    from services.maps.floorplan import random_floor_plan
    from services.maps.map_io import bundled_map_info, bundled_map_path, load_map

    from .loop import glass_world

    if spec["kind"] == "bundled":
        return load_map(bundled_map_path(spec["name"])), bundled_map_info(spec["name"])["start"], None
    if spec["kind"] == "plan":
        plan = random_floor_plan(spec["seed"], width_m=spec["width_m"], height_m=spec["height_m"],
                                 door_m=tuple(spec["door_m"]))
        return plan.map, plan.start, None
    m, glass, start = glass_world()
    return m, start, glass


def run_one(job: dict) -> dict:
    """One exploration run (in a worker process): the figures as a dict."""
    from .explorer import ExplorerOptions
    from .loop import explore_closed_loop

    m, start, glass = _world(job["world"])
    if job["strategy"] == "nearest":
        options = ExplorerOptions(strategy="nearest", switch_on_vanish=False)
    else:
        options = ExplorerOptions(strategy=job["strategy"])
    r = explore_closed_loop(m, start, options=options, kinematics=job["kinematics"], seed=job["seed"],
                            max_time_s=job["max_time_s"], glass=glass, loop_closure=job["loop_closure"])
    out = r.figures()
    out.update(world=job["world"]["label"], strategy=job["strategy"], message=r.message)
    return out


def _jobs(args) -> list[dict]:
    door = tuple(float(v) for v in str(args.door_m).split(","))
    if len(door) != 2:
        raise ValueError(f"--door-m {args.door_m!r}: expected MIN,MAX in metres, e.g. 0.8,0.9")
    worlds = []
    if args.quick:
        worlds.append({"kind": "plan", "label": f"plan{args.seed}-8x6", "seed": args.seed, "width_m": 8.0,
                       "height_m": 6.0, "door_m": door})
    else:
        for name in [n.strip() for n in args.maps.split(",") if n.strip()]:
            worlds.append({"kind": "bundled", "label": name, "name": name})
        for k in range(args.plans):
            worlds.append({"kind": "plan", "label": f"plan{args.seed + k}", "seed": args.seed + k, "width_m": 20.0,
                           "height_m": 15.0, "door_m": door})
    common = {"kinematics": args.kinematics, "seed": args.seed, "max_time_s": args.max_time_s,
              "loop_closure": not args.no_loop_closure}
    jobs = [{"world": w, "strategy": s, **common} for w in worlds for s in (args.strategy, "nearest")]
    if not args.quick and not args.no_glass:
        jobs.append({"world": {"kind": "glass", "label": "glass"}, "strategy": args.strategy, **common})
    return jobs


def summarise(rows: list[dict]) -> dict:
    """Per-world savings and the target checks."""
    ours = {r["world"]: r for r in rows if r["strategy"] != "nearest"}
    base = {r["world"]: r for r in rows if r["strategy"] == "nearest"}
    # distance is only comparable when both runs mapped the world (a run that stopped early drove less)
    paired = [w for w in ours if w in base and min(ours[w]["coverage"], base[w]["coverage"]) >= TARGETS["coverage"]]
    not_comparable = {w: {"coverage_ours": ours[w]["coverage"], "coverage_baseline": base[w]["coverage"]}
                      for w in ours if w in base and w not in paired}
    savings = {w: 1.0 - ours[w]["distance_m"] / base[w]["distance_m"] for w in paired if base[w]["distance_m"] > 0}
    total_ours = sum(ours[w]["distance_m"] for w in paired)
    total_base = sum(base[w]["distance_m"] for w in paired)
    mapped = [r for r in rows if r["world"] != "glass"]
    summary = {
        "saving_total": (1.0 - total_ours / total_base) if total_base > 0 else math.nan,
        "saving_per_world": savings,
        "not_comparable": not_comparable,
        "saving_min": min(savings.values()) if savings else math.nan,
        "coverage_min_ours": min((ours[w]["coverage"] for w in ours if w != "glass"), default=math.nan),
        "coverage_min_all": min((r["coverage"] for r in mapped), default=math.nan),
        "coverage_margin_min_ours": min((ours[w]["coverage_margin"] for w in ours if w != "glass"), default=math.nan),
        "wall_recall_min_ours": min((ours[w]["wall_recall"] for w in ours if w != "glass"), default=math.nan),
        "collisions_ours": sum(ours[w]["collisions"] for w in ours if w != "glass"),
        "reselected_all": sum(r["reselected"] for r in rows),
        "all_done": all(r["state"] == "done" for r in rows),
    }
    if "glass" in ours:
        g = ours["glass"]
        summary["glass"] = {"state": g["state"], "blacklisted": g["blacklisted"], "reselected": g["reselected"],
                            "sim_time_s": g["sim_time_s"], "coverage": g["coverage"]}
    summary["targets_met"] = {
        "coverage": summary["coverage_min_ours"] >= TARGETS["coverage"],
        "wall_recall": summary["wall_recall_min_ours"] >= TARGETS["wall_recall"],
        "collisions": summary["collisions_ours"] == 0,
        "no_oscillation": summary["reselected_all"] == 0,
        "saving_total": summary["saving_total"] >= TARGETS["saving"],
    }
    return summary


def run(args: argparse.Namespace) -> int:
    try:
        jobs = _jobs(args)
    except ValueError as exc:
        print(f"lasernav bench explore: {exc}")
        return 2
    t0 = time.perf_counter()
    workers = max(1, min(args.workers, len(jobs)))
    print(f"== lasernav bench explore: {len(jobs)} runs on {workers} worker(s), {args.kinematics} base, loop closure "
          f"{'off' if args.no_loop_closure else 'on'} (sim + SLAM + planner + explorer cores, sim time) ==", flush=True)
    hdr = (f"{'world':13} {'strategy':8} {'state':8} {'dist m':>7} {'cover %':>7} {'+0.1m %':>7} {'walls %':>7} {'coll':>4} "
           f"{'goals':>5} {'black':>5} {'defer':>5} {'resel':>5} {'loops':>5} {'err m':>5} {'sim s':>6} {'wall s':>6}")
    print(hdr, flush=True)

    def show(r: dict) -> None:
        print(f"{r['world']:13} {r['strategy']:8} {r['state']:8} {r['distance_m']:7.1f} {100 * r['coverage']:7.2f} "
              f"{100 * r['coverage_margin']:7.2f} "
              f"{100 * r['wall_recall']:7.2f} {r['collisions']:4d} {r['goals']:5d} {r['blacklisted']:5d} "
              f"{r['deferred']:5d} {r['reselected']:5d} {r['loop_closures'] if r['loop_closure'] else '-':>5} "
              f"{r['slam_final_error_m']:5.2f} {r['sim_time_s']:6.0f} {r['wall_time_s']:6.1f}", flush=True)

    rows = []
    if workers == 1:
        for j in jobs:
            rows.append(run_one(j))
            show(rows[-1])
    else:
        ctx = multiprocessing.get_context("spawn" if platform.system() != "Linux" else "fork")
        with ctx.Pool(workers) as pool:
            for r in pool.imap(run_one, jobs, chunksize=1):  # in job order, each as soon as it is done
                rows.append(r)
                show(r)
    s = summarise(rows)
    print("\ndistance saved vs the nearest-frontier baseline (same world, same seed; worlds both mapped >= 95 %):")
    for w, v in s["saving_per_world"].items():
        print(f"  {w:13} {100 * v:6.1f} %")
    for w, c in s["not_comparable"].items():
        print(f"  {w:13}   n/a   (coverage ours {100 * c['coverage_ours']:.1f} %, baseline "
              f"{100 * c['coverage_baseline']:.1f} %)")
    print(f"  {'total':13} {100 * s['saving_total']:6.1f} %   (target >= {100 * TARGETS['saving']:.0f} %)")
    print(f"coverage min (ours) {100 * s['coverage_min_ours']:.2f} % (with 0.1 m spare clearance "
          f"{100 * s['coverage_margin_min_ours']:.2f} %), wall recall min (ours) "
          f"{100 * s['wall_recall_min_ours']:.2f} %, collisions (ours) {s['collisions_ours']}, "
          f"re-selections (all runs) {s['reselected_all']}")
    if "glass" in s:
        g = s["glass"]
        print(f"glass wall: {g['state']} after {g['sim_time_s']:.0f} s sim, {g['blacklisted']} frontier(s) "
              f"blacklisted, {g['reselected']} re-selected")
    print("targets met: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in s["targets_met"].items()))
    figures = {"bench": "explore", "quick": bool(args.quick), "kinematics": args.kinematics, "seed": args.seed,
               "loop_closure": not args.no_loop_closure, "load_avg": list(os.getloadavg()),
               "workers": workers, "cpus": os.cpu_count(), "wall_s": round(time.perf_counter() - t0, 1),
               "runs": [{k: v for k, v in r.items() if k != "message"} for r in rows], "summary": s}
    print(json.dumps(figures, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v))
    return 0
