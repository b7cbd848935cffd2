"""``lasernav bench flood``: memory of a router and a service under a flood of huge payloads.

Starts a real ``lasernav router`` and ``lasernav sim`` (which subscribes ``cmd_vel``) on
loopback, then puts ``--payload-mb`` MB payloads on ``{ns}/cmd_vel`` as fast as Zenoh takes
them for ``--seconds``, and samples both processes' resident memory (VmRSS from /proc):
before, peak, and ``--settle-s`` after the flood. Two configurations:

- ``unbounded``: Zenoh's defaults (no low-pass filter), i.e. lasernav before the bound;
- ``bounded``: lasernav's defaults (services.bus.bounded_config: Zenoh's rx
  ``max_message_size`` and a low-pass filter, both services.bus.MAX_MESSAGE_BYTES = 8 MiB).

Prints a table, then one JSON line as the very last line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--payload-mb", type=float, default=10.0, help="size of each flood payload [MB]")
    parser.add_argument("--seconds", type=float, default=8.0, help="flood duration [s]")
    parser.add_argument("--settle-s", type=float, default=3.0, help="wait after the flood before the last sample [s]")
    parser.add_argument("--only", choices=("unbounded", "bounded"), default=None, help="run one configuration")
    parser.add_argument("--log-level", default="WARNING", help=argparse.SUPPRESS)


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` [MB] (0 when gone)."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _wait_port(port: int, timeout_s: float) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            sock.settimeout(0.2)
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"router on port {port} did not start")


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def run_case(name: str, payload_mb: float, seconds: float, settle_s: float) -> dict:
    """One configuration: router + sim, flood, RSS samples. Returns the figures."""
    from schemas import Twist, keys
    from services.bus import MAX_MESSAGE_BYTES, Bus, bounded_config

    limit = None if name == "unbounded" else MAX_MESSAGE_BYTES
    tmp = tempfile.mkdtemp(prefix="lasernav-flood-")
    conf_path = os.path.join(tmp, "zenoh.json5")
    with open(conf_path, "w") as handle:
        json.dump(bounded_config(limit) if limit else {}, handle)
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    common = ["--zenoh-config", conf_path, "--no-multicast-scouting", "--log-level", "WARNING"]
    procs = []
    logs = open(os.path.join(tmp, "procs.log"), "wb")
    try:
        router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", endpoint, *common],
                                  stdout=logs, stderr=subprocess.STDOUT, env=env)
        procs.append(router)
        _wait_port(port, 20.0)
        sim = subprocess.Popen([sys.executable, "-m", "services.cli", "sim", "--mode", "client", "--connect", endpoint,
                                *common], stdout=logs, stderr=subprocess.STDOUT, env=env)
        procs.append(sim)
        import zenoh

        # the flooder is an attacker's plain Zenoh client: no lasernav filter on its side
        attacker = zenoh.Config()
        attacker.insert_json5("mode", '"client"')
        attacker.insert_json5("connect/endpoints", json.dumps([endpoint]))
        attacker.insert_json5("scouting/multicast/enabled", "false")
        with Bus(zenoh.open(attacker), "robot", "cli/flood") as bus:
            deadline = time.monotonic() + 30.0
            while "sim" not in bus.alive_services(0.5):
                if time.monotonic() > deadline or sim.poll() is not None:
                    raise RuntimeError(f"sim did not come up (log: {logs.name})")
            time.sleep(1.0)
            before = {"router": rss_mb(router.pid), "sim": rss_mb(sim.pid)}
            peak = dict(before)
            stop = threading.Event()

            def sample() -> None:
                while not stop.is_set():
                    for key, proc in (("router", router), ("sim", sim)):
                        peak[key] = max(peak[key], rss_mb(proc.pid))
                    stop.wait(0.05)

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            junk = os.urandom(int(payload_mb * 1e6))
            sent = 0
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                bus.publish(keys.CMD_VEL, junk)
                sent += 1
            time.sleep(settle_s)
            stop.set()
            sampler.join()
            after = {"router": rss_mb(router.pid), "sim": rss_mb(sim.pid)}
            # still serving: a valid Twist is accepted afterwards
            bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.0, vy=0.0, wz=0.0, source="bench"))
            alive = "sim" in bus.alive_services(2.0) and router.poll() is None and sim.poll() is None
        return {"case": name, "limit_mb": None if limit is None else limit / 1048576, "sent": sent, "payload_mb": payload_mb,
                "router_before_mb": round(before["router"], 1), "router_peak_mb": round(peak["router"], 1),
                "router_after_mb": round(after["router"], 1), "sim_before_mb": round(before["sim"], 1),
                "sim_peak_mb": round(peak["sim"], 1), "sim_after_mb": round(after["sim"], 1), "alive": alive}
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        logs.close()
        shutil.rmtree(tmp, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    cases = [args.only] if args.only else ["unbounded", "bounded"]
    rows = [run_case(name, args.payload_mb, args.seconds, args.settle_s) for name in cases]
    print(f"flood: {args.payload_mb:g} MB payloads on cmd_vel for {args.seconds:g} s (router + sim, loopback)")
    print(f"{'case':<10} {'limit MB':>8} {'sent':>5} {'router MB before/peak/after':>28} {'sim MB before/peak/after':>26} alive")
    for r in rows:
        print(f"{r['case']:<10} {r['limit_mb'] or 'none':>8} {r['sent']:>5} "
              f"{r['router_before_mb']:>9.1f}/{r['router_peak_mb']:>7.1f}/{r['router_after_mb']:>7.1f}   "
              f"{r['sim_before_mb']:>8.1f}/{r['sim_peak_mb']:>7.1f}/{r['sim_after_mb']:>7.1f}  {r['alive']}")
    print(json.dumps({"bench": "flood", "cases": rows}))
    return 0
