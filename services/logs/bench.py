"""``lasernav bench logs``: the logs targets, measured.

    lasernav bench logs            # 30 m tour, 20 s recording
    lasernav bench logs --quick    # 10 m tour, 8 s recording (CI)

1. tour: a bundled-map tour (``services.slam.bench.drive_tour``: generic map, A1M8 scan model at
   7 Hz, <= 0.5 m/s) written as an MCAP log (scans + sim/truth at scan times), the way
   ``lasernav record`` writes it;
2. ``slam --replay`` speed on that file: scans / wall time of the replay loop against the
   recorded span (target >= 50x real time), plus the accuracy vs sim/truth;
3. recording cost: a real ``lasernav record`` process (router on loopback) while this process
   publishes A1M8-rate traffic (scan 7 Hz, pose 7 Hz, sim/truth 30 Hz, map 2 Hz) for
   ``--record-s``; CPU = the recorder's user + system time / wall time (target <= 5 % of one core);
4. ``import carmen`` of each shared CARMEN log (/work/shared/data/carmen, or ``--carmen-dir``):
   wall time each (target <= 2 s).
Last line: one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

SCAN_HZ = 7.0
EPOCH0 = 1.8e9          # tour stamps: epoch-like seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="10 m tour, 8 s recording")
    parser.add_argument("--map", default="generic", help="bundled map of the tour")
    parser.add_argument("--tour-m", type=float, default=None, help="tour length [m] (default 30, quick 10)")
    parser.add_argument("--record-s", type=float, default=None, help="recording duration [s] (default 20, quick 8)")
    parser.add_argument("--carmen-dir", default="/work/shared/data/carmen", help="folder of CARMEN .log.gz files")
    parser.add_argument("--skip", default="", help="comma-separated parts to skip: replay,record,carmen")
    parser.add_argument("--keep", default=None, metavar="DIR", help="keep the generated files in DIR")


def write_tour(path: str, map_name: str, tour_m: float, seed: int = 0) -> dict:
    """Drive the tour offline and write it as a lasernav MCAP log; returns counts and span."""
    from schemas import Scan, Truth
    from services.logs.mcap_io import LogWriter
    from services.slam.bench import drive_tour

    scans, truths, _m, _coll = drive_tour(map_name, tour_m, seed=seed)
    with LogWriter(path, "robot", source="bench", metadata={"map": map_name, "tour_m": str(tour_m)}) as w:
        for i, ((angles, ranges, t), pose) in enumerate(zip(scans, truths)):
            stamp = EPOCH0 + t
            w.write_message("sim/truth", Truth(stamp=stamp, x=pose[0], y=pose[1], theta=pose[2]))
            w.write_message("scan", Scan.from_polar(angles, ranges, stamp=stamp, seq=i + 1, source="sim",
                                                    scan_time=1.0 / SCAN_HZ))
    return {"scans": len(scans), "span_s": round(float(scans[-1][2] - scans[0][2]), 3),
            "file_bytes": os.path.getsize(path)}


def bench_replay(path: str, map_name: str) -> dict:
    import cv2

    from services.logs.replay import accuracy, load_input, replay_slam, timing
    from services.maps.map_io import bundled_map_info
    from services.slam.options import SlamOptions

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    inp = load_input(path)
    load_s = time.perf_counter() - t0
    start = bundled_map_info(map_name)["start"]
    options = SlamOptions(initial_x_m=start[0], initial_y_m=start[1], initial_theta_rad=start[2])
    result = replay_slam(inp, options)
    span = float(result.stamps[-1] - inp.scans[0].stamp)
    tm = timing(result, span)
    tm["load_s"] = round(load_s, 3)
    tm["x_real_time_with_load"] = round(span / (result.wall_s + load_s), 1)
    return {**tm, **accuracy(result, inp.reference)}


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(parts[11]) + int(parts[12])) / ticks


def bench_record(tour_path: str, seconds: float, workdir: str) -> dict:
    """CPU of a real `lasernav record` process at A1M8 rates."""
    import argparse as ap

    from schemas import OccupancyGrid, Pose
    from services.bus import Bus
    from services.logs.mcap_io import iter_log, summarize
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = dict(os.environ)
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = repo + os.pathsep + env.get("PYTHONPATH", "")
    ep = f"tcp/127.0.0.1:{port}"
    cli = [sys.executable, "-m", "services.cli"]
    router = subprocess.Popen(cli + ["router", "--listen", ep, "--no-multicast-scouting"], env=env, cwd=repo,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = os.path.join(workdir, "bench-record.mcap")
    rec = None
    try:
        time.sleep(1.0)
        args = ap.Namespace(mode="client", connect=[ep], listen=None, namespace="robot", zenoh_config=None,
                            no_multicast_scouting=True, connect_wait_s=10.0)
        scans = [m.payload for m in iter_log(tour_path, keys=("scan",))]
        truths = [m.payload for m in iter_log(tour_path, keys=("sim/truth",))]
        grid = OccupancyGrid(stamp=0.0, seq=0, resolution=0.05, width=400, height=300, origin_x=0.0, origin_y=0.0,
                             data=np.where(np.random.default_rng(0).random((300, 400)) < 0.5, -1, 0).astype(np.int8))
        map_payload = grid.encode()
        with Bus.open(args, "bench") as bus:
            rec = subprocess.Popen(cli + ["record", "-o", out, "--quiet", "--mode", "client", "--connect", ep,
                                          "--no-multicast-scouting", "--log-level", "WARNING"],
                                   env=env, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            time.sleep(3.0)                       # interpreter start + session
            c0, w0 = _cpu_s(rec.pid), time.monotonic()
            sent = 0
            k = 0
            t_next = time.monotonic()
            while time.monotonic() - w0 < seconds:
                # one 1/30 s tick: truth every tick, scan + pose every ~4.3 ticks, map every 15
                tick = k
                bus.publish("sim/truth", truths[tick % len(truths)])
                sent += 1
                if int(tick * SCAN_HZ / 30.0) != int((tick - 1) * SCAN_HZ / 30.0):
                    bus.publish("scan", scans[tick % len(scans)])
                    bus.publish("pose", Pose(stamp=time.time(), seq=tick, x=1.0, y=2.0, theta=0.1))
                    sent += 2
                if tick % 15 == 0:
                    bus.publish("map", map_payload)
                    sent += 1
                k += 1
                t_next += 1.0 / 30.0
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            wall = time.monotonic() - w0
            cpu = _cpu_s(rec.pid) - c0
            rec.send_signal(2)
            rec.wait(20)
        summary = summarize(out)
        return {"seconds": round(wall, 2), "cpu_s": round(cpu, 3), "cpu_pct_one_core": round(100 * cpu / wall, 2),
                "sent": sent, "recorded": summary.messages, "rate_msgs_s": round(sent / wall, 1),
                "file_bytes": summary.file_bytes, "complete": summary.report.complete}
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        router.terminate()
        router.wait(10)


def bench_carmen(folder: str, workdir: str) -> list[dict]:
    from services.logs.importer import import_carmen

    out = []
    for path in sorted(glob.glob(os.path.join(folder, "*.log*"))):
        dst = os.path.join(workdir, os.path.basename(path).split(".")[0] + ".mcap")
        t0 = time.perf_counter()
        counts = import_carmen(path, dst)
        out.append({"log": os.path.basename(path), "seconds": round(time.perf_counter() - t0, 3), **counts})
    return out


def run(args: argparse.Namespace) -> int:
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    tour_m = args.tour_m if args.tour_m is not None else (10.0 if args.quick else 30.0)
    record_s = args.record_s if args.record_s is not None else (8.0 if args.quick else 20.0)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
               f"load average {load:.1f} at start")
    print(f"lasernav bench logs: {machine}")
    workdir = args.keep or tempfile.mkdtemp(prefix="lasernav-bench-logs-")
    os.makedirs(workdir, exist_ok=True)
    figures: dict = {"bench": "logs", "machine": machine, "quick": bool(args.quick)}
    tour = os.path.join(workdir, f"tour-{args.map}.mcap")
    t0 = time.perf_counter()
    figures["tour"] = write_tour(tour, args.map, tour_m)
    print(f"\ntour: {args.map}, {tour_m:g} m, {figures['tour']['scans']} scans over {figures['tour']['span_s']} s "
          f"({figures['tour']['file_bytes'] / 1024:.0f} KiB) generated in {time.perf_counter() - t0:.1f} s")
    if "replay" not in skip:
        r = figures["replay"] = bench_replay(tour, args.map)
        print(f"\n{'slam --replay':<22} {'scans':>6} {'median ms':>9} {'p99 ms':>7} {'wall s':>7} {'x real':>7} "
              f"{'x w/ load':>9} {'x cpu':>7} {'x proc':>7} {'ATE m':>7}  target")
        print(f"{'fast, ' + args.map:<22} {r['scans']:>6} {r['median_ms']:>9.2f} {r['p99_ms']:>7.2f} {r['wall_s']:>7.2f} "
              f"{r['x_real_time']:>7.1f} {r['x_real_time_with_load']:>9.1f} {r['x_real_time_cpu']:>7.1f} "
              f"{r['x_real_time_process_cpu']:>7.1f} {r.get('ate_rmse_m', float('nan')):>7.4f}"
              f"  >= 50x: {'met' if r['x_real_time'] >= 50 else 'MISSED'}")
    if "record" not in skip:
        r = figures["record"] = bench_record(tour, record_s, workdir)
        print(f"\nrecording: {r['rate_msgs_s']} msg/s for {r['seconds']} s -> {r['recorded']} of {r['sent']} recorded, "
              f"CPU {r['cpu_s']} s = {r['cpu_pct_one_core']} % of one core  target <= 5 %: "
              f"{'met' if r['cpu_pct_one_core'] <= 5 else 'MISSED'}")
    if "carmen" not in skip and os.path.isdir(args.carmen_dir):
        rows = figures["carmen_import"] = bench_carmen(args.carmen_dir, workdir)
        print(f"\n{'import carmen':<32} {'seconds':>8} {'scans':>6} {'odom':>6}  target <= 2 s")
        for r in rows:
            print(f"{r['log']:<32} {r['seconds']:>8.3f} {r.get('scan', 0):>6} {r.get('odom', 0):>6}  "
                  f"{'met' if r['seconds'] <= 2 else 'MISSED'}")
    print(json.dumps(figures))
    return 0
