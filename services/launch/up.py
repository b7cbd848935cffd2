"""``lasernav up``: the whole stack on loopback, one process per service.

    lasernav up                       # router :7447 + sim + safety + slam + planner, TUI in front
    lasernav up --map maze --headless # no TUI: a live one-line status instead
    lasernav up --port 7450 --speed 2
    lasernav up --map-file maps/mine.yaml --localize   # navigate on a saved map (localization only)

Starts ``lasernav router`` on ``tcp/127.0.0.1:PORT``, then ``lasernav sim`` and every other
service module present in this installation (``safety``, ``slam``, ``planner``, ``explore``) as client processes
of that router. The router also listens on a Unix socket in a private (0700) temporary directory,
and the stack's own processes connect through it: a Scan through the router arrives ~10 % sooner
than over loopback TCP (docs/bus.md); other tools still connect to the TCP port. With ``--secure``
too (each process still logs in with its role's password), except for a mutual-TLS profile
(``secure init --tls``), whose ACL wants a certificate a Unix socket cannot carry: TCP/TLS only. SLAM gets the simulator's start pose as ``--initial-pose``, so SLAM's map,
the true map and goals share one frame. Once every liveliness token is up it runs the TUI
in the foreground (``lasernav tui --connect tcp/127.0.0.1:PORT``) or, with ``--headless``
(or without a TUI), prints a live status line: true pose, scan rate, alive services.

Ctrl-C / SIGTERM (or quitting the TUI) stops all children (SIGTERM, then SIGKILL after
``--stop-timeout-s``). A child that dies unexpectedly is restarted with a doubling backoff
(``--restart-backoff-s``, up to 10 s; see services/launch/supervisor.py), counted in the
status line and in ``lasernav status`` (``{ns}/up/status``); when one crashes more than
``--max-restarts`` times within ``--restart-window-s``, ``up`` says which, shows its last log
lines, stops the rest and exits 1. Children also get SIGTERM if ``up`` itself is killed
(Linux parent-death signal). Each child's output goes to ``LOG_DIR/NAME.log`` (appended to
on a restart).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

from services.launch.supervisor import RestartOptions, RestartPolicy

log = logging.getLogger("lasernav.up")
EXIT_USAGE = 2
OPTIONAL_SERVICES = ("safety", "slam", "planner", "explore")  # safety: the only publisher of cmd_vel; explore waits idle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", default="generic",
                        help="bundled map name (generic, maze, complex) or a map .yaml/.png/.pgm path")
    parser.add_argument("--port", type=int, default=7447, help="router TCP port on 127.0.0.1")
    parser.add_argument("--headless", action="store_true", help="no TUI: print a live one-line status")
    parser.add_argument("--start", default=None, metavar="X,Y[,THETA]", help="sim start pose [m, m, rad]")
    parser.add_argument("--kinematics", choices=("omni", "diff"), default="omni",
                        help="base kinematics of the sim and the planner's follower")
    parser.add_argument("--speed", type=float, default=1.0, help="sim time / wall time")
    parser.add_argument("--namespace", default="robot", help="key prefix of every service")
    parser.add_argument("--secure", default=None, metavar="DIR",
                        help="run under a secure profile made by `lasernav secure init DIR`: each process uses its "
                             "role's credentials, the router enforces the ACL (docs/security.md)")
    parser.add_argument("--log-dir", default=None, help="directory for the children's logs; unset = a new temp dir")
    parser.add_argument("--ready-timeout-s", type=float, default=60.0,
                        help="how long to wait for every service's liveliness token [s]")
    parser.add_argument("--stop-timeout-s", type=float, default=5.0, help="SIGTERM grace before SIGKILL [s]")
    parser.add_argument("--max-restarts", type=int, default=5,
                        help="restarts of a crashed child allowed within --restart-window-s; one more crash "
                             "stops the stack (0 = stop on the first crash)")
    parser.add_argument("--restart-window-s", type=float, default=60.0,
                        help="crashes older than this no longer count towards --max-restarts [s]")
    parser.add_argument("--restart-backoff-s", type=float, default=0.5,
                        help="delay before the first restart of a child; doubles per crash in the window, "
                             "up to 10 s [s]")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="log level of up and its children")
    parser.add_argument("--map-file", default=None, metavar="FILE.yaml",
                        help="a map saved by slam/save (.yaml or .slam): SLAM continues it (--load), or only "
                             "localizes on it with --localize; the sim drives in it too unless --map is given")
    parser.add_argument("--localize", action="store_true",
                        help="with --map-file: localization only on that fixed map (no mapping)")
    parser.add_argument("--state-dir", default=None,
                        help="SLAM autosave directory (default: LOG_DIR/state, so a respawned SLAM resumes); "
                             "give a fixed one to resume across runs")


def available_services() -> list[str]:
    """Optional service modules present in this installation, in start order."""
    present = []
    for name in OPTIONAL_SERVICES:
        try:
            if importlib.util.find_spec(f"services.{name}.service") is not None:
                present.append(name)
        except (ImportError, ValueError):
            pass
    return present


def tui_available() -> bool:
    try:
        return importlib.util.find_spec("tui.app") is not None
    except (ImportError, ValueError):
        return False


def _port_free(port: int) -> bool:
    """True if a router could listen on 127.0.0.1:``port`` now.

    SO_REUSEADDR, as the router's own listener uses: connections of a stack stopped a moment ago
    sit in TIME_WAIT for about a minute and must not make the port look busy; a live listener
    still does."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def _load_prctl():
    """libc's prctl, looked up in the parent: dlopen() in a forked child of a process that already
    runs threads (Zenoh's) can deadlock on the loader lock."""
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except Exception:  # not glibc / not Linux: children just lack the parent-death signal
        return None


_PRCTL = _load_prctl() if sys.platform.startswith("linux") else None


def _set_parent_death_signal() -> None:  # runs in the child between fork and exec
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@dataclass
class Child:
    name: str
    popen: subprocess.Popen
    log_path: str | None
    cmd: tuple[str, ...] = ()
    foreground: bool = False
    restart_at_s: float | None = None  # monotonic time of a pending restart (the child is down)

    def tail(self, lines: int = 8) -> str:
        if not self.log_path:
            return ""
        try:
            with open(self.log_path, errors="replace") as handle:
                return "".join(handle.readlines()[-lines:])
        except OSError:
            return ""


class Stack:
    """The child processes of one `up`."""

    def __init__(self, log_dir: str, env: dict[str, str]):
        self.log_dir = log_dir
        self.env = env
        self.children: list[Child] = []
        self.stopping = False

    def start(self, name: str, argv: list[str], foreground: bool = False) -> Child:
        cmd = [sys.executable, "-m", "services.cli", *argv]
        preexec = _set_parent_death_signal if _PRCTL is not None else None
        if foreground:
            popen = subprocess.Popen(cmd, env=self.env, preexec_fn=preexec)
            child = Child(name, popen, None, tuple(cmd), foreground=True)
        else:
            path = os.path.join(self.log_dir, f"{name}.log")
            child = Child(name, self._spawn_logged(cmd, path, "wb"), path, tuple(cmd))
        self.children.append(child)
        log.debug("started %s (pid %d): %s", name, child.popen.pid, " ".join(cmd))
        return child

    def _spawn_logged(self, cmd: list[str] | tuple[str, ...], path: str, mode: str) -> subprocess.Popen:
        preexec = _set_parent_death_signal if _PRCTL is not None else None
        with open(path, mode) as handle:
            if mode == "ab":
                handle.write(b"--- restarted by lasernav up ---\n")
                handle.flush()
            # own session: a terminal Ctrl-C reaches only `up`, which stops children in order
            return subprocess.Popen(list(cmd), env=self.env, stdout=handle, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=preexec)

    def dead(self) -> Child | None:
        for child in self.children:
            if child.popen.poll() is not None:
                return child
        return None

    def supervise(self, policy: RestartPolicy, now_s: float) -> Child | None:
        """Restart crashed background children once their backoff is over.

        Returns the child ``policy`` gave up on (too many crashes in its window), else None."""
        for child in self.children:
            if child.foreground or self.stopping or child.popen.poll() is None:
                continue
            if child.restart_at_s is None:
                if child.popen.returncode == EXIT_USAGE:  # a bad option or file: restarting cannot help
                    policy.on_crash(child.name, now_s)
                    return child
                delay = policy.on_crash(child.name, now_s)
                if delay is None:
                    return child
                child.restart_at_s = now_s + delay
                log.warning("%s exited unexpectedly with code %s; restarting it in %.1f s (crash %d, at most %d "
                            "restarts within %.0f s). Last lines of its log:\n%s", child.name,
                            child.popen.returncode, delay, policy.crashes_in_window(child.name),
                            policy.options.max_restarts, policy.options.window_s, child.tail())
            elif now_s >= child.restart_at_s:
                child.popen = self._spawn_logged(child.cmd, child.log_path or os.devnull, "ab")
                child.restart_at_s = None
                policy.restarted(child.name)
                log.info("restarted %s (pid %d; %d restart(s) so far)", child.name, child.popen.pid,
                         policy.restarts()[child.name])
        return None

    def snapshot(self, policy: RestartPolicy) -> dict:
        """``{ns}/up/status`` reply: every child's pid, state and restart count (JSON-able)."""
        restarts = policy.restarts()
        return {"children": {c.name: {"pid": c.popen.pid, "running": c.popen.poll() is None,
                                      "restarting": c.restart_at_s is not None, "restarts": restarts.get(c.name, 0)}
                             for c in self.children if not c.foreground},
                "restarts_total": sum(restarts.values()), "log_dir": self.log_dir}

    def stop_all(self, timeout_s: float) -> None:
        self.stopping = True
        for child in reversed(self.children):
            if child.popen.poll() is None:
                try:
                    child.popen.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for child in reversed(self.children):
            try:
                child.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.1f s; killing it", child.name, timeout_s)
                child.popen.kill()
                child.popen.wait(5)


class StatusLine:
    """Collects truth, scan counts and liveliness for the headless status line."""

    def __init__(self, bus):
        from schemas import Truth, keys

        self.bus = bus
        self.lock = threading.Lock()
        self.truth = None
        self.scan_times: list[float] = []
        self.alive: set[str] = set()
        self.restarts: dict[str, int] = {}
        bus.subscribe(keys.SIM_TRUTH, Truth, self._on_truth)
        bus.subscribe_raw(keys.SCAN, self._on_scan)
        bus.watch_alive(self._on_alive)

    def _on_truth(self, msg) -> None:
        with self.lock:
            self.truth = msg

    def _on_scan(self, _payload: bytes) -> None:
        with self.lock:
            now = time.monotonic()
            self.scan_times.append(now)
            self.scan_times = [t for t in self.scan_times if now - t <= 2.0]

    def _on_alive(self, service: str, alive: bool) -> None:
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(service)

    def text(self) -> str:
        with self.lock:
            now = time.monotonic()
            recent = [t for t in self.scan_times if now - t <= 2.0]
            rate = len(recent) / 2.0
            truth = self.truth
            alive = sorted(self.alive - {"up"})
            restarts = dict(self.restarts)
        pose = (f"pose x={truth.x:6.2f} y={truth.y:6.2f} th={truth.theta:+5.2f}  collisions={truth.collisions}"
                if truth else "pose -")
        text = f"{pose}  scan {rate:4.1f} Hz  alive: {' '.join(alive) or '-'}"
        if restarts:
            text += "  restarts: " + " ".join(f"{name} {n}" for name, n in restarts.items())
        return text


def _profile_uses_tls(directory: str | None) -> bool:
    """True for a secure profile whose router wants TLS links (``secure init --tls``): its ACL subjects
    need a client certificate, which a Unix-socket link cannot present."""
    if not directory:
        return False
    import zenoh

    from services.bus import _config_value

    try:
        conf = zenoh.Config.from_file(os.path.join(directory, "router.json5"))
    except Exception:  # service_flags has reported an unusable profile already
        return True
    endpoints = _config_value(conf, "listen/endpoints") or []
    return bool(_config_value(conf, "transport/link/tls/enable_mtls")) or any(
        str(e).startswith(("tls/", "quic/")) for e in endpoints)


def run(args: argparse.Namespace) -> int:
    from services.runtime import stop_event
    from services.maps.map_io import MapError, load_map, resolve_map_argument
    from services.sim.service import default_start, parse_pose

    # Validate everything we can before starting a single process.
    if args.localize and not args.map_file:
        log.error("--localize needs --map-file FILE.yaml (the saved map to localize on)")
        return EXIT_USAGE
    slam_map = []
    if args.map_file:
        if not os.path.exists(args.map_file):
            log.error("--map-file %s: file not found; give the .yaml (or .slam) written by slam/save", args.map_file)
            return EXIT_USAGE
        slam_map = ["--localize" if args.localize else "--load", os.path.abspath(args.map_file)]
        if args.map == "generic" and os.path.splitext(args.map_file)[1].lower() in (".yaml", ".yml"):
            args.map = args.map_file      # the sim drives in the saved map unless --map says otherwise
    try:
        map_path = os.path.abspath(resolve_map_argument(args.map))
        map_image = load_map(map_path)
        start = parse_pose(args.start) if args.start else default_start(map_image, map_path)
    except (MapError, ValueError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    from services.sim.params import OPTIONS as SIM_OPTIONS

    speed = SIM_OPTIONS["speed"]  # the sim's own bounds
    if not (math.isfinite(args.speed) and speed.min <= args.speed <= speed.max):
        log.error("--speed %g: must be in %s (sim time / wall time)", args.speed, speed.range_text())
        return EXIT_USAGE
    try:
        from services.bus import BusError, validate_namespace

        validate_namespace(args.namespace)
    except BusError as exc:
        log.error("--namespace: %s", exc)
        return EXIT_USAGE
    if not (0 < args.port < 65536):
        log.error("--port %d: must be 1..65535", args.port)
        return EXIT_USAGE
    try:
        policy = RestartPolicy(RestartOptions(max_restarts=args.max_restarts, window_s=args.restart_window_s,
                                              backoff_initial_s=args.restart_backoff_s,
                                              backoff_max_s=max(10.0, args.restart_backoff_s)))
    except ValueError as exc:
        log.error("--max-restarts / --restart-window-s / --restart-backoff-s: %s", exc)
        return EXIT_USAGE
    if not _port_free(args.port):
        log.error("port %d on 127.0.0.1 is busy (another `lasernav up` or router?); pick one with --port", args.port)
        return EXIT_USAGE

    from services.secure.profile import ProfileError, service_flags

    try:
        secure = {name: service_flags(args.secure, name) for name in ("router", "sim", *available_services(), "tui", "up")}
    except ProfileError as exc:
        log.error("--secure: %s", exc)
        return EXIT_USAGE
    stop = stop_event()
    log_dir = args.log_dir or tempfile.mkdtemp(prefix="lasernav-up-")
    os.makedirs(log_dir, exist_ok=True)
    env = dict(os.environ)
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    endpoint = f"tcp/127.0.0.1:{args.port}"
    # the stack's own processes reach the router over a Unix socket (a shorter path than loopback
    # TCP); in a 0700 directory of its own, short enough for the 107-byte socket path limit.
    # With --secure too (the password is checked on every link, and the ACL names users, not links),
    # except a mutual-TLS profile: a Unix-socket link carries no certificate for its ACL subjects.
    run_dir = None if _profile_uses_tls(args.secure) else tempfile.mkdtemp(prefix="lasernav-up-sock-")
    if run_dir and len(os.path.join(run_dir, "router.sock").encode()) > 100:  # a long TMPDIR: stay on TCP
        shutil.rmtree(run_dir, ignore_errors=True)
        run_dir = None
    local = f"unixsock-stream/{os.path.join(run_dir, 'router.sock')}" if run_dir else endpoint
    common = ["--mode", "client", "--connect", local, "--namespace", args.namespace, "--no-multicast-scouting",
              "--log-level", args.log_level]
    pose_text = ",".join(f"{v:.4f}" for v in start)
    services = ["sim", *available_services()]
    stack = Stack(log_dir, env)
    log.info("starting router on %s%s and %s (logs in %s)", endpoint,
             f" (the stack's own processes: {local})" if run_dir else "", ", ".join(services), log_dir)
    rc = 0
    bus = None
    try:
        router = stack.start("router", ["router", "--listen", endpoint, *(["--listen", local] if run_dir else []),
                                        "--namespace", args.namespace,
                                        "--no-multicast-scouting", "--log-level", args.log_level, *secure["router"]])
        deadline = time.monotonic() + 15.0
        while not _port_open(args.port):
            if router.popen.poll() is not None or time.monotonic() > deadline or stop.is_set():
                if not stop.is_set():
                    log.error("router did not start:\n%s", router.tail())
                    rc = 1
                return rc
            time.sleep(0.05)
        stack.start("sim", ["sim", "--map", map_path, "--start", pose_text, "--kinematics", args.kinematics,
                            "--speed", repr(float(args.speed)), *common, *secure["sim"]])
        for name in services[1:]:
            extra = []
            if name == "slam":
                state_dir = os.path.abspath(args.state_dir or os.path.join(log_dir, "state"))
                extra = ["--initial-pose", pose_text, "--state-dir", state_dir, *slam_map]
            if name == "planner":
                extra = ["--kinematics", args.kinematics]  # the follower must match the base
            stack.start(name, [name, *extra, *common, *secure[name]])

        from services.bus import Bus

        bus_args = argparse.Namespace(mode="client", connect=[local], listen=None, namespace=args.namespace,
                                      zenoh_config=(secure["up"] or [None, None])[1], no_multicast_scouting=True,
                                      connect_wait_s=10.0)
        bus = Bus.open(bus_args, "up", stop)
        status = StatusLine(bus)
        snapshot_lock = threading.Lock()
        snapshot = {"value": stack.snapshot(policy)}

        def supervise() -> Child | None:
            """One supervision step of the main loop: restarts, then the published counts."""
            failed = stack.supervise(policy, time.monotonic())
            with snapshot_lock:
                snapshot["value"] = stack.snapshot(policy)
            with status.lock:
                status.restarts = policy.restarts()
            return failed

        def on_up_status(_payload: bytes | None) -> bytes:
            with snapshot_lock:
                return json.dumps(snapshot["value"]).encode()

        from schemas import keys

        bus.queryable(keys.UP_STATUS, on_up_status)
        expected = {"router", *services}
        deadline = time.monotonic() + args.ready_timeout_s
        while not stop.is_set():
            dead = supervise()
            if dead is not None:
                return _report_death(dead, policy)
            with status.lock:
                missing = expected - status.alive
            if not missing:
                break
            if time.monotonic() > deadline:
                log.error("services not alive after %.0f s: %s (see logs in %s)", args.ready_timeout_s,
                          ", ".join(sorted(missing)), log_dir)
                return 1
            stop.wait(0.1)
        if stop.is_set():
            return 0
        log.info("all up: %s", ", ".join(sorted(expected)))

        interactive = sys.stdin.isatty() and sys.stdout.isatty()
        if not args.headless and tui_available() and not interactive:
            log.info("not on a terminal; running headless (no TUI)")
        if not args.headless and tui_available() and interactive:
            tui = stack.start("tui", ["tui", "--mode", "client", "--connect", local, "--namespace",
                                      args.namespace, "--no-multicast-scouting", *secure["tui"]], foreground=True)
            while not stop.is_set():
                if tui.popen.poll() is not None:
                    return 0 if tui.popen.returncode in (0, 130, -signal.SIGINT) else tui.popen.returncode
                dead = supervise()
                if dead is not None:
                    return _report_death(dead, policy)
                stop.wait(0.2)
            return 0

        if not args.headless and not tui_available():
            log.info("no TUI in this installation; running headless")
        tty = sys.stdout.isatty()
        last_line = 0.0
        while not stop.is_set():
            dead = supervise()
            if dead is not None:
                if tty:
                    sys.stdout.write("\n")
                return _report_death(dead, policy)
            now = time.monotonic()
            if tty:
                sys.stdout.write("\r\x1b[2K" + status.text())
                sys.stdout.flush()
            elif now - last_line >= 5.0:
                sys.stdout.write(status.text() + "\n")
                sys.stdout.flush()
                last_line = now
            stop.wait(0.5)
        if tty:
            sys.stdout.write("\n")
        return 0
    finally:
        if bus is not None:
            try:
                bus.close()
            except Exception:  # the router may be gone already
                pass
        stack.stop_all(args.stop_timeout_s)
        if run_dir:
            shutil.rmtree(run_dir, ignore_errors=True)
        log.info("stopped %s", ", ".join(c.name for c in stack.children) or "nothing")


def _report_death(child: Child, policy: RestartPolicy) -> int:
    crashes = policy.crashes_in_window(child.name)
    log.error("%s exited unexpectedly with code %s (%d crash(es) within %.0f s, --max-restarts %d); stopping the "
              "stack. Last lines of its log:\n%s", child.name, child.popen.returncode, crashes,
              policy.options.window_s, policy.options.max_restarts, child.tail())
    return 1
