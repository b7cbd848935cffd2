"""``lasernav slam --replay run.mcap [SLAM options] -o maps/name``: the SLAM core on recorded scans.

No bus: the scans of the log (key ``scan``) go straight into :class:`services.slam.slam.Slam`
in order, as fast as it runs, with a progress bar. The same conversion as the live service
(``device_deg_to_robot_rad(scan.device_angles_deg(), lidar_yaw)`` and ``scan.ranges_m()``) and
the same options, so a live SLAM fed the same scans (``lasernav play --rate 0``) gives the same
poses. Prints per-scan timing (median / p99 / max update ms), the speed against real time
and, when the log holds simulator truth (``sim/truth``) or reference poses
(``reference/pose``, from imports), the accuracy figures of ``lasernav bench slam``: ATE RMSE,
max position error, mean heading error, relative error % of the path length. Writes the map
(PGM + YAML, ``-o``) and the trajectory (``<name>.trajectory.csv``: stamp, x, y, theta, score,
update_ms; map frame, s / m / rad / 0..1 / ms). Last line: one JSON object of the figures, so
two parameter sets on one file compare directly (the thesis's table 4.1 workflow).

Start pose: ``--initial-pose`` when given; else, when the log has truth or reference poses,
the reference pose at the first scan (so the errors are in one frame); else 0,0,0.
Motion prior (``--replay-prior``): ``auto`` = the log's odometry (``odom``) when it has some,
else none; ``odom``; ``cmd_vel`` (the last Twist integrated over the scan interval); ``none``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

log = logging.getLogger("lasernav.replay")

REFERENCE_KEYS = ("sim/truth", "reference/pose")   # first one present is used
PRIORS = ("auto", "none", "odom", "cmd_vel")


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """The replay flags of ``lasernav slam`` (called from services/slam/service.py)."""
    g = parser.add_argument_group("offline replay (no bus)")
    g.add_argument("--replay", metavar="FILE.mcap", default=None,
                   help="run SLAM on the scans of a recorded/imported MCAP log instead of the bus, then exit")
    g.add_argument("-o", "--output", metavar="MAPS/NAME", default=None,
                   help="--replay: write the map (NAME.pgm + NAME.yaml) and NAME.trajectory.csv")
    g.add_argument("--replay-prior", choices=PRIORS, default="auto",
                   help="--replay motion prior: auto (the log's odom if any), none, odom, cmd_vel")
    g.add_argument("--replay-max-scans", type=int, default=0, help="--replay: only the first N scans (0 = all)")
    g.add_argument("--no-progress", action="store_true", help="--replay: no progress bar")


@dataclass
class ReplayInput:
    """What a log gives the replay: decoded scans, and optional reference / odom / cmd_vel series."""

    scans: list = field(default_factory=list)                 # schemas.Scan, file order
    reference_key: str | None = None
    reference: np.ndarray | None = None                       # (M, 4) stamp, x, y, theta
    odom: np.ndarray | None = None                            # (K, 4) stamp, x, y, theta
    twists: list = field(default_factory=list)                # (log time s, Twist)
    bad: int = 0                                              # undecodable payloads skipped
    damage: str | None = None

    @property
    def span_s(self) -> float:
        return float(self.scans[-1].stamp - self.scans[0].stamp) if len(self.scans) > 1 else 0.0


def load_input(path: str, scan_key: str = "scan", warn=None) -> ReplayInput:
    from schemas import SchemaError
    from services.logs.mcap_io import ReadReport, iter_log

    inp = ReplayInput()
    refs: dict[str, list] = {k: [] for k in REFERENCE_KEYS}
    odom = []
    report = ReadReport(path)
    wanted = {scan_key, "odom", "cmd_vel", *REFERENCE_KEYS}
    for m in iter_log(path, keys=wanted, report=report, warn=warn):
        try:
            msg = m.decode()
        except SchemaError as exc:
            inp.bad += 1
            log.debug("skipped: %s", exc)
            continue
        if m.key == scan_key:
            inp.scans.append(msg)
        elif m.key in refs:
            refs[m.key].append((msg.stamp, msg.x, msg.y, msg.theta))
        elif m.key == "odom":
            odom.append((msg.stamp, msg.x, msg.y, msg.theta))
        elif m.key == "cmd_vel":
            inp.twists.append((m.log_time_s, msg))
    inp.damage = report.damage
    for k in REFERENCE_KEYS:
        if refs[k]:
            inp.reference_key = k
            inp.reference = _sorted(refs[k])
            break
    if odom:
        inp.odom = _sorted(odom)
    return inp


def _sorted(rows: list) -> np.ndarray:
    a = np.array(rows, np.float64)
    return a[np.argsort(a[:, 0], kind="stable")]


def interpolate_poses(series: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """(N, 3) poses of a (M, 4) stamp/x/y/theta series at ``stamps`` (linear, heading unwrapped);
    NaN outside the series' time span."""
    t = series[:, 0]
    th = np.unwrap(series[:, 3])
    out = np.column_stack([np.interp(stamps, t, series[:, 1]), np.interp(stamps, t, series[:, 2]),
                           np.interp(stamps, t, th)])
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    outside = (stamps < t[0] - 1e-6) | (stamps > t[-1] + 1e-6)
    out[outside] = np.nan
    return out


@dataclass
class ReplayResult:
    stamps: np.ndarray          # (N,) [s] of the processed scans
    poses: np.ndarray           # (N, 3) x, y, theta [m, m, rad] map frame
    scores: np.ndarray          # (N,) 0..1
    update_ms: np.ndarray       # (N,) SLAM time per scan [ms]
    skipped: int                # unusable scans (too few returns)
    wall_s: float               # wall time of the whole replay loop [s]
    prior: str                  # prior actually used
    slam: object                # the Slam, for its map
    cpu_s: float = 0.0          # CPU time of the replay loop's thread [s] (wall_s minus waiting on a loaded machine)
    process_cpu_s: float = 0.0  # CPU time of the whole process meanwhile [s] (+ grid worker, back end)


def _prior_fn(inp: ReplayInput, prior: str):
    """A function (prev stamp, stamp, scan log index) -> motion prior or None."""
    from services.slam.slam import relative

    if prior == "odom" and inp.odom is not None and len(inp.odom) >= 2:
        series = inp.odom

        def odom_prior(prev: float | None, stamp: float):
            if prev is None:
                return None
            a, b = interpolate_poses(series, np.array([prev, stamp]))
            if not np.all(np.isfinite(a)) or not np.all(np.isfinite(b)):
                return None
            return relative(tuple(a), tuple(b))
        return odom_prior
    if prior == "cmd_vel" and inp.twists:
        times = np.array([t for t, _ in inp.twists])
        twists = [tw for _, tw in inp.twists]

        def cmd_prior(prev: float | None, stamp: float):
            if prev is None:
                return None
            i = int(np.searchsorted(times, stamp, side="right")) - 1
            if i < 0:
                return None
            tw = twists[i]
            if stamp - times[i] > 0.5:       # deadman, as the live service
                return (0.0, 0.0, 0.0)
            dt = stamp - prev
            if not (0 < dt < 2.0):
                return None
            return (tw.vx * dt, tw.vy * dt, tw.wz * dt)
        return cmd_prior
    return lambda prev, stamp: None


def resolve_prior(inp: ReplayInput, prior: str) -> str:
    if prior == "auto":
        return "odom" if inp.odom is not None and len(inp.odom) >= 2 else "none"
    if prior == "odom" and (inp.odom is None or len(inp.odom) < 2):
        raise ValueError("--replay-prior odom: the log has no odometry on key 'odom'")
    if prior == "cmd_vel" and not inp.twists:
        raise ValueError("--replay-prior cmd_vel: the log has no Twist on key 'cmd_vel'")
    return prior


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3      # glibc mallopt parameters (malloc.h)
_kept_freed_memory: bool | None = None


def keep_freed_memory() -> bool:
    """glibc only: freed blocks up to 32 MB stay in the process's heaps for the next allocation of
    their size (``M_MMAP_THRESHOLD`` fixed at 32 MB, ``M_TRIM_THRESHOLD`` 1 GiB) rather than going
    back to the OS. Each scan allocates some MB (fields, grid patches; the loop-closure thread a
    ~2 MB submap grid per search): with glibc's defaults the scan threads' heaps hand those pages
    back and fault them in again (~20 000 page faults, ~0.1 s of system time per 424-scan replay).
    For a batch run (``slam --replay``), whose memory only grows with the map anyway; the live
    service keeps the defaults. Once per process; False where there is no glibc ``mallopt``."""
    global _kept_freed_memory
    if _kept_freed_memory is None:
        _kept_freed_memory = False
        try:
            import ctypes  # noqa: PLC0415

            mallopt = ctypes.CDLL(None).mallopt
            mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
        except (OSError, AttributeError):
            return False
        _kept_freed_memory = mallopt(_M_MMAP_THRESHOLD, 32 << 20) == 1 and mallopt(_M_TRIM_THRESHOLD, 1 << 30) == 1
    return _kept_freed_memory


def replay_slam(inp: ReplayInput, options, *, lidar_yaw_rad: float = 0.0, prior: str = "none",
                max_scans: int = 0, progress=None) -> ReplayResult:
    """Feed the log's scans to a fresh Slam(options); the core loop of ``slam --replay``."""
    from schemas import device_deg_to_robot_rad
    from services.slam.slam import Slam, SlamInputError

    scans = inp.scans[:max_scans] if max_scans > 0 else inp.scans
    prior_of = _prior_fn(inp, prior)
    keep_freed_memory()       # before the Slam's threads make their heaps
    slam = Slam(options)
    slam.warm_up()            # compiles / loads the numba kernels: not part of the timed loop
    from services.jit import wait_warm

    wait_warm()               # the front end's background warm-up too (steady state timed)
    if slam.backend is not None and options.loop_matcher == "bnb" and options.refine_kernel != "numpy":
        from services.slam.branch_bound import warm_up as warm_up_loop_search

        warm_up_loop_search()  # else the back end's first search loads its kernels inside the loop, holding the GIL
    if slam.backend is not None:
        import gtsam  # noqa: F401, PLC0415 - else the first optimisation imports it (0.15 s holding the GIL) in the loop
    t0 = time.perf_counter()
    c0 = time.thread_time()
    p0 = time.process_time()
    stamps, poses, scores, ms = [], [], [], []
    skipped = 0
    last_stamp = None
    next_draw = -math.inf     # log time [s] of the next progress update (one per second of log)
    n = len(scans)
    for i, scan in enumerate(scans):
        angles = device_deg_to_robot_rad(scan.device_angles_deg(), lidar_yaw_rad)
        ranges = scan.ranges_m()
        try:
            p = slam.update(angles, ranges, scan.stamp, prior_of(last_stamp, scan.stamp))
        except SlamInputError:
            skipped += 1
            continue
        last_stamp = scan.stamp
        stamps.append(p.stamp)
        poses.append((p.x, p.y, p.theta))
        scores.append(p.score)
        ms.append(p.update_ms)
        if progress is not None and p.stamp >= next_draw:      # the bar redraws at most 5x/s anyway:
            el = time.perf_counter() - t0                      # no per-scan formatting in between
            progress.update(i + 1, n, f"{i + 1}/{n} scans, {p.update_ms:5.1f} ms/scan, {el:5.1f} s")
            next_draw = p.stamp + 1.0
    wall = time.perf_counter() - t0
    cpu = time.thread_time() - c0
    pcpu = time.process_time() - p0
    if progress is not None:
        progress.close(n, n, f"{n}/{n} scans in {wall:.1f} s")
    return ReplayResult(np.array(stamps), np.array(poses).reshape(-1, 3), np.array(scores), np.array(ms),
                        skipped, wall, prior, slam, cpu, pcpu)


def accuracy(result: ReplayResult, reference: np.ndarray) -> dict:
    """The bench's figures against a (M, 4) reference series, on the scans it covers."""
    ref = interpolate_poses(reference, result.stamps)
    ok = np.all(np.isfinite(ref), axis=1)
    if not ok.any():
        return {"evaluated_scans": 0}
    est, tru = result.poses[ok], ref[ok]
    err = np.hypot(est[:, 0] - tru[:, 0], est[:, 1] - tru[:, 1])
    dth = np.abs((est[:, 2] - tru[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    length = float(np.hypot(*np.diff(tru[:, :2], axis=0).T).sum()) if len(tru) > 1 else 0.0
    return {"evaluated_scans": int(ok.sum()), "length_m": round(length, 3),
            "ate_rmse_m": round(float(np.sqrt((err ** 2).mean())), 4), "max_err_m": round(float(err.max()), 4),
            "mean_heading_err_deg": round(float(np.degrees(dth.mean())), 3),
            "rel_err_pct": round(float(100.0 * err.mean() / length), 4) if length > 0.1 else None}


def timing(result: ReplayResult, span_s: float) -> dict:
    t = result.update_ms[1:] if len(result.update_ms) > 1 else result.update_ms
    if len(t) == 0:
        return {"scans": 0}
    return {"scans": int(len(result.update_ms)), "skipped": result.skipped,
            "median_ms": round(float(np.median(t)), 3), "p99_ms": round(float(np.percentile(t, 99)), 3),
            "max_ms": round(float(t.max()), 3), "wall_s": round(result.wall_s, 3), "log_span_s": round(span_s, 3),
            "x_real_time": round(span_s / result.wall_s, 1) if result.wall_s > 0 else None,
            "cpu_s": round(result.cpu_s, 3),
            "x_real_time_cpu": round(span_s / result.cpu_s, 1) if result.cpu_s > 0 else None,
            "process_cpu_s": round(result.process_cpu_s, 3),
            "x_real_time_process_cpu": round(span_s / result.process_cpu_s, 1) if result.process_cpu_s > 0 else None}


def write_trajectory(path: str, result: ReplayResult) -> str:
    """``stamp,x,y,theta,score,update_ms`` CSV (map frame; s, m, m, rad, 0..1, ms)."""
    rows = np.column_stack([result.stamps, result.poses, result.scores, result.update_ms])
    with open(path, "w") as f:
        f.write("stamp,x,y,theta,score,update_ms\n")
        np.savetxt(f, rows, fmt=["%.6f", "%.5f", "%.5f", "%.6f", "%.4f", "%.3f"], delimiter=",")
    return path


def read_trajectory(path: str) -> np.ndarray:
    """(N, 3) x, y, theta of a trajectory CSV written by ``write_trajectory``."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return data[:, 1:4]


def run_replay(args: argparse.Namespace, options) -> int:
    """``lasernav slam --replay``: options are the SlamOptions built from the flags."""
    from services.logs.mcap_io import LogError
    from services.logs.progress import Progress

    try:
        inp = load_input(args.replay, warn=lambda w: log.warning("%s", w))
    except LogError as exc:
        sys.stderr.write(f"lasernav slam --replay: {exc}\n")
        return 1
    if not inp.scans:
        sys.stderr.write(f"lasernav slam --replay: '{args.replay}' has no Scan messages on key 'scan' "
                         f"(see `lasernav info {args.replay}`)\n")
        return 1
    try:
        prior = resolve_prior(inp, args.replay_prior)
    except ValueError as exc:
        sys.stderr.write(f"lasernav slam --replay: {exc}\n")
        return 2
    start_note = "--initial-pose"
    given = getattr(args, "initial_pose", None)
    if inp.reference is not None and (given is None or str(given).replace(" ", "") in ("0,0,0", "0,0")):
        ref0 = interpolate_poses(inp.reference, np.array([inp.scans[0].stamp]))[0]
        if np.all(np.isfinite(ref0)):
            options = replace(options, initial_x_m=float(ref0[0]), initial_y_m=float(ref0[1]),
                              initial_theta_rad=float(ref0[2]))
            start_note = f"{inp.reference_key} at the first scan"
    print(f"slam --replay {args.replay}: {len(inp.scans)} scans over {inp.span_s:.1f} s, matcher {options.matcher}, "
          f"prior {prior}, start ({options.initial_x_m:.3f}, {options.initial_y_m:.3f}, "
          f"{options.initial_theta_rad:.3f}) from {start_note}", flush=True)
    # when SlamOptions carries the lidar mount, the core applies it (as the live service then does)
    yaw = 0.0 if hasattr(options, "lidar_yaw_rad") else float(getattr(args, "lidar_yaw_rad", 0.0))
    result = replay_slam(inp, options, lidar_yaw_rad=yaw, prior=prior,
                         max_scans=args.replay_max_scans,
                         progress=Progress("slam --replay", enabled=not args.no_progress))
    n = len(result.stamps)
    span = float(result.stamps[-1] - inp.scans[0].stamp) if n else 0.0
    figures = {"file": args.replay, "matcher": options.matcher, "prior": prior, "timing": timing(result, span)}
    tm = figures["timing"]
    if n:
        print(f"per scan: median {tm['median_ms']:.2f} ms, p99 {tm['p99_ms']:.2f} ms, max {tm['max_ms']:.2f} ms; "
              f"{n} scans ({result.skipped} skipped) in {result.wall_s:.2f} s = {tm['x_real_time']}x real time "
              f"(CPU: scan thread {tm['cpu_s']:.2f} s = {tm['x_real_time_cpu']}x, process "
              f"{tm['process_cpu_s']:.2f} s = {tm['x_real_time_process_cpu']}x)")
    if inp.reference is not None and n:
        acc = accuracy(result, inp.reference)
        figures["accuracy"] = {"reference": inp.reference_key, **acc}
        if acc.get("evaluated_scans"):
            print(f"vs {inp.reference_key} ({acc['evaluated_scans']} scans, {acc['length_m']:.1f} m): "
                  f"ATE RMSE {acc['ate_rmse_m']:.4f} m, max {acc['max_err_m']:.3f} m, "
                  f"heading {acc['mean_heading_err_deg']:.3f} deg, relative {acc['rel_err_pct']} %")
    if args.output and n:
        from services.maps.map_io import MapError, save_map

        try:
            pgm, yaml_path = save_map(args.output, result.slam.occupancy_grid(float(result.stamps[-1])))
            traj = write_trajectory(args.output + ".trajectory.csv", result)
        except (MapError, OSError) as exc:
            sys.stderr.write(f"lasernav slam --replay: cannot write '{args.output}': {exc}\n")
            return 1
        figures["outputs"] = {"pgm": pgm, "yaml": yaml_path, "trajectory": traj}
        print(f"wrote {pgm}, {yaml_path}, {traj}")
    if inp.damage:
        figures["damage"] = inp.damage
    print(json.dumps(figures), flush=True)
    return 0 if n else 1
