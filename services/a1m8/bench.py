"""`lasernav bench a1m8`: decode throughput vs the device's rate, and the driver's resident memory.

1. Decode: emulated byte streams (EmulatedDevice, a synthetic 580-sample revolution at 7 Hz) are
   fed to ScanStreamDecoder + RevolutionAssembler in 4 KiB reads, as the driver does; reported in
   samples/s and as a multiple of the A1M8's top rate of 8000 samples/s (target >= 100x), for a
   clean stream and for one with 1 % of packets preceded by garbage and 1 % truncated.
2. Memory: a real `lasernav a1m8` process reads `lasernav a1m8-emulator` over a pseudo-terminal
   (peer mode, no router) for a few seconds; its peak resident set (VmHWM) is reported
   (target <= 120 MB).
3. Clean data: every published sample of faulty emulated streams (garbage, lost and truncated
   packets at 2 % and 5 %, and a clean one) compared with the emulated truth at its angle (target: 0
   more than 0.3 m off), in two scenes: a robot moving through the bundled complex map, and a still
   lidar facing a random distance at every angle (no real room; the worst case for the scene check).
The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from .emulator import EmulatedDevice, EmulatorOptions
from .protocol import Cmd, build_request, express_scan_request
from .stream import RevolutionAssembler, ScanStreamDecoder

DEVICE_RATE_HZ = 8000.0  # A1M8 top sample rate [samples/s]
TARGET_X = 100.0
TARGET_RSS_MB = 120.0
READ_BYTES = 4096


def _source():
    n = 580
    deg = (np.arange(n) + 0.5) * (360.0 / n)
    rng = np.random.default_rng(0)
    dist = rng.uniform(150.0, 8000.0, n)
    return deg, dist, np.full(n, 188, np.uint8)


def stream_bytes(mode: str, seconds: float, faults: float) -> bytes:
    dev = EmulatedDevice(_source, EmulatorOptions(garbage_rate=faults, drop_rate=faults, seed=1))
    cmd = express_scan_request() if mode == "express" else build_request(Cmd.SCAN)
    return dev.receive(cmd, 0.0) + dev.poll(seconds)


def decode_throughput(data: bytes, mode: str, repeats: int = 3) -> dict:
    best = None
    for _ in range(repeats):
        dec = ScanStreamDecoder(mode)
        asm = RevolutionAssembler()
        samples = revs = 0
        t0 = time.perf_counter()
        for i in range(0, len(data), READ_BYTES):
            nodes = dec.feed(data[i:i + READ_BYTES])
            samples += len(nodes)
            revs += len(asm.push(nodes, float(i)))
        dt = time.perf_counter() - t0
        if best is None or dt < best[0]:
            best = (dt, samples, revs, dec.bad_bytes)
    dt, samples, revs, bad = best
    rate = samples / dt if dt > 0 else float("inf")
    return {"samples": samples, "revolutions": revs, "bad_bytes": bad, "seconds": dt, "samples_per_s": rate,
            "x_device": rate / DEVICE_RATE_HZ}


FAULT_RATES = (0.02, 0.05)
OFF_LIMIT_MM = 300.0  # a published sample farther than this from the truth at its angle is corrupt
SCENES = ("room", "random")
ROOM_MAP = "complex"  # bundled map with thin posts (0.1-0.2 m) and boxes: single-sample objects occur
ROOM_SPEED_MPS = 0.5  # the moving robot of the room scene: the simulator's speed limit ...
ROOM_ORBIT_M = 1.0  # ... on a circle of this radius around the map's most open point ...
ROOM_YAW_WOBBLE = (0.6, 2.0)  # ... heading along it plus 0.6 rad x sin(2 t): yaw rate up to 1.7 rad/s


def room_source(rate_hz: float = 7.0, seed: int = 0, map_name: str = ROOM_MAP):
    """A moving robot's revolutions as the emulator casts them on a bundled map (the simulator's
    scan model: +-0.2 step angle jitter, range noise, no return beyond 8 m; samples at a constant
    rate, emulator.ConstantRateAngles), and the list every emulated revolution is appended to as
    (device deg, mm): the truth to compare with."""
    import cv2

    from services.maps.map_io import load_map, resolve_map_argument

    from .emulator import map_source

    grid = load_map(resolve_map_argument(map_name))
    free = grid.free.astype(np.uint8)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = 0
    row, col = np.unravel_index(int(np.argmax(cv2.distanceTransform(free, cv2.DIST_L2, 5))), free.shape)
    cx, cy = grid.pixel_to_world(row, col)
    turns = [0]

    def pose() -> tuple[float, float, float]:
        t = turns[0] / rate_hz
        turns[0] += 1
        w = ROOM_SPEED_MPS / ROOM_ORBIT_M
        amp, freq = ROOM_YAW_WOBBLE
        return (cx + ROOM_ORBIT_M * np.cos(w * t), cy + ROOM_ORBIT_M * np.sin(w * t),
                w * t + np.pi / 2 + amp * np.sin(freq * t))

    return _recording_truth(map_source(grid, pose, rate_hz, seed))


def _recording_truth(cast):
    """(source, truth): ``source()`` returns ``cast()``'s (deg, mm, quality) revolution and appends its
    (deg, mm) to ``truth``, the emulated revolutions to compare the driver's output with."""
    truth: list[tuple[np.ndarray, np.ndarray]] = []

    def source():
        deg, mm, quality = cast()
        truth.append((deg, mm))
        return deg, mm, quality

    return source, truth


def _errors(deg: np.ndarray, mm: np.ndarray, turn: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """|published - emulated| [mm] of each sample against the emulated turn's sample nearest in angle."""
    tdeg, tmm = turn  # tdeg increasing in [0, 360)
    j = np.searchsorted(tdeg, deg) % tdeg.size
    i = (j - 1) % tdeg.size
    near = np.where(np.abs((tdeg[j] - deg + 180.0) % 360.0 - 180.0) <= np.abs((tdeg[i] - deg + 180.0) % 360.0 - 180.0),
                    j, i)
    return np.abs(mm - tmm[near])


def fault_accuracy(mode: str, garbage_rate: float, drop_rate: float, seconds: float = 20.0, seed: int = 1,
                   scene: str = "room", scene_check: bool = True) -> dict:
    """Decode an emulated stream with faults as the driver does (decoder, revolutions, the driver's
    revolution cleaning) and compare every published sample with the emulated one at its angle.

    ``scene``: "room" - a robot moving at 0.5 m/s and turning at up to 1.7 rad/s on the bundled
    ``complex`` map (room_source); "random" - a still lidar in a scene that no room has: an
    independent random distance at every angle (580 per turn, the same every turn), where a
    sample placed at the wrong angle or with a corrupt distance always shows and no neighbour can
    vouch for another. Each published revolution is compared with the emulated revolution it
    came from. Returns counts of samples published, more than 0.3 m off, worst error [mm], scans
    out of angle order, dropped samples (decoded but not published)."""
    from .driver import DriverOptions, RevolutionCleaner
    if scene not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
    source, truth = room_source(seed=seed) if scene == "room" else _recording_truth(_source)
    dev = EmulatedDevice(source, EmulatorOptions(garbage_rate=garbage_rate, drop_rate=drop_rate, seed=seed))
    cmd = express_scan_request() if mode == "express" else build_request(Cmd.SCAN)
    data = dev.receive(cmd, 0.0) + dev.poll(seconds)
    step = dev.options.standard_decimation if mode == "standard" else 1
    truth = [(deg[::step], mm[::step]) for deg, mm in truth]
    byte_s = seconds / max(len(data), 1)  # arrival time of a byte: the stream spread evenly over its duration
    dec, asm = ScanStreamDecoder(mode), RevolutionAssembler()
    cleaner = RevolutionCleaner(mode, DriverOptions(scan_mode=mode, scene_check=scene_check))
    out = {"samples": 0, "off": 0, "off_scans": 0, "worst_mm": 0.0, "disordered_scans": 0, "scans": 0,
           "dropped": 0}
    k = 0  # emulated revolution the next published one is expected to come from
    for i in range(0, len(data), READ_BYTES):
        chunk = data[i:i + READ_BYTES]
        for rev in asm.push(dec.feed(chunk), (i + len(chunk)) * byte_s):
            nodes, dropped = cleaner.clean(rev)
            out["dropped"] += dropped
            deg, mm = nodes.angles_deg(), nodes.dist_mm()
            best = None
            for j in range(max(k - 2, 0), min(k + 3, len(truth))):  # a lost start flag or short turn shifts it
                e = _errors(deg, mm, truth[j])[mm > 0]
                score = float(np.median(e)) if e.size else 0.0
                if best is None or score < best[0]:
                    best = (score, j)
            k = best[1]
            err = _errors(deg, mm, truth[k])
            # a sample within 1/8 deg of 0 deg may be published in the turn next to the one it was
            # measured in (the express angle resolution): near the wrap, the neighbours' truth counts too
            wrap = np.minimum(deg, 360.0 - deg) < 1.0
            for j in (k - 1, k + 1):
                if wrap.any() and 0 <= j < len(truth):
                    err[wrap] = np.minimum(err[wrap], _errors(deg, mm, truth[j])[wrap])
            err = err[mm > 0]
            k += 1
            off = int((err > OFF_LIMIT_MM).sum())
            out["scans"] += 1
            out["samples"] += int(err.size)
            out["off"] += off
            out["off_scans"] += int(off > 0)
            out["worst_mm"] = max(out["worst_mm"], float(err.max()) if err.size else 0.0)
            out["disordered_scans"] += int(bool((np.diff(deg) < 0).any()))
    out["dropped"] += dec.dropped_samples
    out["dropped_scene"] = cleaner.unexplained
    return out


def _rss_kb(pid: int) -> tuple[int, int]:
    try:
        with open(f"/proc/{pid}/status") as fh:
            text = fh.read()
    except OSError:
        return 0, 0
    rss = re.search(r"VmRSS:\s+(\d+)", text)
    hwm = re.search(r"VmHWM:\s+(\d+)", text)
    return (int(rss.group(1)) if rss else 0), (int(hwm.group(1)) if hwm else 0)


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s]."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def driver_memory(seconds: float, mode: str) -> dict:
    """Run emulator + driver processes; the driver's resident memory while scanning [MB]."""
    base = [sys.executable, "-m", "services.cli"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    emu = subprocess.Popen(base + ["a1m8-emulator", "--log-level", "WARNING"], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, env=env)
    driver = None
    try:
        port = emu.stdout.readline().strip()
        if not port:
            return {"error": "emulator did not start"}
        log_file = tempfile.TemporaryFile(mode="w+")
        driver = subprocess.Popen(base + ["a1m8", "--port", port, "--scan-mode", mode, "--mode", "peer",
                                          "--no-multicast-scouting", "--listen", "tcp/127.0.0.1:0"],
                                  stdout=subprocess.DEVNULL, stderr=log_file, text=True, env=env)
        end = time.monotonic() + 20.0
        log = ""
        while "connected to" not in log and time.monotonic() < end and driver.poll() is None:
            time.sleep(0.1)
            log_file.seek(0)
            log = log_file.read()
        if "connected to" not in log:
            last = log.strip().splitlines()[-1] if log.strip() else "no output"
            return {"error": f"driver did not connect ({last})"}
        samples = []
        cpu0, t0 = _cpu_s(driver.pid), time.monotonic()
        t_end = t0 + seconds
        while time.monotonic() < t_end:
            samples.append(_rss_kb(driver.pid)[0])
            time.sleep(0.2)
        cpu = (_cpu_s(driver.pid) - cpu0) / max(time.monotonic() - t0, 1e-9)
        rss, hwm = _rss_kb(driver.pid)
        return {"rss_mb": max(samples + [rss]) / 1024.0, "peak_rss_mb": hwm / 1024.0, "seconds": seconds,
                "cpu_percent": 100.0 * cpu}
    finally:
        for proc in (driver, emu):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in str(text).split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stream-seconds", type=float, default=30.0, help="device time of each test stream [s]")
    parser.add_argument("--fault-rate", type=float, default=0.01,
                        help="chance per packet of garbage before it, and of truncation, in the faulty streams")
    parser.add_argument("--seeds", default="1", help="fault seeds of the clean-data streams: N, N-M or N,M,...")
    parser.add_argument("--rss-seconds", type=float, default=5.0, help="how long the driver's memory is sampled [s]")
    parser.add_argument("--no-rss", action="store_true", help="skip the driver-process memory measurement")
    parser.add_argument("--log-level", default="WARNING", help="logging level")


def run(args: argparse.Namespace) -> int:
    results: dict = {"bench": "a1m8", "machine": f"{platform.machine()} {os.cpu_count()} cpus, "
                     f"python {platform.python_version()}", "device_samples_per_s": DEVICE_RATE_HZ}
    rows = []
    for mode in ("express", "standard"):
        for faults in (0.0, args.fault_rate):
            data = stream_bytes(mode, args.stream_seconds, faults)
            r = decode_throughput(data, mode)
            name = f"{mode}{'' if faults == 0 else f'+faults{faults:g}'}"
            results[f"decode_{name}"] = r
            rows.append((name, len(data), r["samples"], r["samples_per_s"], r["x_device"], r["bad_bytes"]))
    print(f"{'stream':<24}{'bytes':>10}{'samples':>10}{'samples/s':>14}{'x 8000/s':>10}{'bad bytes':>11}")
    for name, nbytes, samples, rate, x, bad in rows:
        flag = "" if x >= TARGET_X or "faults" in name else "  (below 100x target)"
        print(f"{name:<24}{nbytes:>10}{samples:>10}{rate:>14.0f}{x:>10.0f}{bad:>11}{flag}")
    seeds = _seeds(args.seeds)
    print(f"\npublished samples more than {OFF_LIMIT_MM / 1000:.1f} m off under emulated faults "
          f"({args.stream_seconds:.0f} s each, seeds {args.seeds}; room: a robot moving on the {ROOM_MAP} map, "
          f"random: a random distance at every angle):")
    print(f"{'stream':<34}{'scans':>7}{'samples':>9}{'off':>6}{'worst mm':>10}{'disordered':>12}{'dropped %':>11}"
          f"{'scene %':>9}")
    for scene in SCENES:
        for mode in ("express", "standard"):
            for kind in ("clean", "garbage", "drop", "both"):
                for rate in ((0.0,) if kind == "clean" else FAULT_RATES):
                    g = rate if kind in ("garbage", "both") else 0.0
                    d = rate if kind in ("drop", "both") else 0.0
                    runs = [fault_accuracy(mode, g, d, args.stream_seconds, seed=seed, scene=scene) for seed in seeds]
                    r = {key: sum(x[key] for x in runs) for key in ("scans", "samples", "off", "disordered_scans",
                                                                      "dropped", "dropped_scene")}
                    r["worst_mm"] = max(x["worst_mm"] for x in runs)
                    r["off_per_seed"] = [x["off"] for x in runs]
                    name = f"{scene}/{mode}+{kind}{'' if kind == 'clean' else f'{rate:g}'}"
                    results[f"accuracy_{name}"] = r
                    decoded = max(r["samples"] + r["dropped"], 1)
                    print(f"{name:<34}{r['scans']:>7}{r['samples']:>9}{r['off']:>6}{r['worst_mm']:>10.0f}"
                          f"{r['disordered_scans']:>12}{100.0 * r['dropped'] / decoded:>11.2f}"
                          f"{100.0 * r['dropped_scene'] / decoded:>9.2f}")
    if not args.no_rss:
        mem = driver_memory(args.rss_seconds, "express")
        results["driver_memory"] = mem
        if "error" in mem:
            print(f"driver memory: {mem['error']}")
        else:
            print(f"driver process (express scan, {mem['seconds']:.0f} s): resident {mem['rss_mb']:.1f} MB, "
                  f"peak {mem['peak_rss_mb']:.1f} MB (target <= {TARGET_RSS_MB:.0f} MB), "
                  f"CPU {mem['cpu_percent']:.1f} % of one core")
    clean = min(results["decode_express"]["x_device"], results["decode_standard"]["x_device"])
    results["min_clean_x_device"] = clean
    results["meets_decode_target"] = clean >= TARGET_X
    results["off_samples_total"] = sum(v["off"] for k, v in results.items() if k.startswith("accuracy_"))
    results["off_samples_room"] = sum(v["off"] for k, v in results.items() if k.startswith("accuracy_room/"))
    if "driver_memory" in results and "peak_rss_mb" in results["driver_memory"]:
        results["meets_memory_target"] = results["driver_memory"]["peak_rss_mb"] <= TARGET_RSS_MB
    print(json.dumps(results, sort_keys=True))
    return 0
