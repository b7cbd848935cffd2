"""``lasernav bench safety``: the safety layer's targets.

    lasernav bench safety            # 50 false-map runs + real-process timings (~2 min on 2 cores)
    lasernav bench safety --quick    # 10 runs, fewer repeats

1. False map (closed loop, offline, sim time): simulator core (World, A1M8 scan model) +
   planner core (Navigator) fed a FALSE map whose wall across the room is erased, its own
   obstacle stop off (a planner bug) and the true pose + SafetyCore on the simulated scans
   (``Scan.from_polar`` -> ``to_polar``, as on the bus), the base obeying the safety output.
   Random start, heading, speed limit and kinematics per run (seeded). Figures: collisions
   (the simulator's count of blocked moves); at the first stop, the travel left along the last
   motion before the footprint touches the wall (what the stop zone measures) vs the
   configured stop distance, and the perpendicular footprint-wall gap.
2. Real processes on a real router (``lasernav router``, ``sim``, ``safety``):
   - stale scan: the simulator's scan rate patched to 0.1 Hz while driving: time from the last
     scan's arrival to a truth velocity of zero;
   - stale pose: a pose relay (sim/truth -> pose at 7 Hz, a stand-in for SLAM) stops while
     a planner source drives: time from the last pose to zero velocity;
   - SLAM paused: the issue's case with real ``slam`` + ``planner`` processes: SLAM SIGSTOPped
     while navigating; time from its last pose to zero velocity and the distance driven;
   - cut link: sim + safety on a "Pi" router, the command source on a "laptop" router
     connected to it; the laptop router is SIGKILLed: time from the kill to zero velocity vs
     the deadman time (source timeout + braking at the decel limit);
   - latency: commands on cmd_vel/teleop -> cmd_vel out of the safety layer, vs the same
     publisher's direct put to a subscriber (both through the real router): added median.
The last line is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

TARGET_STOP_TOL_M = 0.05
TARGET_STALE_S = 0.3
TARGET_LATENCY_MS = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="10 false-map runs, 2 repeats of each timing")
    parser.add_argument("--runs", type=int, default=50, help="false-map closed-loop runs")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of each real-process timing")
    parser.add_argument("--no-processes", action="store_true", help="only the offline false-map runs")
    parser.add_argument("--no-false-map", action="store_true", help="only the real-process timings")
    parser.add_argument("--seed", type=int, default=1, help="random seed of the runs")
    parser.add_argument("--log-level", default="WARNING", help="log level")


# --------------------------------------------------------------------------- 1. false map, offline

def room_maps(width_m: float = 10.0, height_m: float = 8.0, wall_y_m: float = 4.0, res: float = 0.05):
    """A walled room with a wall across it at ``wall_y_m`` (0.2 m thick): (true, false) MapImages."""
    from services.maps.map_io import MapImage

    h, w = int(round(height_m / res)), int(round(width_m / res))
    occ = np.zeros((h, w), dtype=bool)
    occ[:4, :] = occ[-4:, :] = True
    occ[:, :4] = occ[:, -4:] = True
    false = occ.copy()
    r0 = int(round((wall_y_m - 0.1) / res))
    occ[r0:r0 + 4, :] = True
    unknown = np.zeros_like(occ)
    return (MapImage(occupied=occ, unknown=unknown, resolution=res, name="room-wall"),
            MapImage(occupied=false, unknown=unknown.copy(), resolution=res, name="room-false"))


def false_map_run(seed: int, true_map, false_map, safety_options, wall_face_y: float, max_s: float = 25.0) -> dict:
    """One closed-loop run; returns collisions, the rest gap at the first stop and timings."""
    from schemas import Scan
    from services.planner.follower import FollowerOptions
    from services.planner.navigator import Navigator, NavigatorOptions
    from services.safety.core import SafetyCore
    from services.sim.world import SimOptions, World

    rng = np.random.default_rng(seed)
    kinematics = "omni" if seed % 2 == 0 else "diff"
    start = (float(rng.uniform(2.0, 8.0)), float(rng.uniform(1.0, 2.6)), float(rng.uniform(-math.pi, math.pi)))
    goal = (float(rng.uniform(2.0, 8.0)), 6.5)
    speed = float(rng.uniform(0.2, 0.5))
    world = World(true_map, start, SimOptions(kinematics=kinematics), seed=seed)
    nav = Navigator(NavigatorOptions(follower=FollowerOptions(kinematics=kinematics, max_speed_mps=speed),
                                     stop_distance_m=0.0, blocked_timeout_s=8.0, map_margin_m=0.0))
    grid = false_map.to_occupancy_grid()
    nav.set_map(grid.data, grid.resolution, grid.origin_x, grid.origin_y, 0.0)
    nav.set_goal(*goal, 0.0)
    core = SafetyCore(safety_options)
    radius = safety_options.monitor.radius_m
    t = 0.0
    dt = 1.0 / 60.0
    next_scan = next_nav = next_safety = 0.0
    rest_gap = rest_travel = None
    heading = None  # map-frame direction of the last translation the base was commanded [rad]
    still_since = None
    min_gap = math.inf
    stops = 0
    while t < max_s:
        x, y, th = world.pose
        events = []
        if t >= next_scan:
            angles, ranges, _q = world.scan()
            scan = Scan.from_polar(angles, ranges, stamp=t)
            a, r = scan.to_polar(range_min_m=0.05)
            core.on_scan(a, r, t)
            next_scan += 1.0 / 7.0
            events.append("scan")
        if t >= next_nav:
            nav.set_pose(x, y, th, t)
            out = nav.update(t)
            if out.cmd is not None:
                core.on_command("planner", *out.cmd, t)
                events.append("cmd")
            next_nav += 1.0 / 15.0
        if events or t >= next_safety:  # the service steps on each input and at 20 Hz
            result = core.step(t)
            if result.cmd is not None:
                world.command(*result.cmd, now_s=t)
                if result.cmd[0] or result.cmd[1]:
                    heading = th + math.atan2(result.cmd[1], result.cmd[0])
            if t >= next_safety:
                next_safety += 1.0 / 20.0
            stops += result.status.state == "stopped"
        world.step(dt)
        t += dt
        x, y, _ = world.pose
        gap = world.clearance_m(x, y) - radius
        min_gap = min(min_gap, gap)
        vx, vy, wz = world.velocity
        if math.hypot(vx, vy) < 1e-9 and y > start[1] + 0.2:
            still_since = t if still_since is None else still_since
            if rest_gap is None and t - still_since >= 0.5 and core.stops > 0:
                rest_gap = wall_face_y - y - radius
                # travel left along the last motion before the disc touches the wall (the stop
                # zone is measured along the motion: an oblique approach ends nearer in y)
                s = math.sin(heading) if heading is not None else 0.0
                rest_travel = rest_gap / s if s > 0.05 else math.inf
                max_s = min(max_s, t + 4.0)  # then 4 s of the planner pushing: still no collision?
        else:
            still_since = None
    return {"seed": seed, "kinematics": kinematics, "speed_mps": speed, "collisions": world.collisions,
            "rest_gap_m": rest_gap, "rest_travel_m": rest_travel, "min_gap_m": min_gap, "nav_state": nav.state}


def bench_false_map(runs: int, seed: int) -> dict:
    from services.safety.core import SafetyOptions

    options = SafetyOptions()
    true_map, false_map = room_maps()
    wall_face_y = 3.9
    results = [false_map_run(seed * 1000 + i, true_map, false_map, options, wall_face_y) for i in range(runs)]
    gaps = [r["rest_gap_m"] for r in results if r["rest_gap_m"] is not None]
    travels = [r["rest_travel_m"] for r in results if r["rest_travel_m"] is not None]
    errs = [abs(g - options.monitor.stop_distance_m) for g in travels]
    return {"runs": runs, "collisions": sum(r["collisions"] for r in results),
            "stopped_runs": len(gaps), "stop_distance_m": options.monitor.stop_distance_m,
            "rest_gap_median_m": statistics.median(gaps) if gaps else None,
            "rest_gap_min_m": min(gaps) if gaps else None, "rest_gap_max_m": max(gaps) if gaps else None,
            "rest_travel_median_m": statistics.median(travels) if travels else None,
            "rest_travel_min_m": min(travels) if travels else None,
            "rest_travel_max_m": max(travels) if travels else None,
            "stop_error_max_m": max(errs) if errs else None,
            "min_gap_m": min(r["min_gap_m"] for r in results)}


# --------------------------------------------------------------------------- 2. real processes

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Procs:
    """lasernav child processes (logs to DEVNULL unless failing matters); stopped in reverse."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []
        env = dict(os.environ)
        repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.env = {k: v for k, v in env.items() if not k.startswith("LASERNAV_")}

    def start(self, *argv: str) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-m", "services.cli", *argv, "--log-level", "WARNING"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                             env=self.env)
        self.procs.append(p)
        return p

    def router(self, port: int, *extra: str) -> subprocess.Popen:
        p = self.start("router", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", *extra)
        deadline = time.monotonic() + 15.0
        while not _port_open(port):
            if time.monotonic() > deadline or p.poll() is not None:
                raise RuntimeError("router did not start")
            time.sleep(0.05)
        return p

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(8)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def _bus(port: int, name: str):
    from services.bus import Bus

    args = argparse.Namespace(mode="client", connect=[f"tcp/127.0.0.1:{port}"], listen=None, namespace="robot",
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=10.0)
    return Bus.open(args, name)


@contextlib.contextmanager
def sim_safety_stack(*more: tuple[str, ...], wait_s: float = 30.0):
    """A real router + sim (generic map, start 2,2,0) + safety, plus ``more`` services given as argv
    tuples (each gets the client flags), and a bench bus with its Truths. Yields
    (bus, truths, started) where ``started`` maps each extra service to its process; stops
    everything on exit."""
    procs = Procs()
    port = _free_port()
    bus = None
    try:
        procs.router(port)
        common = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"]
        procs.start("sim", "--map", "generic", "--start", "2,2,0", *common)
        procs.start("safety", *common)
        started = {argv[0]: procs.start(*argv, *common) for argv in more}
        bus = _bus(port, "bench")
        truths = Truths(bus)
        names = {"sim", "safety", *started}
        _wait(lambda: names <= bus.alive_services(0.5), wait_s, " and ".join(sorted(names)))
        yield bus, truths, started
    finally:
        if bus is not None:
            bus.close()
        procs.stop_all()


class Truths:
    """Arrival times (monotonic) of sim/truth speeds."""

    def __init__(self, bus) -> None:
        from schemas import Truth, keys

        self.lock = threading.Lock()
        self.items: list[tuple[float, float]] = []
        bus.subscribe(keys.SIM_TRUTH, Truth, self._on)

    def _on(self, t) -> None:
        with self.lock:
            self.items.append((time.monotonic(), math.hypot(t.vx, t.vy)))

    def speed(self) -> float:
        with self.lock:
            return self.items[-1][1] if self.items else 0.0

    def first_still_after(self, t0: float, timeout_s: float = 5.0) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                for t, v in self.items:
                    if t >= t0 and v < 1e-6:
                        return t
            time.sleep(0.01)
        return None


def _wait(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.02)


class Driver:
    """Publishes a Twist on cmd_vel/{source} at 20 Hz while ``on``."""

    def __init__(self, bus, source: str, vx: float) -> None:
        self.bus, self.source, self.vx = bus, source, vx
        self.on = threading.Event()
        self.done = threading.Event()
        self.last_sent = 0.0  # monotonic time of the last put [s]
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        from schemas import Twist, keys

        while not self.done.is_set():
            if self.on.is_set():
                try:
                    self.bus.publish(keys.cmd_vel_source_key(self.source), Twist(time.time(), self.vx, 0.0, 0.0,
                                                                                 self.source))
                    self.last_sent = time.monotonic()
                except Exception:  # the router was killed under us
                    pass
            self.done.wait(0.05)


def _teleport(bus, y: float) -> None:
    bus.get("sim/pose", json.dumps({"x": 2.0, "y": y, "theta": 0.0}).encode())


def bench_stale_scan(repeats: int) -> dict:
    from schemas import keys

    times = []
    with sim_safety_stack() as (bus, truths, _started):
        scans: list[float] = []
        bus.subscribe_raw(keys.SCAN, lambda _p: scans.append(time.monotonic()))
        drive = Driver(bus, "teleop", 0.25)
        for _ in range(repeats):
            bus.get("sim/config", json.dumps({"rate_hz": 7.0}).encode())
            _teleport(bus, 2.0)
            drive.on.set()
            _wait(lambda: truths.speed() > 0.2, 15.0, "driving")
            time.sleep(0.5)
            bus.get("sim/config", json.dumps({"rate_hz": 0.1}).encode())
            time.sleep(0.6)
            last_scan = max(scans)
            t_still = truths.first_still_after(last_scan)
            drive.on.clear()
            if t_still is not None:
                times.append(t_still - last_scan)
        drive.done.set()
    return {"repeats": repeats, "median_s": statistics.median(times) if times else None,
            "max_s": max(times) if times else None}


def bench_stale_pose(repeats: int) -> dict:
    from schemas import Pose, Truth, keys

    times = []
    with sim_safety_stack() as (bus, truths, _started):
        relay_on = threading.Event()
        poses: list[float] = []
        last_relay = [0.0]

        def relay(t) -> None:  # a stand-in for SLAM: the true pose at 7 Hz on {ns}/pose
            now = time.monotonic()
            if relay_on.is_set() and now - last_relay[0] >= 1.0 / 7.0:
                last_relay[0] = now
                bus.publish(keys.POSE, Pose(stamp=t.stamp, seq=len(poses), x=t.x, y=t.y, theta=t.theta, score=1.0))
                poses.append(now)

        bus.subscribe(keys.SIM_TRUTH, Truth, relay)
        drive = Driver(bus, "planner", 0.25)
        for _ in range(repeats):
            _teleport(bus, 2.0)
            relay_on.set()
            drive.on.set()
            _wait(lambda: truths.speed() > 0.2, 15.0, "driving")
            time.sleep(0.5)
            relay_on.clear()  # SLAM stops (SIGSTOP)
            time.sleep(0.8)
            t_still = truths.first_still_after(poses[-1])
            drive.on.clear()
            if t_still is not None:
                times.append(t_still - poses[-1])
            time.sleep(0.6)
        drive.done.set()
    return {"repeats": repeats, "median_s": statistics.median(times) if times else None,
            "max_s": max(times) if times else None}


def bench_slam_paused(repeats: int) -> dict:
    """The issue's own case: real SLAM paused (SIGSTOP) while the real planner drives on its pose."""
    from schemas import Goal, Pose, Truth, keys

    times, driven = [], []
    with sim_safety_stack(("slam", "--initial-pose", "2,2,0"), ("planner",), wait_s=90.0) as (bus, truths, started):
        slam = started["slam"]
        poses: list[tuple[float, float, float]] = []  # (arrival, x, y) of SLAM poses
        last_truth: list = [None]
        bus.subscribe(keys.POSE, Pose, lambda p: poses.append((time.monotonic(), p.x, p.y)))
        bus.subscribe(keys.SIM_TRUTH, Truth, lambda t: last_truth.__setitem__(0, (time.monotonic(), t)))
        _wait(lambda: len(poses) > 5, 60.0, "SLAM poses")
        goals = [(16.0, 2.0), (2.0, 2.0)]  # back and forth along the generic map's bottom corridor
        for k in range(repeats):
            bus.publish(keys.GOAL, Goal(*goals[k % 2]))
            _wait(lambda: truths.speed() > 0.2, 30.0, "the planner driving")
            time.sleep(0.5)
            os.kill(slam.pid, signal.SIGSTOP)
            try:
                time.sleep(1.0)
                t_pose, px, py = poses[-1]
                t_still = truths.first_still_after(t_pose)
                rest = last_truth[0][1]
            finally:
                os.kill(slam.pid, signal.SIGCONT)
            if t_still is not None:
                times.append(t_still - t_pose)
                # SLAM's last pose is where the robot was; how far it went on without one
                driven.append(math.hypot(rest.x - px, rest.y - py))
            time.sleep(1.0)
    return {"repeats": repeats, "median_s": statistics.median(times) if times else None,
            "max_s": max(times) if times else None,
            "driven_median_m": statistics.median(driven) if driven else None,
            "driven_max_m": max(driven) if driven else None}


def bench_router_killed(repeats: int) -> dict:
    from services.safety.smoother import SmootherOptions

    from schemas import Twist, keys

    times, since_cmd, zero_out = [], [], []
    deadman_s = 0.5 + SmootherOptions().stop_time_s((0.25, 0.0, 0.0))
    for _ in range(repeats):
        procs = Procs()
        pi, laptop = _free_port(), _free_port()
        try:
            procs.router(pi)
            common = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{pi}", "--no-multicast-scouting"]
            procs.start("sim", "--map", "generic", "--start", "2,2,0", *common)
            procs.start("safety", *common)
            lap = procs.router(laptop, "--connect", f"tcp/127.0.0.1:{pi}")
            on_pi, on_laptop = _bus(pi, "bench"), _bus(laptop, "laptop")
            truths = Truths(on_pi)
            zeros: list[float] = []  # arrival of the safety layer's zero outputs (what the base gets)
            on_pi.subscribe(keys.CMD_VEL, Twist,
                            lambda t: zeros.append(time.monotonic()) if t.vx == t.vy == t.wz == 0.0 else None)
            _wait(lambda: {"sim", "safety"} <= on_laptop.alive_services(0.5), 30.0, "services seen from the laptop")
            drive = Driver(on_laptop, "teleop", 0.25)
            drive.on.set()
            _wait(lambda: truths.speed() > 0.2, 15.0, "driving from the laptop")
            time.sleep(0.5)
            t_kill = time.monotonic()
            lap.send_signal(signal.SIGKILL)
            t_last_cmd = drive.last_sent  # the last command that could have crossed the link
            t_still = truths.first_still_after(t_kill)
            drive.done.set()
            if t_still is not None:
                times.append(t_still - t_kill)
                since_cmd.append(t_still - t_last_cmd)
            first_zero = next((z for z in list(zeros) if z >= t_kill), None)
            if first_zero is not None:
                zero_out.append(first_zero - t_last_cmd)
            try:
                on_laptop.close()
            except Exception:
                pass
            on_pi.close()
        finally:
            procs.stop_all()
    return {"repeats": repeats, "deadman_s": deadman_s, "median_s": statistics.median(times) if times else None,
            "max_s": max(times) if times else None,
            "since_last_cmd_median_s": statistics.median(since_cmd) if since_cmd else None,
            "since_last_cmd_max_s": max(since_cmd) if since_cmd else None,
            "zero_out_median_s": statistics.median(zero_out) if zero_out else None,
            "zero_out_max_s": max(zero_out) if zero_out else None}


def bench_latency(commands: int) -> dict:
    from schemas import Scan, Twist, keys

    procs = Procs()
    port = _free_port()
    try:
        procs.router(port)
        common = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"]
        # instant ramps: each command shows up unchanged at the output, so it can be matched by value
        procs.start("safety", "--accel-vx-mps2", "100", "--decel-vx-mps2", "100", *common)
        src, base = _bus(port, "bench-source"), _bus(port, "bench-base")
        _wait(lambda: "safety" in base.alive_services(0.5), 30.0, "safety")
        arrived: dict[str, dict[int, float]] = {"via": {}, "direct": {}}
        lock = threading.Lock()

        def on(kind):
            def cb(t) -> None:
                now = time.perf_counter()
                i = int(round((t.vx - 0.1) * 1000))
                with lock:
                    arrived[kind].setdefault(i, now)
            return cb

        base.subscribe(keys.CMD_VEL, Twist, on("via"))
        base.subscribe("bench/direct", Twist, on("direct"))
        angles = np.linspace(-math.pi, math.pi, 600, endpoint=False)
        scan_stop = threading.Event()

        def scans() -> None:  # open space all around, 10 Hz: never stale, never stopping
            while not scan_stop.is_set():
                src.publish(keys.SCAN, Scan.from_polar(angles, np.full(600, 6.0), stamp=time.time()))
                scan_stop.wait(0.1)

        threading.Thread(target=scans, daemon=True).start()
        time.sleep(0.5)
        sent: dict[str, dict[int, float]] = {"via": {}, "direct": {}}
        counter = {"via": 0, "direct": 0}
        for kind, key in (("direct", "bench/direct"), ("via", keys.cmd_vel_source_key("teleop")),
                          ("direct", "bench/direct"), ("via", keys.cmd_vel_source_key("teleop"))):
            for _k in range(commands // 2):
                counter[kind] += 1
                i = counter[kind]  # distinct values 0.101 .. 0.1 + commands / 1000 m/s, within the speed limit
                t0 = time.perf_counter()
                src.publish(key, Twist(time.time(), 0.1 + i * 0.001, 0.0, 0.0, "teleop"))
                sent[kind].setdefault(i, t0)
                time.sleep(0.02)
            time.sleep(0.3)
        scan_stop.set()
        src.close()
        base.close()
    finally:
        procs.stop_all()
    lat = {}
    for kind in ("via", "direct"):
        values = [(arrived[kind][i] - sent[kind][i]) * 1e3 for i in sent[kind] if i in arrived[kind]]
        lat[kind] = sorted(values)
    out = {"commands": commands}
    for kind, values in lat.items():
        out[f"{kind}_n"] = len(values)
        out[f"{kind}_median_ms"] = statistics.median(values) if values else None
        out[f"{kind}_p95_ms"] = values[int(0.95 * (len(values) - 1))] if values else None
    if lat["via"] and lat["direct"]:
        out["added_median_ms"] = out["via_median_ms"] - out["direct_median_ms"]
    return out


# --------------------------------------------------------------------------- run

def _fmt(v, unit="", digits=3) -> str:
    return "-" if v is None else f"{v:.{digits}f}{unit}"


def run(args: argparse.Namespace) -> int:
    runs = 10 if args.quick else args.runs
    repeats = 2 if args.quick else args.repeats
    cpu = platform.processor() or platform.machine()
    print(f"lasernav bench safety  ({os.cpu_count()} cpus, {cpu}, python {platform.python_version()})")
    figures = {}
    t0 = time.perf_counter()
    fm = None if args.no_false_map else bench_false_map(runs, args.seed)
    if fm is not None:
        figures["false_map"] = fm
        print(f"false map through a wall, closed loop (sim + planner cores + SafetyCore), {runs} runs "
              f"in {time.perf_counter() - t0:.1f} s")
        print(f"  collisions {fm['collisions']} (target 0); stopped in front of the wall: {fm['stopped_runs']}/{runs}")
        print(f"  at rest, travel left along the motion before contact: median {_fmt(fm['rest_travel_median_m'], ' m')}, "
              f"min {_fmt(fm['rest_travel_min_m'], ' m')}, max {_fmt(fm['rest_travel_max_m'], ' m')}; stop distance "
              f"{fm['stop_distance_m']:.2f} m, max error {_fmt(fm['stop_error_max_m'], ' m')} "
              f"(target <= {TARGET_STOP_TOL_M} m)")
        print(f"  perpendicular gap footprint-wall: median {_fmt(fm['rest_gap_median_m'], ' m')}, "
              f"min {_fmt(fm['rest_gap_min_m'], ' m')}, max {_fmt(fm['rest_gap_max_m'], ' m')} "
              f"(oblique approaches end nearer)")
    if not args.no_processes:
        figures["stale_scan"] = s = bench_stale_scan(repeats)
        print(f"stale scan (real processes): stop {_fmt(s['median_s'], ' s')} median, {_fmt(s['max_s'], ' s')} max "
              f"after the last scan (target <= {TARGET_STALE_S} s), {s['repeats']} repeats")
        figures["stale_pose"] = p = bench_stale_pose(repeats)
        print(f"stale pose (real processes): stop {_fmt(p['median_s'], ' s')} median, {_fmt(p['max_s'], ' s')} max "
              f"after the last pose (target <= {TARGET_STALE_S} s), {p['repeats']} repeats")
        figures["slam_paused"] = q = bench_slam_paused(repeats)
        print(f"SLAM paused (SIGSTOP) under the real planner: stop {_fmt(q['median_s'], ' s')} median, "
              f"{_fmt(q['max_s'], ' s')} max after the last pose; driven past it {_fmt(q['driven_median_m'], ' m')} "
              f"median, {_fmt(q['driven_max_m'], ' m')} max (issue: 0.62 m without the safety layer)")
        figures["router_killed"] = r = bench_router_killed(repeats)
        print(f"laptop router killed: stop {_fmt(r['median_s'], ' s')} median, {_fmt(r['max_s'], ' s')} max after the "
              f"kill; {_fmt(r['since_last_cmd_median_s'], ' s')} median, {_fmt(r['since_last_cmd_max_s'], ' s')} max "
              f"after the last command sent (deadman time {r['deadman_s']:.3f} s = source timeout + braking; truth "
              f"arrives at 30 Hz: +33 ms resolution), {r['repeats']} repeats; the safety layer's zero command "
              f"reaches the base {_fmt(r['zero_out_median_s'], ' s')} median, {_fmt(r['zero_out_max_s'], ' s')} max "
              f"after the last command")
        figures["latency"] = lat = bench_latency(100 if args.quick else 400)
        print(f"command -> base latency (real router): via safety {_fmt(lat['via_median_ms'], ' ms', 2)} median "
              f"({lat['via_n']}), direct {_fmt(lat['direct_median_ms'], ' ms', 2)} ({lat['direct_n']}); added "
              f"{_fmt(lat.get('added_median_ms'), ' ms', 2)} (target <= {TARGET_LATENCY_MS} ms)")
    print(json.dumps(figures))
    return 0
