"""``lasernav bench slam --dataset FILE.log.gz`` and ``--drift-tour``: SLAM on real logs and on a
looped simulated tour with injected odometry drift, with and without loop closure.

Dataset (CARMEN log, services/logs/carmen.py): scans fed in file order; ground truth = the
pose on each laser line (the "corrected" reference of Radish logs). Modes: ``odom`` (motion
prior = the line's odometry differences; in the Radish corrected logs these are the corrected
poses, so this prior is exact), ``odom+noise`` (the same with injected noise: ``--odom-noise``
5 % of each step, ``--odom-drift-deg-per-m`` 2 deg/m, Gaussian, seeded), ``none`` (no prior,
constant velocity). Figures: ATE RMSE / max after SE(2) alignment (Horn) of the final
(optimised) trajectory, online ATE (the poses as published, unaligned), relative pose error
between consecutive scans (translation RMSE [m], rotation RMSE [deg]), front-end CPU per scan
(thread time without the back end's work) median / p99, back-end CPU, loop closures, RSS after
construction (RSS0), with the numba kernel loaded (RSSk) and at the end (RSS1), RSS growth per 1000 m^2
mapped (from RSSk; in a process that ran earlier rows, RSS0 includes them). The back end runs inline
(``loop_background`` off) so runs are deterministic; its CPU is measured separately.

Drift tour: the bench's scripted tour on a bundled map (start <-> goal, so it loops) of
``--tour-m`` metres; the prior is the true motion with the injected noise; ATE vs the truth.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np


def parse_overrides(items: list[str]) -> dict:
    """["field=value", ...] -> SlamOptions changes (validated); ValueError naming the bad one."""
    from dataclasses import fields

    from services.slam.options import SlamOptions, SlamOptionsError

    kinds = {f.name: type(getattr(SlamOptions(), f.name)) for f in fields(SlamOptions)}
    out = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or name not in kinds:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE with a SlamOptions field")
        kind = kinds[name]
        try:
            out[name] = (raw.lower() in ("1", "true", "on", "yes")) if kind is bool else kind(raw)
        except ValueError as exc:
            raise ValueError(f"--set {item!r}: {exc}") from exc
    try:
        SlamOptions(**out)
    except SlamOptionsError as exc:
        raise ValueError(f"--set: {exc}") from exc
    return out


def rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc; ru_maxrss elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def align_se2(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """est (N, 2+) moved by the rotation + translation that best fits ref (least squares, Horn)."""
    a, b = est[:, :2], ref[:, :2]
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    h = (a - ma).T @ (b - mb)
    ang = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(ang), math.sin(ang)
    r = np.array([[c, -s], [s, c]])
    out = est.copy().astype(np.float64)
    out[:, :2] = (a - ma) @ r.T + mb
    if out.shape[1] > 2:
        out[:, 2] = est[:, 2] + ang
    return out


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(b[:, 2] - a[:, 2]), np.cos(b[:, 2] - a[:, 2]))], 1)


def trajectory_errors(est: np.ndarray, ref: np.ndarray) -> dict:
    """ATE (aligned) RMSE / max [m], RPE between consecutive poses (translation [m], rotation [deg])."""
    al = align_se2(est, ref)
    e = np.hypot(al[:, 0] - ref[:, 0], al[:, 1] - ref[:, 1])
    re, rr = _rel(est[:-1], est[1:]), _rel(ref[:-1], ref[1:])
    dt = np.hypot(re[:, 0] - rr[:, 0], re[:, 1] - rr[:, 1])
    dth = np.degrees(np.abs(np.arctan2(np.sin(re[:, 2] - rr[:, 2]), np.cos(re[:, 2] - rr[:, 2]))))
    return {"ate_rmse_m": round(float(np.sqrt((e ** 2).mean())), 4), "ate_max_m": round(float(e.max()), 4),
            "rpe_trans_rmse_m": round(float(np.sqrt((dt ** 2).mean())), 4) if len(dt) else 0.0,
            "rpe_rot_rmse_deg": round(float(np.sqrt((dth ** 2).mean())), 3) if len(dth) else 0.0}


def noisy_priors(truth: np.ndarray, frac: float, drift_rad_per_m: float, seed: int) -> list:
    """Robot-frame motion between consecutive poses with Gaussian noise: std frac of each step's
    translation (per axis) and drift_rad_per_m * step length on the rotation."""
    rng = np.random.default_rng(seed)
    rel = _rel(truth[:-1], truth[1:])
    d = np.hypot(rel[:, 0], rel[:, 1])
    out = rel.copy()
    out[:, 0] += rng.normal(0, 1, len(d)) * frac * d
    out[:, 1] += rng.normal(0, 1, len(d)) * frac * d
    out[:, 2] += rng.normal(0, 1, len(d)) * drift_rad_per_m * d
    return [None] + [tuple(r) for r in out]


def run_sequence(options, scans, priors, truth: np.ndarray) -> dict:
    """Feed scans [(angles, ranges, stamp)] with priors [(dx, dy, dth) | None] through a Slam."""
    from services.slam.slam import Slam, SlamInputError, compose, relative

    rss0 = rss_mb()
    slam = Slam(options)
    rss_built = rss_mb()
    slam.warm_up()
    rss_warm = rss_mb()
    online, cpu, link = [], [], []
    backend_cpu = 0.0
    skipped = 0
    statuses: dict[str, int] = {}
    pending = None
    for k, (angles, ranges, stamp) in enumerate(scans):
        be0 = slam.backend.cpu_s if slam.backend else 0.0
        c0 = time.thread_time()
        prior = priors[k] if k else None
        try:
            p = slam.update(angles, ranges, stamp, motion_prior=prior)
            pending = None
        except SlamInputError:
            skipped += 1
            p = slam.predicted_pose(stamp)
        c1 = time.thread_time()
        be = (slam.backend.cpu_s if slam.backend else 0.0) - be0
        backend_cpu += be
        cpu.append((c1 - c0 - be) * 1e3)
        statuses[p.status] = statuses.get(p.status, 0) + 1
        pose = (p.x, p.y, p.theta)
        online.append(pose)
        n_kf = len(slam.backend.graph) if slam.backend else 0
        if n_kf:
            kf = n_kf - 1
            link.append((kf, relative(tuple(slam.backend.graph.poses[kf]), pose)))
        else:
            link.append((-1, pose))
    # final trajectory: every scan's pose relative to its key frame, on the optimised key frames
    if slam.backend is not None:
        slam.backend.take_result(slam.grid)     # a last finished optimisation
        gp = slam.backend.graph.poses
    final = np.array([compose(tuple(gp[kf]), rel) if kf >= 0 else rel for kf, rel in link])
    online = np.array(online)
    res = trajectory_errors(final, truth)
    on = np.hypot(online[:, 0] - truth[:, 0], online[:, 1] - truth[:, 1])
    c = np.array(cpu[1:]) if len(cpu) > 1 else np.array(cpu)
    g = slam.grid
    known = int((g.known > 0).sum()) * g.resolution ** 2
    rss_end = rss_mb()
    res.update({
        "scans": len(scans), "skipped": skipped, "statuses": statuses, "online_ate_rmse_m": round(float(np.sqrt((on ** 2).mean())), 4),
        "cpu_median_ms": round(float(np.median(c)), 2), "cpu_p99_ms": round(float(np.percentile(c, 99)), 2),
        "backend_cpu_s": round(backend_cpu, 2), "closures": slam.loop_closures,
        "rejected_loops": slam.backend.graph.rejected_loops if slam.backend else 0,
        "keyframes": len(slam.backend.graph) if slam.backend else 0,
        "rss_before_mb": round(rss0, 1), "rss_built_mb": round(rss_built, 1),
        "rss_warm_mb": round(rss_warm, 1), "rss_end_mb": round(rss_end, 1),
        "mapped_m2": round(known, 1),
        "rss_per_1000m2_mb": round((rss_end - rss_warm) / max(known, 1.0) * 1000.0, 1),
        "rejected": slam.rejected})
    slam.close()
    return res


def dataset_runs(path: str, modes: list[str], closures: list[bool], *, range_max_m: float, noise: float,
                 drift_deg_per_m: float, seed: int, resolution_m: float, overrides: dict | None = None) -> list[dict]:
    from services.logs.carmen import read_carmen
    from services.slam.options import SlamOptions
    from services.slam.slam import relative

    log = read_carmen(path)
    scans_all = [s for s in log.scans if s.pose is not None]
    truth = np.array([s.pose for s in scans_all], np.float64)
    mr = min(range_max_m, min(s.max_range_m for s in scans_all) - 1e-3)
    scans = []
    for s in scans_all:
        r = np.where(s.valid, s.ranges_m, 0.0)
        scans.append((s.angles_rad, r, s.stamp))
    odom = [s.odom for s in scans_all]
    exact = [None] + [relative(odom[k - 1], odom[k]) for k in range(1, len(odom))]
    odom_arr = np.array(odom)
    noisy = noisy_priors(odom_arr, noise, math.radians(drift_deg_per_m), seed)
    mount = log.front_laser_offset
    base = SlamOptions(initial_x_m=truth[0, 0], initial_y_m=truth[0, 1], initial_theta_rad=truth[0, 2],
                       range_max_m=mr, resolution_m=resolution_m, lidar_x_m=mount[0], loop_background=False,
                       initial_size_m=max(40.0, 2 * mr + 4)).with_changes(**(overrides or {}))
    out = []
    for mode in modes:
        priors = {"odom": exact, "odom+noise": noisy, "none": [None] * len(scans)}[mode]
        for lc in closures:
            r = run_sequence(base.with_changes(loop_closure=lc), scans, priors, truth)
            r.update({"dataset": os.path.basename(path), "mode": mode, "loop_closure": lc,
                      "beams": int(len(scans_all[0].ranges_m)), "range_max_m": round(mr, 2)})
            out.append(r)
    return out


def drift_tour_runs(maps: list[str], tour_m: float, closures: list[bool], *, noise: float, drift_deg_per_m: float,
                    seed: int, overrides: dict | None = None) -> list[dict]:
    from services.maps.map_io import bundled_map_info
    from services.slam.bench import drive_tour
    from services.slam.options import SlamOptions

    out = []
    for name in maps:
        scans, truths, _m, _col = drive_tour(name, tour_m, seed=seed)
        start = tuple(bundled_map_info(name)["start"])
        priors = noisy_priors(truths, noise, math.radians(drift_deg_per_m), seed)
        base = SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2],
                           loop_background=False).with_changes(**(overrides or {}))
        for lc in closures:
            r = run_sequence(base.with_changes(loop_closure=lc), scans, priors, truths)
            r.update({"dataset": f"tour:{name}", "mode": "odom+noise", "loop_closure": lc, "tour_m": tour_m})
            out.append(r)
    return out


HEADER = (f"{'dataset':<30} {'mode':<10} {'LC':<3} {'scans':>5} {'ATE m':>7} {'max m':>7} {'online':>7} "
          f"{'RPE m':>6} {'RPE deg':>7} {'cpu med':>7} {'cpu p99':>7} {'BE s':>5} {'closed':>6} {'rej':>4} "
          f"{'RSS0':>5} {'RSSk':>5} {'RSS1':>5} {'MB/1000m2':>9}")


def row_text(r: dict) -> str:
    return (f"{r['dataset']:<30} {r['mode']:<10} {'on' if r['loop_closure'] else 'off':<3} {r['scans']:>5} "
            f"{r['ate_rmse_m']:>7.3f} {r['ate_max_m']:>7.3f} {r['online_ate_rmse_m']:>7.3f} {r['rpe_trans_rmse_m']:>6.3f} "
            f"{r['rpe_rot_rmse_deg']:>7.2f} {r['cpu_median_ms']:>7.2f} {r['cpu_p99_ms']:>7.2f} {r['backend_cpu_s']:>5.1f} "
            f"{r['closures']:>6} {r['rejected']:>4} {r['rss_built_mb']:>5.0f} {r['rss_warm_mb']:>5.0f} {r['rss_end_mb']:>5.0f} "
            f"{r['rss_per_1000m2_mb']:>9.1f}")
