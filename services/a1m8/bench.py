"""`lasernav bench a1m8`: decode throughput vs the device's rate, and the driver's resident memory.

1. Decode: emulated byte streams (EmulatedDevice, a synthetic 580-sample revolution at 7 Hz) are
   fed to ScanStreamDecoder + RevolutionAssembler in 4 KiB reads, as the driver does; reported in
   samples/s and as a multiple of the A1M8's top rate of 8000 samples/s (target >= 100x), for a
   clean stream and for one with 1 % of packets preceded by garbage and 1 % truncated.
2. Memory: a real `lasernav a1m8` process reads `lasernav a1m8-emulator` over a pseudo-terminal
   (peer mode, no router) for a few seconds; its peak resident set (VmHWM) is reported
   (target <= 120 MB).
3. Clean data: every published sample of faulty emulated streams (garbage, lost and truncated
   packets at 2 % and 5 %) compared with the emulated truth at its angle (target: 0 more than 0.3 m off).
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


def fault_accuracy(mode: str, garbage_rate: float, drop_rate: float, seconds: float = 20.0, seed: int = 1) -> dict:
    """Decode an emulated stream with faults as the driver does (decoder, revolutions, the driver's
    clean_revolution) and compare every published sample with the emulated one at its angle.

    The scene is the worst case: independent random distances at every angle (580 per turn), so
    a sample placed at the wrong angle or with a corrupt distance shows. Returns counts of samples
    published, more than 0.3 m off, worst error [mm], scans out of angle order, dropped samples."""
    from .driver import DriverOptions, clean_revolution
    dev = EmulatedDevice(_source, EmulatorOptions(garbage_rate=garbage_rate, drop_rate=drop_rate, seed=seed))
    cmd = express_scan_request() if mode == "express" else build_request(Cmd.SCAN)
    data = dev.receive(cmd, 0.0) + dev.poll(seconds)
    truth_deg, truth_mm, _ = _source()
    if mode == "standard":
        truth_deg, truth_mm = truth_deg[::dev.options.standard_decimation], truth_mm[::dev.options.standard_decimation]
    dec, asm, options = ScanStreamDecoder(mode), RevolutionAssembler(), DriverOptions(scan_mode=mode)
    out = {"samples": 0, "off": 0, "off_scans": 0, "worst_mm": 0.0, "disordered_scans": 0, "scans": 0,
           "dropped": 0}
    for i in range(0, len(data), READ_BYTES):
        for rev in asm.push(dec.feed(data[i:i + READ_BYTES]), float(i)):
            nodes, dropped = clean_revolution(rev.nodes, mode, options)
            out["dropped"] += dropped
            deg, mm = nodes.angles_deg(), nodes.dist_mm()
            gap = np.abs((deg[:, None] - truth_deg[None, :] + 180.0) % 360.0 - 180.0)
            err = np.abs(mm - truth_mm[np.argmin(gap, axis=1)])[mm > 0]
            off = int((err > OFF_LIMIT_MM).sum())
            out["scans"] += 1
            out["samples"] += int(err.size)
            out["off"] += off
            out["off_scans"] += int(off > 0)
            out["worst_mm"] = max(out["worst_mm"], float(err.max()) if err.size else 0.0)
            out["disordered_scans"] += int(bool((np.diff(deg) < 0).any()))
    out["dropped"] += dec.dropped_samples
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stream-seconds", type=float, default=30.0, help="device time of each test stream [s]")
    parser.add_argument("--fault-rate", type=float, default=0.01,
                        help="chance per packet of garbage before it, and of truncation, in the faulty streams")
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
    print(f"\npublished samples more than {OFF_LIMIT_MM / 1000:.1f} m off under emulated faults "
          f"({args.stream_seconds:.0f} s each; random distance at every angle):")
    print(f"{'stream':<30}{'scans':>7}{'samples':>9}{'off':>6}{'worst mm':>10}{'disordered':>12}{'dropped':>9}")
    for mode in ("express", "standard"):
        for kind in ("garbage", "drop", "both"):
            for rate in FAULT_RATES:
                g = rate if kind in ("garbage", "both") else 0.0
                d = rate if kind in ("drop", "both") else 0.0
                r = fault_accuracy(mode, g, d, args.stream_seconds)
                name = f"{mode}+{kind}{rate:g}"
                results[f"accuracy_{name}"] = r
                print(f"{name:<30}{r['scans']:>7}{r['samples']:>9}{r['off']:>6}{r['worst_mm']:>10.0f}"
                      f"{r['disordered_scans']:>12}{r['dropped']:>9}")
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
    if "driver_memory" in results and "peak_rss_mb" in results["driver_memory"]:
        results["meets_memory_target"] = results["driver_memory"]["peak_rss_mb"] <= TARGET_RSS_MB
    print(json.dumps(results, sort_keys=True))
    return 0
