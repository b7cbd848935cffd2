"""Costmap-planner parts of ``lasernav bench planner``: any map, corridors, floor plans, scale.

- ``map_suite``: random reachable goals (seeded) on any map_server map (or a bundled one),
  closed loop with the SLAM core (sim core + SLAM core + navigator, sim time): success,
  collisions, travelled length against the optimum with the same clearance.
- ``corridor_sweep``: corridors 1.1x..3x the robot's diameter at random angles and sub-pixel
  offsets (true map + true pose): pass rate per width, next to how many the simulator's own
  collision rule lets through at all (``scenarios.sim_passable``).
- ``floorplan_suite``: random floor plans (services/maps/floorplan.py: rooms, 0.7-0.9 m doors,
  furniture), SLAM in the loop, each goal from an empty map (the reach test of first visits).
- ``premap_suite`` (``--premap``): the same floor plans, each mapped first by the explorer + SLAM
  (services/explore/loop.py), then the goals driven one after another with the same SLAM still
  in the loop; each leg against the optimum with clearance from its true start.
- ``scale``: a 2000 x 2000 costmap (100 m x 100 m at 5 cm): build, first search, replans while
  driving along the path (with map changes), an unreachable goal.

The optimum "with the same clearance": the shortest 8-connected path through the pixels the
costmap does not mark lethal (cost weight 0), string-pulled within the lethal clearance
(an any-angle path, shorter than the grid path), on the TRUE map.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import replace

import numpy as np

from .costmap import CostmapOptions, build_costmap
from .follower import FollowerOptions
from .search import GoalSearch, PaddedGrid
from .smooth import smooth_cells

GOAL_CLEARANCE_EXTRA_M = 0.10  # random goals keep this much more than the lethal clearance [m]
GOAL_TIME_S = 240.0  # closed-loop time limit per goal [s] ...
GOAL_TIME_OPTIMUM_FACTOR = 4.0  # ... or this x the optimum's driving time at the speed limit, if longer:
#   a first visit (SLAM from an empty map) explores before it finds the way, and a long goal needs
#   more than 240 s for that (random plan 3, goal (13.68, 1.62): the optimum alone takes 112 s at
#   0.4 m/s; reached at 243.5 s after 77 m of exploring, never stuck)


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else math.nan


def true_costmap(map_image, options: CostmapOptions = CostmapOptions()):
    g = map_image.to_occupancy_grid()
    return build_costmap(g.data, g.resolution, g.origin_x, g.origin_y, options)


def optimum_with_clearance(map_image, start_xy, goal_xy, options: CostmapOptions = CostmapOptions()):
    """(pixels, length m) of the shortest path keeping the lethal clearance; (0, nan) if none."""
    cm = true_costmap(map_image, replace(options, cost_weight=0.0))
    s, g = cm.world_to_cell(*start_xy), cm.world_to_cell(*goal_xy)
    if not (cm.contains(*s) and cm.contains(*g)) or not cm.reachable(s, g):
        return 0, math.nan
    found = GoalSearch(PaddedGrid(~cm.lethal), g).path_from(s)
    if found is None:
        return 0, math.nan
    cells, _cost = found
    way = smooth_cells(cells, cm.clearance_m, options.lethal_m, max_segment_px=100000)
    x, y = cm.cell_to_world(way[:, 0], way[:, 1])
    pts = np.stack([x, y], axis=1)
    pts[0], pts[-1] = start_xy, goal_xy
    return len(cells), float(np.hypot(*np.diff(pts, axis=0).T).sum())


def random_start(map_image, seed: int, options: CostmapOptions = CostmapOptions()):
    """A start pose (x, y, theta) in the largest free region, 0.2 m more than lethal from walls."""
    cm = true_costmap(map_image, options)
    sizes = np.bincount(cm.labels.ravel())
    sizes[0] = 0
    ok = (cm.labels == int(np.argmax(sizes))) & (cm.clearance_m >= options.lethal_m + 0.2)
    cells = np.argwhere(ok)
    if len(cells) == 0:
        raise ValueError(f"map '{map_image.name}': no free space for a {options.robot_radius_m:g} m robot")
    r, c = cells[np.random.default_rng(seed).integers(len(cells))]
    x, y = cm.cell_to_world(r, c)
    return float(x), float(y), 0.0


def random_reachable_goals(map_image, start, n: int, seed: int, options: CostmapOptions = CostmapOptions(),
                           min_dist_m: float = 2.0):
    """n goals reachable from the start with the costmap's clearance (+ 0.1 m), seeded."""
    cm = true_costmap(map_image, options)
    s = cm.world_to_cell(*start[:2])
    lab = cm.labels[s]
    ok = (cm.labels == lab) & (cm.clearance_m >= options.lethal_m + GOAL_CLEARANCE_EXTRA_M) if lab > 0 else None
    cells = np.argwhere(ok) if ok is not None else np.zeros((0, 2), int)
    rng = np.random.default_rng(seed)
    out = []
    tries = 0
    while len(out) < n and len(cells) and tries < 100 * n:
        tries += 1
        r, c = cells[rng.integers(len(cells))]
        x, y = cm.cell_to_world(r, c)
        if math.hypot(x - start[0], y - start[1]) >= min_dist_m:
            out.append((float(x), float(y)))
    return out


def _summarise(runs, wall_s):
    ok = [r for r in runs if r.success]
    over = [r.overhead_pct for r in ok if math.isfinite(r.overhead_pct)]
    plan = [ms for r in runs for ms in r.plan_ms]
    return {"goals": len(runs), "reached": len(ok), "success_pct": 100.0 * len(ok) / max(1, len(runs)),
            "collisions": sum(r.collisions for r in runs),
            "mean_overhead_pct": statistics.mean(over) if over else math.nan,
            "max_overhead_pct": max(over) if over else math.nan,
            "replan_median_ms": statistics.median(plan) if plan else math.nan, "replan_p95_ms": _pct(plan, 95),
            "slam_max_error_m": max((r.slam_max_error_m for r in runs), default=0.0),
            "failures": [(r.state, r.message) for r in runs if not r.success][:5], "wall_s": wall_s}


SUITE_HEADER = (f"{'map':22} {'goals':>5} {'reached':>7} {'success %':>9} {'coll':>4} {'mean over %':>11} "
                f"{'max over %':>10} {'replan med ms':>13} {'p95 ms':>7} {'slam err m':>10} {'wall s':>7}")


def _print_row(name, o, tail=""):
    print(f"{name:22} {o['goals']:5d} {o['reached']:7d} {o['success_pct']:9.1f} {o['collisions']:4d} "
          f"{o['mean_overhead_pct']:11.2f} {o['max_overhead_pct']:10.2f} {o['replan_median_ms']:13.3f} "
          f"{o['replan_p95_ms']:7.3f} {o['slam_max_error_m']:10.3f} {o['wall_s']:7.1f}{tail}")
    for state, msg in o["failures"]:
        print(f"    failed: {state}: {msg}")


def map_suite(maps: dict, n_goals: int, seed: int, use_slam: bool, kinematics: str) -> dict:
    """maps: name -> (MapImage, start or None). Closed loop per goal; figures per map."""
    from .bench import closed_loop

    print(f"\n== Costmap planner on maps: {n_goals} random reachable goals each, closed loop "
          f"({'sim + SLAM + planner cores' if use_slam else 'true map + true pose'}, {kinematics}; "
          f"per goal {GOAL_TIME_S:g} s or {GOAL_TIME_OPTIMUM_FACTOR:g}x the optimum's driving time) ==")
    print(SUITE_HEADER)
    out = {}
    for name, (img, start) in maps.items():
        start = start or random_start(img, seed)
        t0 = time.perf_counter()
        runs = [closed_loop(name, goal=g, start=start, use_slam=use_slam, kinematics=kinematics, map_image=img,
                            seed=seed + i, planner="costmap", max_time_s=GOAL_TIME_S,
                            time_per_optimum_m=GOAL_TIME_OPTIMUM_FACTOR / FollowerOptions().max_speed_mps)
                for i, g in enumerate(random_reachable_goals(img, start, n_goals, seed))]
        out[name] = _summarise(runs, time.perf_counter() - t0)
        out[name]["start"] = list(start)
        _print_row(name, out[name])
    return out


def floorplan_suite(n_plans: int, n_goals: int, seed: int, use_slam: bool, kinematics: str) -> dict:
    from services.maps.floorplan import random_floor_plan

    maps = {}
    for k in range(n_plans):
        plan = random_floor_plan(seed + k)
        maps[f"floorplan {seed + k}"] = (plan.map, plan.start)
    return map_suite(maps, n_goals, seed, use_slam, kinematics)


PREMAP_EXPLORE_TIME_S = 1500.0  # sim-time limit of the mapping run (as ``lasernav bench explore``)


def drive_legs(live, map_image, n_goals: int, seed: int, start, options: CostmapOptions = CostmapOptions(),
               min_goal_time_s: float = GOAL_TIME_S, log=None) -> list:
    """Drive ``n_goals`` random reachable goals one after another from where the robot is, with the
    running cores of ``live`` (loop.SimSlamNav: SLAM's pose and map drive the navigator).

    Leg k's goal is a random reachable goal (seed + k, >= 2 m away, 0.1 m more than the lethal
    clearance) from the previous goal (the first from the robot's true position, or ``start`` if
    that lies within the lethal clearance); each leg's driven length (true trajectory) is compared
    with the optimum with clearance on the TRUE map from the leg's TRUE start. Time limit per leg:
    ``min_goal_time_s`` or GOAL_TIME_OPTIMUM_FACTOR x the optimum's driving time, if longer.
    Returns one bench.RunResult per leg; ``log(text)``, if given, gets a line per leg."""
    from .bench import RunResult

    world, nav = live.world, live.nav
    cm = true_costmap(map_image, options)
    here = world.pose[:2]
    cell = cm.world_to_cell(*here)
    ref = here if cm.contains(*cell) and cm.labels[cell] > 0 else start[:2]
    per_m = GOAL_TIME_OPTIMUM_FACTOR / FollowerOptions().max_speed_mps
    legs = []
    for k in range(n_goals):
        found = random_reachable_goals(map_image, ref, 1, seed + k, options)
        if not found:
            break
        goal = found[0]
        x0, y0, _ = world.pose
        _cells, opt_m = optimum_with_clearance(map_image, (x0, y0), goal, options)
        limit = max(min_goal_time_s, per_m * opt_m) if math.isfinite(opt_m) else min_goal_time_s
        t0, d0, c0, n0 = live.t, live.travelled, world.collisions, len(nav.plan_times_ms)
        err0, live.slam_max_error_m = live.slam_max_error_m, 0.0
        nav.set_goal(goal[0], goal[1], live.t)
        while live.t - t0 < limit:
            live.sense()
            live.step()
            if nav.state != "navigating":
                break
        x, y, _ = world.pose
        legs.append(RunResult(map_name=f"leg {k}", heuristic="costmap", state=nav.state, message=nav.message,
                              sim_time_s=live.t - t0, collisions=world.collisions - c0,
                              length_m=live.travelled - d0, cells_traversed=0, optimal_cells=_cells,
                              optimal_m=opt_m, plan_ms=list(nav.plan_times_ms[n0:]),
                              final_error_m=math.hypot(x - goal[0], y - goal[1]),
                              slam_max_error_m=live.slam_max_error_m, start_xy=(x0, y0), goal_xy=goal))
        live.slam_max_error_m = max(err0, live.slam_max_error_m)
        if log is not None:
            g = legs[-1]
            log(f"    leg {k}: ({x0:.2f}, {y0:.2f}) -> ({goal[0]:.2f}, {goal[1]:.2f}) {g.state}, {g.length_m:.2f} m "
                f"driven / {g.optimal_m:.2f} m optimum ({g.overhead_pct:+.1f} %), {g.collisions} collisions, "
                f"{g.sim_time_s:.0f} s, SLAM error max {g.slam_max_error_m:.3f} m")
        if nav.state == "navigating":
            nav.cancel(live.t)
        ref = goal
    return legs


PREMAP_HEADER = SUITE_HEADER + f" {'map cover %':>11} {'map coll':>8} {'map sim s':>9}"


def premap_one(name: str, map_image, start, n_goals: int, seed: int, kinematics: str,
               explore_time_s: float = PREMAP_EXPLORE_TIME_S, min_goal_time_s: float = GOAL_TIME_S,
               log=None) -> dict:
    """Map the building first (services/explore/loop.py: sim + SLAM + explorer + navigator cores),
    then, with the same SLAM still running, drive random reachable goals one after another."""
    from services.explore.loop import explore_closed_loop

    t0 = time.perf_counter()

    def then(live):
        if log is not None:
            log(f"    {name}: mapped after {live.t:.0f} s sim, {live.travelled:.1f} m driven, "
                f"{live.world.collisions} collisions, {time.perf_counter() - t0:.0f} s wall")
        return drive_legs(live, map_image, n_goals, seed, start, min_goal_time_s=min_goal_time_s, log=log)

    r = explore_closed_loop(map_image, start, kinematics=kinematics, seed=seed, max_time_s=explore_time_s,
                            then=then)
    legs = r.then_result
    o = _summarise(legs, time.perf_counter() - t0)
    o.update(start=list(start), mapping={"state": r.state, "coverage": r.coverage, "collisions": r.collisions,
                                         "distance_m": r.distance_m, "sim_time_s": r.sim_time_s,
                                         "slam_max_error_m": r.slam_max_error_m},
             legs=[{"start": list(g.start_xy), "goal": list(g.goal_xy), "state": g.state, "length_m": g.length_m, "optimal_m": g.optimal_m,
                    "overhead_pct": g.overhead_pct, "collisions": g.collisions, "sim_time_s": g.sim_time_s,
                    "final_error_m": g.final_error_m, "slam_max_error_m": g.slam_max_error_m} for g in legs])
    return o


def premap_suite(n_plans: int, n_goals: int, seed: int, kinematics: str, size_m=(20.0, 15.0)) -> dict:
    """Random floor plans, each mapped first by SLAM + the explorer, then navigated with SLAM in the
    loop (its pose and its map drive the planner): legs reached, collisions, overhead, SLAM error."""
    from services.maps.floorplan import random_floor_plan

    print(f"\n== Floor plans mapped first (explorer + SLAM), then {n_goals} random reachable goals driven one "
          f"after another, SLAM still in the loop ({kinematics}; per leg {GOAL_TIME_S:g} s or "
          f"{GOAL_TIME_OPTIMUM_FACTOR:g}x the optimum's driving time; over % against the optimum with clearance "
          f"on the true map from the leg's true start) ==")
    print(PREMAP_HEADER)
    out = {}
    for k in range(n_plans):
        plan = random_floor_plan(seed + k, width_m=size_m[0], height_m=size_m[1])
        name = f"floorplan {seed + k}" + ("" if tuple(size_m) == (20.0, 15.0) else f" {size_m[0]:g}x{size_m[1]:g}")
        o = premap_one(name, plan.map, plan.start, n_goals, seed, kinematics, log=lambda m: print(m, flush=True))
        out[name] = o
        m = o["mapping"]
        _print_row(name + " premap", o, tail=f" {100 * m['coverage']:11.2f} {m['collisions']:8d} "
                                              f"{m['sim_time_s']:9.0f}")
        print(json.dumps({"premap": name, "kinematics": kinematics, "seed": seed, **o},
                         default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v))
    return out


def corridor_sweep(factors, per_width: int, seed: int, kinematics: str, resolution_m: float) -> dict:
    """Pass rate per corridor width (factor x robot diameter); true map + true pose."""
    from .bench import closed_loop
    from .scenarios import random_corridors, sim_passable

    diameter = 2 * CostmapOptions().robot_radius_m
    print(f"\n== Corridor sweep: {per_width} corridors per width, random angles and sub-pixel offsets, "
          f"{resolution_m * 100:g} cm/px, true map + true pose, {kinematics} ==")
    print(f"{'width x diam':>12} {'width m':>8} {'passed':>7} {'pass %':>7} {'sim-passable':>12} {'coll':>5} "
          f"{'mean over %':>11} {'wall s':>7}")
    out = {}
    for i, f in enumerate(factors):
        t0 = time.perf_counter()
        scen = random_corridors(diameter, f, per_width, seed + i, resolution_m=resolution_m)
        runs = [closed_loop("corridor", goal=sc.goal, start=sc.start, use_slam=False, kinematics=kinematics,
                            map_image=sc.map, seed=seed, planner="costmap", max_time_s=60.0) for sc in scen]
        passable = sum(sim_passable(sc, diameter / 2) for sc in scen)
        ok = [r for r in runs if r.success]
        over = [r.overhead_pct for r in ok if math.isfinite(r.overhead_pct)]
        row = {"factor": f, "width_m": f * diameter, "corridors": len(runs), "passed": len(ok),
               "pass_pct": 100.0 * len(ok) / len(runs), "sim_passable": passable,
               "collisions": sum(r.collisions for r in runs),
               "mean_overhead_pct": statistics.mean(over) if over else math.nan, "wall_s": time.perf_counter() - t0}
        out[f"{f:g}"] = row
        print(f"{f:12.2f} {row['width_m']:8.3f} {len(ok):7d} {row['pass_pct']:7.1f} {passable:12d} "
              f"{row['collisions']:5d} {row['mean_overhead_pct']:11.2f} {row['wall_s']:7.1f}")
    return out


# --------------------------------------------------------------------------------- scale


def big_building(size_px: int = 2000, resolution_m: float = 0.05, seed: int = 0):
    """A size_px x size_px floor plan (rooms and doors, no furniture) as an occupancy grid + its start."""
    from services.maps.floorplan import random_floor_plan

    side = size_px * resolution_m
    plan = random_floor_plan(seed, width_m=side, height_m=side, resolution_m=resolution_m, furniture=False,
                             max_room_m=9.0)
    return plan


def scale(size_px: int = 2000, seed: int = 0, steps: int = 120, map_every: int = 4) -> dict:
    """Costmap planner on a size_px^2 building: build, first plan, replans while driving, unreachable.

    Two drives: obstacles that APPEAR (points accumulate, as walls do in a growing map: pixels
    only get dearer, the search is repaired) and obstacles that MOVE (the previous points are
    gone: cheaper pixels, the search starts afresh)."""
    out = {}
    for mode in ("appear", "move"):
        out[mode] = _scale_drive(size_px, seed, steps, map_every, mode)
    return out


def _scale_drive(size_px: int, seed: int, steps: int, map_every: int, mode: str) -> dict:
    from .costmap_planner import CostmapPlanner, CostmapPlannerOptions, NoPath

    print(f"\n== Scale: {size_px} x {size_px} costmap ({size_px * 0.05:g} m x {size_px * 0.05:g} m at 5 cm), "
          f"obstacles that {mode} ==")
    t0 = time.perf_counter()
    plan = big_building(size_px, seed=seed)
    gen_s = time.perf_counter() - t0
    grid = plan.map.to_occupancy_grid()
    opts = CostmapPlannerOptions(map_margin_m=0.0)
    cp = CostmapPlanner(opts)
    cp.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y)
    start = plan.start[:2]
    goals = random_reachable_goals(plan.map, plan.start, 1, seed, min_dist_m=0.6 * size_px * 0.05)
    goal = goals[0]
    cp.ensure_costmap(start, goal)
    build_ms = cp.build_ms
    t0 = time.perf_counter()
    first = cp.plan(start, goal)
    first_ms = (time.perf_counter() - t0) * 1e3
    # drive along the path (ideal tracking, 0.4 m/s at 7 Hz poses = 5.7 cm per replan); every
    # ``map_every`` poses the map changes: obstacle points 1.5 m to the side of the robot
    pts = first.points
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    replan_ms, rebuild_ms, pose_only_ms, with_map_ms = [], [], [], []
    rng = np.random.default_rng(seed)
    s = 0.0
    blobs = []
    for k in range(steps):
        s = min(cum[-1], s + 0.4 / 7.0)
        x = float(np.interp(s, cum, pts[:, 0]))
        y = float(np.interp(s, cum, pts[:, 1]))
        t1 = time.perf_counter()
        changed = k % map_every == map_every - 1
        if changed:
            ang = rng.uniform(0, 2 * math.pi)
            blob = np.array([x + 1.5 * math.cos(ang), y + 1.5 * math.sin(ang)]) + rng.normal(0, 0.05, (8, 2))
            blobs = [*blobs, blob] if mode == "appear" else [blob]
            cp.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, np.concatenate(blobs))
        try:
            p = cp.plan((x, y), goal)
        except NoPath:
            continue
        total = (time.perf_counter() - t1) * 1e3
        replan_ms.append(p.plan_ms)
        if changed:
            rebuild_ms.append(cp.build_ms)
            with_map_ms.append(total)
        else:
            pose_only_ms.append(total)
    all_ms = pose_only_ms + with_map_ms
    # an unreachable goal: a sealed box in the middle of a room
    sealed = grid.data.copy()
    gx, gy = goal
    r, c = int((gy - grid.origin_y) / grid.resolution), int((gx - grid.origin_x) / grid.resolution)
    sealed[r - 20:r + 21, c - 20:c + 21] = 100
    sealed[r - 17:r + 18, c - 17:c + 18] = 0
    cp.set_map(sealed, grid.resolution, grid.origin_x, grid.origin_y)
    t1, c1 = time.perf_counter(), time.thread_time()
    try:
        cp.plan(start, goal)
        unreachable_msg = "planned (unexpected)"
    except NoPath as exc:
        unreachable_msg = str(exc)
    unreachable_ms = (time.perf_counter() - t1) * 1e3
    # the thread's CPU time beside the wall time: on a shared machine the wall time is mostly
    # waiting for a core (at load 19: 49 ms wall for 5.4 ms of CPU)
    unreachable_cpu_ms = (time.thread_time() - c1) * 1e3
    t1 = time.perf_counter()
    try:
        cp.plan(start, goal)
    except NoPath:
        pass
    unreachable_cached_ms = (time.perf_counter() - t1) * 1e3
    out = {"mode": mode, "repaired": cp.repaired, "kept": cp.kept, "size_px": size_px, "generate_s": gen_s, "path_m": float(first.length_m), "build_ms": build_ms,
           "first_plan_ms": first_ms, "first_expanded": int(first.expanded), "steps": len(all_ms),
           "replan_search_median_ms": statistics.median(replan_ms) if replan_ms else math.nan,
           "replan_total_median_ms": statistics.median(all_ms) if all_ms else math.nan,
           "replan_total_p90_ms": _pct(all_ms, 90), "replan_total_max_ms": max(all_ms) if all_ms else math.nan,
           "pose_only_median_ms": statistics.median(pose_only_ms) if pose_only_ms else math.nan,
           "with_map_change_median_ms": statistics.median(with_map_ms) if with_map_ms else math.nan,
           "rebuild_median_ms": statistics.median(rebuild_ms) if rebuild_ms else math.nan,
           "unreachable_ms": unreachable_ms, "unreachable_cpu_ms": unreachable_cpu_ms,
           "unreachable_after_build_ms": unreachable_cached_ms,
           "unreachable_message": unreachable_msg}
    print(f"building generated in {gen_s:.1f} s; path {first.length_m:.1f} m; costmap build {build_ms:.1f} ms; "
          f"first plan {first_ms:.1f} ms ({first.expanded} nodes)")
    print(f"searches repaired {cp.repaired}, kept {cp.kept}, full costmap builds {cp.full_builds}")
    print(f"replans while driving ({len(all_ms)}: map change every {map_every} poses): median {out['replan_total_median_ms']:.3f} ms, "
          f"p90 {out['replan_total_p90_ms']:.1f} ms, max {out['replan_total_max_ms']:.1f} ms; pose only median "
          f"{out['pose_only_median_ms']:.3f} ms; with a map change median {out['with_map_change_median_ms']:.1f} ms "
          f"(costmap rebuild {out['rebuild_median_ms']:.1f} ms)")
    print(f"unreachable goal: {unreachable_ms:.1f} ms ({unreachable_cpu_ms:.1f} ms CPU) including the costmap update, "
          f"{unreachable_cached_ms:.2f} ms "
          f"on the built costmap ({unreachable_msg})")
    return out
