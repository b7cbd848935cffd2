"""``lasernav bench localize``: global relocalization, localize-mode tracking, restart from an autosave.

    lasernav bench localize                   # 3 bundled maps + a SLAM-saved map, 50 poses each, 50 m tours
    lasernav bench localize --still           # relocalization with the robot standing still
    lasernav bench localize --quick           # CI: 10 poses per map, 15 m tours
    lasernav bench localize --sections reloc --maps maze --poses 20

Sections (each on the simulator's World and A1M8 scan model, seeded):

- ``reloc``: ``--poses`` random poses per map (>= 0.3 m clearance, any heading); the Localizer
  (``--localize`` mode, no pose given) gets scan after scan until it accepts a fix or ``--budget-s``
  of CPU time (all of the Localizer's, the search and the hypothesis tracking; the simulator's
  own ray casting of the scans is not counted: it is not the robot's) is spent. The robot
  drives meanwhile (``--still``: it stands): what an operator does with a lost robot, as a
  reactive rule on the scan alone (``wander``: 0.3 m/s straight while the way is clear, else turn
  on the spot at 30 deg/s), and it does not wait for the localizer - the sim advances by the CPU
  time each scan took (at least one scan period, 1/7 s; the scans meanwhile are missed), so a
  long search costs distance, not free scans. Found = a fix within 0.1 m / 3 deg of the truth and
  within the budget; wrong = an accepted fix farther than that (target 0). The table gives the
  sim time and distance driven until the fixes. Maps: the bundled maps (map_server images) and
  a map made by SLAM itself on a generic-map tour (saved with slam/save's files and loaded back,
  as ``lasernav slam --localize maps/mine.yaml`` would).
- ``track``: localize mode along a ``--tour-m`` tour (bench slam's scripted drive), started from
  a global fix; per-scan pose error and thread CPU time of ``Localizer.update``.
- ``restart``: mapping along the tour with an autosave every 10 s and the pose file every 0.5 s
  of sim time (real files, ``AutosaveStore``), the SLAM "killed" mid-tour ~7 s after an autosave
  (its memory dropped, no final save), 1 s of scans missed, then a new Slam resumes from the files
  on disk; error of the 3rd scan after the restart vs the error just before the kill, and vs the
  same SLAM never killed (the map's own error where the robot is then is not the restart's). (The real SIGKILL of a process is the integration
  test ``tests/integration/test_slam_persistence.py``.)

Prints a table per section, then ONE JSON line with every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time

import numpy as np

SECTIONS = ("reloc", "track", "restart")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="CI mode: 10 poses per map, 15 m tours")
    parser.add_argument("--maps", default="generic,maze,complex,slam-generic",
                        help="comma-separated: bundled maps and/or slam-generic (a map SLAM made of generic)")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated of {', '.join(SECTIONS)}")
    parser.add_argument("--poses", type=int, default=None, help="random poses per map (default 50; quick 10)")
    parser.add_argument("--budget-s", type=float, default=5.0, help="CPU budget per relocalization [s]")
    parser.add_argument("--tour-m", type=float, default=None, help="tour length [m] (default 50; quick 15)")
    parser.add_argument("--seed", type=int, default=0, help="random poses and scan noise seed")
    parser.add_argument("--autosave-s", type=float, default=3.0, help="restart: autosave period [s] (slam default)")
    parser.add_argument("--still", action="store_true",
                        help="reloc: the robot stands still (default: it wanders slowly, 0.3 m/s, turning on the spot "
                             "before obstacles, until the fix, so look-alike places can be told apart)")


# --- maps -------------------------------------------------------------------------------------
def _truth_map(name: str):
    from services.maps.map_io import bundled_map_path, load_map

    return load_map(bundled_map_path("generic" if name == "slam-generic" else name))


def _slam_made_map(tour_m: float, seed: int, folder: str) -> tuple[str, dict]:
    """Map the generic tour with SLAM, save it as slam/save would (pgm + yaml + slam); its yaml path."""
    from services.maps.map_io import bundled_map_info
    from services.slam.bench import drive_tour
    from services.slam.options import SlamOptions
    from services.slam.persistence import save_map_files
    from services.slam.slam import Slam

    scans, truths, _m, _c = drive_tour("generic", tour_m, seed=seed)
    start = bundled_map_info("generic")["start"]
    slam = Slam(SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2]))
    for a, r, stamp in scans:
        slam.update(a, r, stamp)
    saved = save_map_files(folder, "slam-generic", slam.occupancy_grid(0.0), slam.export_state())
    err = [math.hypot(x - tx, y - ty) for (_s, x, y, _t), (tx, ty, _tt) in zip(slam.trajectory, truths)]
    return saved.yaml, {"scans": len(scans), "slam_max_err_m": round(max(err), 4)}


def _localizer(map_path: str, hint=None):
    from services.slam.localizer import Localizer
    from services.slam.options import SlamOptions
    from services.slam.persistence import load_map_state, merged_options
    from services.slam.slam import Slam

    options = SlamOptions(grow=False)
    state, _what = load_map_state(map_path, os.path.dirname(map_path), options)
    slam = Slam(merged_options(options, state.get("options", {})))
    slam.import_state(state)
    slam.grid.grow = False
    return Localizer(slam, "localizing", need_fix=True, hint=hint)


def _random_poses(truth_map, loc, n: int, rng) -> list[tuple[float, float, float]]:
    """Free poses (>= 0.3 m clearance on the true map) inside the localizer's known, free area."""
    from services.sim.world import World

    world = World(truth_map, _any_free(truth_map))
    g = loc.slam.grid
    out = []
    while len(out) < n:
        x = rng.uniform(truth_map.origin_x, truth_map.origin_x + truth_map.width_m)
        y = rng.uniform(truth_map.origin_y, truth_map.origin_y + truth_map.height_m)
        if world.clearance_m(x, y) < 0.3:
            continue
        r, c = (int(math.floor(v)) for v in g.world_to_cell(x, y))
        if not (0 <= r < g.height and 0 <= c < g.width) or not g.known[r, c] or g.value[r, c] > 0:
            continue
        out.append((x, y, rng.uniform(-math.pi, math.pi)))
    return out


def _any_free(m) -> tuple[float, float, float]:
    rows, cols = np.nonzero(m.free if hasattr(m, "free") else ~m.occupied)
    k = len(rows) // 2
    x, y = m.pixel_to_world(rows[k] + 0.5, cols[k] + 0.5)
    return float(x), float(y), 0.0


SCAN_PERIOD_S = 1.0 / 7.0      # A1M8 default: 7 revolutions per second


def wander(angles_rad: np.ndarray, ranges_m: np.ndarray, speed_m_s: float = 0.3,
           turn_rad_s: float = math.radians(30.0)) -> tuple[float, float, float]:
    """What an operator does with a lost robot, as a reactive rule on the scan alone (no map, no
    pose): drive straight at ``speed_m_s`` while the way ahead is clear, else turn on the spot
    towards the more open side. (vx, vy, wz) command."""
    a = np.asarray(angles_rad, np.float64)
    r = np.where(np.isfinite(ranges_m) & (np.asarray(ranges_m) > 0), ranges_m, 8.0)
    d = np.remainder(a + math.pi, 2 * math.pi) - math.pi
    ahead = np.abs(d) < math.radians(35.0)
    if not ahead.any() or float(r[ahead].min()) > 0.8:
        return speed_m_s, 0.0, 0.0
    left = r[(d > 0) & (d < math.pi / 2)]
    right = r[(d < 0) & (d > -math.pi / 2)]
    side = 1.0 if (left.mean() if len(left) else 0.0) >= (right.mean() if len(right) else 0.0) else -1.0
    return 0.0, 0.0, side * turn_rad_s


# --- sections -----------------------------------------------------------------------------------
def reloc_section(name: str, map_path: str, poses: int, budget_s: float, seed: int, still: bool = False) -> dict:
    from services.sim.world import World
    from services.slam.slam import SlamInputError

    truth_map = _truth_map(name)
    rng = np.random.default_rng(seed)
    probe = _localizer(map_path)
    targets = _random_poses(truth_map, probe, poses, rng)
    world = World(truth_map, targets[0], seed=seed)
    found, wrong, cpu_found, scans_found, cpus, reasons = 0, 0, [], [], [], {}
    sim_found: list[float] = []
    driven_found: list[float] = []
    wrong_details: list[dict] = []
    for pose in targets:
        loc = _localizer(map_path)
        world.set_pose(*pose)
        spent = 0.0          # the Localizer's CPU (the simulator's own is not the robot's) [s]
        n = 0
        fix = None
        stamp = 0.0
        driven = 0.0
        a, r, _q = world.scan()
        while spent < budget_s:
            n += 1
            u0 = time.process_time()
            try:
                p = loc.update(a, r, stamp)
            except SlamInputError:
                p = None
            took = time.process_time() - u0
            spent += took
            if p is not None and p.status == "matched":
                fix = p
                break
            # the robot does not wait for the localizer: it moves on during the CPU time the scan
            # took (at least one scan period; the scans meanwhile are missed)
            periods = 1 if still else max(1, math.ceil(took / SCAN_PERIOD_S))
            for _ in range(periods):
                if not still:
                    before = world.pose
                    world.command(*wander(a, r))
                    world.step(SCAN_PERIOD_S)
                    driven += math.hypot(world.pose[0] - before[0], world.pose[1] - before[1])
                    a, r, _q = world.scan()      # the wander rule reacts to every scan
                stamp += SCAN_PERIOD_S
            if still:
                a, r, _q = world.scan()
        truth = world.pose
        cpu = spent
        cpus.append(cpu)
        if fix is not None and cpu > budget_s:           # the scan that gave it ended past the budget
            reasons["over budget"] = reasons.get("over budget", 0) + 1
            continue
        if fix is None:
            why = loc.message.split(" (")[1].split(":")[0] if " (" in loc.message else loc.message
            reasons[why] = reasons.get(why, 0) + 1
            continue
        pose = truth                      # where the robot is when the fix comes
        e = math.hypot(fix.x - pose[0], fix.y - pose[1])
        dth = abs(math.remainder(fix.theta - pose[2], 2 * math.pi))
        if e <= 0.1 and dth <= math.radians(3.0):
            found += 1
            cpu_found.append(cpu)
            scans_found.append(n)
            sim_found.append(stamp)
            driven_found.append(driven)
        else:
            wrong += 1
            f = loc.last_fix
            wrong_details.append({"truth": [round(v, 2) for v in pose], "fix": [round(fix.x, 2), round(fix.y, 2),
                                  round(fix.theta, 3)], "err_m": round(e, 3), "agreement": round(f.agreement, 3),
                                  "next": round(f.next_agreement, 3), "candidates": f.candidates,
                                  "see_through": round(f.see_through, 3), "counted": round(f.counted_share, 3),
                                  "tracked_scans": f.tracked})
    return {"map": name, "poses": poses, "found": found, "found_pct": round(100.0 * found / max(poses, 1), 1),
            "wrong": wrong, "cpu_median_s": round(float(np.median(cpu_found)), 3) if cpu_found else None,
            "cpu_max_s": round(float(np.max(cpu_found)), 3) if cpu_found else None,
            "scans_median": float(np.median(scans_found)) if scans_found else None,
            "sim_s_median": round(float(np.median(sim_found)), 1) if sim_found else None,
            "sim_s_max": round(float(np.max(sim_found)), 1) if sim_found else None,
            "driven_m_median": round(float(np.median(driven_found)), 2) if driven_found else None,
            "driven_m_max": round(float(np.max(driven_found)), 2) if driven_found else None,
            "not_found_reasons": reasons, "wrong_fixes": wrong_details}


def track_section(name: str, map_path: str, tour_m: float, seed: int) -> dict:
    from services.maps.map_io import bundled_map_info
    from services.slam.bench import drive_tour

    scans, truths, _m, _c = drive_tour("generic" if name == "slam-generic" else name, tour_m, seed=seed + 1)
    loc = _localizer(map_path, hint=tuple(bundled_map_info("generic" if name == "slam-generic" else name)["start"]))
    errs, cpus, lost = [], [], 0
    first = None
    for k, ((a, r, stamp), t) in enumerate(zip(scans, truths)):
        c0 = time.thread_time()
        p = loc.update(a, r, stamp)
        cpu = (time.thread_time() - c0) * 1e3
        if p.status != "matched":
            lost += 1
            continue
        if first is None:
            first = k
            continue                   # the fix itself is the reloc section's business
        errs.append(math.hypot(p.x - t[0], p.y - t[1]))
        cpus.append(cpu)
    e = np.array(errs)
    length = float(np.hypot(*np.diff(truths[:, :2], axis=0).T).sum())
    return {"map": name, "scans": len(scans), "length_m": round(length, 1), "median_err_m": round(float(np.median(e)), 4),
            "p95_err_m": round(float(np.percentile(e, 95)), 4), "max_err_m": round(float(e.max()), 4),
            "cpu_median_ms": round(float(np.median(cpus)), 2), "cpu_p99_ms": round(float(np.percentile(cpus, 99)), 2),
            "not_matched": lost}


def restart_section(name: str, tour_m: float, seed: int, folder: str, autosave_s: float = 10.0) -> dict:
    from services.maps.map_io import bundled_map_info
    from services.slam.bench import drive_tour
    from services.slam.localizer import Localizer
    from services.slam.options import SlamOptions
    from services.slam.persistence import AutosaveStore, merged_options
    from services.slam.slam import Slam

    scans, truths, _m, _c = drive_tour(name, tour_m, seed=seed + 2)
    start = bundled_map_info(name)["start"]
    options = SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2])
    store = AutosaveStore(os.path.join(folder, f"state-{name}"))
    slam = Slam(options)
    kill = len(scans) // 2 + int(0.7 * autosave_s * 7)   # mid-tour, 70 % of a period after an autosave
    last_save = -1e9
    last_pose, last_pose_t = None, -1e9
    for a, r, stamp in scans[:kill]:
        p = slam.update(a, r, stamp)
        if stamp - last_save >= autosave_s:
            store.save(slam.export_state())
            last_save = stamp
        if stamp - last_pose_t >= 0.5:
            store.save_pose(slam.pose, stamp)
            last_pose_t = stamp
    lp = store.load_pose()
    last_pose = (lp["x"], lp["y"], lp["theta"])
    before = math.hypot(p.x - truths[kill - 1][0], p.y - truths[kill - 1][1])
    age = scans[kill - 1][2] - last_save
    del slam                                       # killed: no final save
    skip = 7                                       # ~1 s of scans while it restarts
    state, path, problems = store.load()
    c0 = time.process_time()
    slam = Slam(merged_options(options, state["options"]))
    slam.import_state(state)
    # as session.start: the pose file (every 0.5 s) holds the pose of <= 0.5 s before the kill
    reach = min(10.0, 1.0 + 0.5 * (0.5 + skip / 7.0))
    loc = Localizer(slam, "mapping", need_fix=True, hint=last_pose, hint_scans=5, hint_window_m=reach)
    errs, statuses, resumed = [], [], []
    for (a, r, stamp), t in zip(scans[kill + skip:kill + skip + 30], truths[kill + skip:kill + skip + 30]):
        p = loc.update(a, r, stamp)
        statuses.append(p.status)
        resumed.append((p.x, p.y))
        errs.append(math.hypot(p.x - t[0], p.y - t[1]))
        if statuses.count("matched") >= 3 and len(errs) >= 3:
            break
    cpu = time.process_time() - c0
    # reference: the same SLAM never killed (its map's own error is not the restart's fault)
    ref = Slam(options)
    ref_poses = [ref.update(a, r, stamp) for a, r, stamp in scans[:kill + skip + 3]]
    ref3 = ref_poses[kill + skip + 2]
    ref_err = math.hypot(ref3.x - truths[kill + skip + 2][0], ref3.y - truths[kill + skip + 2][1])
    vs_ref = math.hypot(resumed[2][0] - ref3.x, resumed[2][1] - ref3.y) if len(resumed) >= 3 else None
    matched = [e for e, st in zip(errs, statuses) if st == "matched"]
    third = errs[2] if len(errs) >= 3 and statuses[2] == "matched" else None
    return {"map": name, "kill_at_scan": kill, "autosave_age_s": round(age, 2), "err_before_kill_m": round(before, 4),
            "err_3rd_scan_after_m": round(third, 4) if third is not None else None,
            "err_3rd_matched_m": round(matched[2], 4) if len(matched) >= 3 else None,
            "scans_to_fix": statuses.index("matched") + 1 if "matched" in statuses else None,
            "first_statuses": statuses[:4], "restart_cpu_s": round(cpu, 3),
            "uninterrupted_err_3rd_m": round(ref_err, 4),
            "resumed_vs_uninterrupted_m": round(vs_ref, 4) if vs_ref is not None and statuses[2] == "matched" else None,
            "delta_m": round(abs(third - before), 4) if third is not None else None}


# --- main -------------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    import sys

    import cv2

    from services.maps.map_io import BUNDLED_MAPS
    from services.slam import branch_bound

    cv2.setNumThreads(1)
    maps = [m.strip() for m in args.maps.split(",") if m.strip()]
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [m for m in maps if m not in BUNDLED_MAPS + ("slam-generic",)] + [s for s in sections if s not in SECTIONS]
    if bad:
        print(f"bench localize: unknown map or section {bad} (maps: {', '.join(BUNDLED_MAPS)}, slam-generic; "
              f"sections: {', '.join(SECTIONS)})", file=sys.stderr)
        return 2
    poses = args.poses if args.poses is not None else (10 if args.quick else 50)
    tour_m = args.tour_m if args.tour_m is not None else (15.0 if args.quick else 50.0)
    if poses < 1 or not (tour_m > 0) or not (args.budget_s > 0):
        print("bench localize: --poses, --tour-m and --budget-s must be > 0", file=sys.stderr)
        return 2
    branch_bound.warm_up()
    from services.slam.refine import warm_up

    warm_up()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
               f"{platform.python_version()}, load average {load:.1f} at start")
    print(f"lasernav bench localize: {machine}; {poses} poses per map, budget {args.budget_s:g} s CPU, "
          f"tours {tour_m:g} m")
    out: dict = {"bench": "localize", "machine": machine, "poses": poses, "budget_s": args.budget_s,
                 "tour_m": tour_m, "reloc_robot": "still" if args.still else "driving"}
    with tempfile.TemporaryDirectory(prefix="lasernav-bench-loc-") as folder:
        paths = {}
        for m in maps:
            if m == "slam-generic":
                t0 = time.perf_counter()
                paths[m], info = _slam_made_map(50.0, args.seed, folder)     # a whole tour: a complete map
                out["slam_map"] = info
                print(f"slam-generic: SLAM mapped the generic tour ({info['scans']} scans, max error "
                      f"{info['slam_max_err_m']} m) in {time.perf_counter() - t0:.1f} s; saved and loaded back")
            else:
                from services.maps.map_io import bundled_map_path

                paths[m] = bundled_map_path(m)
        if "reloc" in sections:
            how = "robot still" if args.still else ("robot wandering at 0.3 m/s (scan-only obstacle rule), the sim "
                                                    "advancing by the CPU time each scan took")
            print(f"\nglobal relocalization ({poses} random poses, {how}, scan after scan until a fix or "
                  f"{args.budget_s:g} s CPU)")
            print(f"{'map':<13} {'found':>6} {'%':>6} {'wrong':>5} {'cpu med s':>9} {'cpu max s':>9} {'scans':>5} "
                  f"{'sim med/max s':>13} {'driven med/max m':>16}  not found")
            rows = []
            for m in maps:
                res = reloc_section(m, paths[m], poses, args.budget_s, args.seed, args.still)
                rows.append(res)
                print(f"{m:<13} {res['found']:>6} {res['found_pct']:>6.1f} {res['wrong']:>5} "
                      f"{res['cpu_median_s'] if res['cpu_median_s'] is not None else '-':>9} "
                      f"{res['cpu_max_s'] if res['cpu_max_s'] is not None else '-':>9} "
                      f"{res['scans_median'] if res['scans_median'] is not None else '-':>5} "
                      f"{str(res['sim_s_median']) + '/' + str(res['sim_s_max']):>13} "
                      f"{str(res['driven_m_median']) + '/' + str(res['driven_m_max']):>16}  "
                      f"{res['not_found_reasons'] or ''}", flush=True)
                for w in res["wrong_fixes"]:
                    print(f"{'':<13} wrong fix: {w}")
            out["reloc"] = rows
        if "track" in sections:
            print(f"\nlocalize mode along a {tour_m:g} m tour (thread CPU per scan)")
            print(f"{'map':<13} {'scans':>5} {'med err m':>9} {'p95 m':>7} {'max m':>7} {'cpu med ms':>10} "
                  f"{'cpu p99 ms':>10} {'unmatched':>9}")
            rows = []
            for m in maps:
                res = track_section(m, paths[m], tour_m, args.seed)
                rows.append(res)
                print(f"{m:<13} {res['scans']:>5} {res['median_err_m']:>9.4f} {res['p95_err_m']:>7.4f} "
                      f"{res['max_err_m']:>7.4f} {res['cpu_median_ms']:>10.2f} {res['cpu_p99_ms']:>10.2f} "
                      f"{res['not_matched']:>9}", flush=True)
            out["track"] = rows
        if "restart" in sections:
            print(f"\nrestart: autosave every {args.autosave_s:g} s, killed mid-tour, 1 s of scans missed, resumed from disk")
            print(f"{'map':<13} {'save age s':>10} {'err before m':>12} {'err 3rd scan m':>14} {'to fix':>6} "
                  f"{'3rd matched m':>13} {'cpu s':>6} {'never killed m':>14} {'vs never killed m':>17}")
            rows = []
            for m in [m for m in maps if m != "slam-generic"]:
                res = restart_section(m, tour_m, args.seed, folder, args.autosave_s)
                rows.append(res)
                e3, m3 = res["err_3rd_scan_after_m"], res["err_3rd_matched_m"]
                print(f"{m:<13} {res['autosave_age_s']:>10.2f} {res['err_before_kill_m']:>12.4f} "
                      f"{e3 if e3 is not None else '-':>14} {res['scans_to_fix'] or '-':>6} "
                      f"{m3 if m3 is not None else '-':>13} {res['restart_cpu_s']:>6.2f} "
                      f"{res['uninterrupted_err_3rd_m']:>14.4f} "
                      f"{res['resumed_vs_uninterrupted_m'] if res['resumed_vs_uninterrupted_m'] is not None else '-':>17}",
                      flush=True)
            out["restart"] = rows
    print(json.dumps(out))
    return 0
