"""`lasernav a1m8-emulator`: an emulated RPLIDAR A1M8 on a pseudo-terminal or a TCP port.

It answers like an A1M8 (protocol.py): GET_INFO (model 0x18, firmware 1.29, hardware 7, a
serial number), GET_HEALTH, GET_SAMPLERATE, STOP, RESET (boot banner after a short boot time),
SCAN / FORCE_SCAN (5-byte nodes, every other scan-model sample: ~2000 samples/s) and
EXPRESS_SCAN (legacy 84-byte capsules, every scan-model sample: 560-600 per revolution at 7 Hz,
~4000 samples/s); SET_MOTOR_PWM and unknown commands are ignored, as an A1 does. Revolutions
come from the simulator's scan model (services.sim.scan_model) on a map, paced in real time,
at a fixed pose (``--pose``) or at a moving one: ``--pose-key sim/truth`` follows the simulated
robot (each revolution is cast from the latest Truth on the bus), so `lasernav sim --no-scan` +
`lasernav a1m8-emulator --pose-key sim/truth` + `lasernav a1m8` feed SLAM with the real driver's
scans while the simulator moves the robot. Fault injection: random garbage bursts, lost or truncated packets, a link that
disconnects after a while (and comes back), and a health error that a RESET clears.

``EmulatedDevice`` is the pure core (bytes in, bytes out, time passed in), used by the tests
and the benchmark too; ``run`` adds the pty/TCP transport.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import socket
import sys
import time
import tty
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import nodes as nd
from .protocol import (EXPRESS_DESCRIPTOR, HEALTH_DESCRIPTOR, INFO_DESCRIPTOR, SAMPLERATE_DESCRIPTOR,
                       SCAN_DESCRIPTOR, Cmd, DeviceHealth, DeviceInfo, Health, SampleRate, parse_requests,
                       response)

log = logging.getLogger("lasernav.a1m8-emulator")

EXIT_USAGE = 2
HEALTH_CHOICES = ("good", "warning", "error")
HEALTH_ERROR_CODE = 0x8002  # what the emulator reports for a protection stop
DEFAULT_SERIAL = bytes.fromhex("A1B2C3D4E5F60718293A4B5C6D7E8F90")

# (device angles [deg clockwise, increasing in [0, 360)], distances [mm], quality u1) per revolution
RevolutionSource = Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class EmulatorOptions:
    """Emulated device identity, timing and faults."""

    model: int = 0x18
    firmware_major: int = 1
    firmware_minor: int = 29
    hardware: int = 7
    serial: bytes = DEFAULT_SERIAL
    rate_hz: float = 7.0  # revolutions per second
    standard_decimation: int = 2  # standard scan sends every n-th scan-model sample
    health: str = "good"  # good | warning | error (error: protection stop until RESET)
    health_sticky: bool = False  # a RESET does not clear the health error
    garbage_rate: float = 0.0  # chance per packet of a burst of 1..32 random bytes before it
    drop_rate: float = 0.0  # chance per packet that it is lost (a random prefix of it is still sent)
    boot_time_s: float = 0.2  # after RESET: silent, then the boot banner
    express: bool = True  # answers EXPRESS_SCAN (old firmware does not)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.health not in HEALTH_CHOICES:
            raise ValueError(f"health must be one of {HEALTH_CHOICES}, got {self.health!r}")
        for name in ("garbage_rate", "drop_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name.replace('_', '-')} must be in [0, 1], got {v}")
        if not self.rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {self.rate_hz}")

    @property
    def info(self) -> DeviceInfo:
        return DeviceInfo(self.model, self.firmware_major, self.firmware_minor, self.hardware, self.serial)

    @property
    def banner(self) -> bytes:
        return (f"RP LIDAR System.\r\nFirmware Ver {self.firmware_major}.{self.firmware_minor:02d} - rc9, "
                f"HW Ver {self.hardware}\r\nModel: {self.model:02X}\r\n").encode()


_LOGGED = {Cmd.RESET: "RESET", Cmd.SCAN: "SCAN", Cmd.FORCE_SCAN: "FORCE_SCAN", Cmd.EXPRESS_SCAN: "EXPRESS_SCAN",
           Cmd.STOP: "STOP"}


class EmulatedDevice:
    """An A1M8 protocol state machine: ``receive(request bytes)`` and ``poll(now)`` return output bytes."""

    def __init__(self, source: RevolutionSource, options: EmulatorOptions = EmulatorOptions()) -> None:
        self.source = source
        self.options = options
        self.rng = np.random.default_rng(options.seed)
        self._inbuf = bytearray()
        self.health = Health[options.health.upper()]
        self.mode: str | None = None  # None idle | "standard" | "express"
        self._boot_until: float | None = None
        self.requests: list[int] = []  # command bytes received (for tests)
        self.revolutions = 0
        self.packets = 0
        self._reset_stream()

    # ------------------------------------------------------------ requests
    def receive(self, data: bytes, now_s: float) -> bytes:
        """Handle request bytes arriving at ``now_s``; return the immediate reply bytes."""
        self._inbuf += data
        reqs, _bad = parse_requests(self._inbuf)
        out = bytearray()
        for req in reqs:
            self.requests.append(req.cmd)
            if self._boot_until is not None:
                continue  # rebooting: deaf
            if req.cmd in _LOGGED:
                log.info("request %s", _LOGGED[req.cmd])
            out += self._handle(req.cmd, req.payload, now_s)
        return bytes(out)

    def _handle(self, cmd: int, payload: bytes, now_s: float) -> bytes:
        o = self.options
        if cmd == Cmd.STOP:
            self.mode = None
            return b""
        if cmd == Cmd.RESET:
            self.mode = None
            self._boot_until = now_s + o.boot_time_s
            if not o.health_sticky:
                self.health = Health.GOOD
            return b""
        if cmd == Cmd.GET_INFO:
            return response(INFO_DESCRIPTOR, o.info.encode())
        if cmd == Cmd.GET_HEALTH:
            code = HEALTH_ERROR_CODE if self.health != Health.GOOD else 0
            return response(HEALTH_DESCRIPTOR, DeviceHealth(int(self.health), code).encode())
        if cmd == Cmd.GET_SAMPLERATE:
            period = 1e6 / (o.rate_hz * 580)
            return response(SAMPLERATE_DESCRIPTOR, SampleRate(int(round(period * o.standard_decimation)),
                                                               int(round(period))).encode())
        if cmd in (Cmd.SCAN, Cmd.FORCE_SCAN, Cmd.EXPRESS_SCAN):
            if self.health == Health.ERROR and cmd != Cmd.FORCE_SCAN:
                return b""  # protection stop: no measurement
            if cmd == Cmd.EXPRESS_SCAN and not o.express:
                return b""
            self.mode = "express" if cmd == Cmd.EXPRESS_SCAN else "standard"
            self._reset_stream(now_s)
            return (EXPRESS_DESCRIPTOR if self.mode == "express" else SCAN_DESCRIPTOR).encode()
        return b""  # SET_MOTOR_PWM, GET_ACC_BOARD_FLAG, ...: the A1 ignores them

    # ------------------------------------------------------------ streaming
    def _reset_stream(self, now_s: float = 0.0) -> None:
        self._ang = np.zeros(0)  # unwrapped angles of queued samples [deg]
        self._dist = np.zeros(0)
        self._qual = np.zeros(0, np.uint8)
        self._start = np.zeros(0, bool)
        self._due = np.zeros(0)  # time each queued sample is measured [s]
        self._rev_index = 0
        self._next_rev_t = now_s
        self._first_capsule = True

    def _generate(self) -> None:
        """Append one revolution to the queue."""
        deg, dist, qual = self.source()
        if self.mode == "standard" and self.options.standard_decimation > 1:
            sl = slice(0, None, self.options.standard_decimation)
            deg, dist, qual = deg[sl], dist[sl], qual[sl]
        n = deg.shape[0]
        period = 1.0 / self.options.rate_hz
        start = np.zeros(n, bool)
        start[0] = True
        self._ang = np.concatenate([self._ang, deg + 360.0 * self._rev_index])
        self._dist = np.concatenate([self._dist, dist])
        self._qual = np.concatenate([self._qual, qual])
        self._start = np.concatenate([self._start, start])
        self._due = np.concatenate([self._due, self._next_rev_t + (np.arange(n) + 1) * (period / n)])
        self._next_rev_t += period
        self._rev_index += 1
        self.revolutions += 1

    def _take(self, n: int) -> tuple[np.ndarray, ...]:
        parts = (self._ang[:n], self._dist[:n], self._qual[:n], self._start[:n])
        self._ang, self._dist, self._qual = self._ang[n:], self._dist[n:], self._qual[n:]
        self._start, self._due = self._start[n:], self._due[n:]
        return parts

    def poll(self, now_s: float) -> bytes:
        """Stream bytes measured up to ``now_s`` (and the boot banner when a reboot ends)."""
        if self._boot_until is not None:
            if now_s < self._boot_until:
                return b""
            self._boot_until = None
            return self.options.banner
        if self.mode is None:
            return b""
        need = nd.SAMPLES_PER_CAPSULE + 1 if self.mode == "express" else 1
        while self._due.shape[0] < need or self._due[-need] <= now_s:
            if self._next_rev_t > now_s + 1.0 and self._due.shape[0] >= need:
                break
            self._generate()
        ready = int(np.searchsorted(self._due, now_s, side="right"))
        if self.mode == "standard":
            if ready == 0:
                return b""
            ang, dist, qual, start = self._take(ready)
            packets = nd.encode_standard(ang, dist, qual >> 2, start)
            return self._faults(packets, nd.STANDARD_NODE_LEN)
        m = ready // nd.SAMPLES_PER_CAPSULE
        if m == 0:
            return b""
        n = m * nd.SAMPLES_PER_CAPSULE
        nxt = float(self._ang[n])
        ang, dist, _qual, _start = self._take(n)
        packets, _ = nd.encode_capsules(ang, dist, next_start_deg=nxt, first=self._first_capsule)
        self._first_capsule = False
        return self._faults(packets, nd.EXPRESS_CAPSULE_LEN)

    def _faults(self, packets: bytes, size: int) -> bytes:
        o = self.options
        count = len(packets) // size
        self.packets += count
        if count == 0 or (o.garbage_rate <= 0 and o.drop_rate <= 0):
            return packets
        garbage = self.rng.random(count) < o.garbage_rate
        drop = self.rng.random(count) < o.drop_rate
        events = np.flatnonzero(garbage | drop)
        if events.size == 0:
            return packets
        out = bytearray()
        prev = 0
        for i in events.tolist():  # one iteration per fault, not per packet
            out += packets[prev * size:i * size]
            if garbage[i]:
                out += self.rng.integers(0, 256, int(self.rng.integers(1, 33)), dtype=np.uint8).tobytes()
            pkt = packets[i * size:(i + 1) * size]
            out += pkt[:int(self.rng.integers(0, size))] if drop[i] else pkt
            prev = i + 1
        out += packets[prev * size:]
        return bytes(out)


# ---------------------------------------------------------------- scan-model source

class PoseFollower:
    """The latest robot pose from the bus (``on_truth`` takes ``schemas.Truth``), thread-safe.

    Calling it returns (x, y, theta): ``fallback`` until the first pose arrives. ``count`` is the
    number of poses received (for logs and tests)."""

    def __init__(self, fallback: tuple[float, float, float]) -> None:
        import threading

        self._lock = threading.Lock()
        self._pose = tuple(float(v) for v in fallback)
        self.count = 0

    def on_truth(self, truth) -> None:
        x, y, theta = float(truth.x), float(truth.y), float(truth.theta)
        if not all(math.isfinite(v) for v in (x, y, theta)):
            return
        with self._lock:
            self._pose = (x, y, theta)
            self.count += 1

    def __call__(self) -> tuple[float, float, float]:
        with self._lock:
            return self._pose


class ConstantRateAngles:
    """Device angles [deg] of consecutive revolutions as a spinning A1M8 measures them: at a constant
    sample rate, so each turn continues where the last one ended and the angle step drifts only
    slowly with the motor speed (``samples`` +- ``spread`` per turn, a random walk of 0.2 % per
    turn), each sample +- ``jitter_frac`` step off its slot. (The scan model alone draws an
    independent count, 530-630, and phase for every turn: no device does, and express capsules
    spanning two such turns cannot be decoded.)"""

    def __init__(self, seed: int, jitter_frac: float = 0.2, samples: int = 580, spread: int = 20) -> None:
        self.rng = np.random.default_rng(seed)
        self.jitter = jitter_frac
        self.step_range = (360.0 / (samples + spread), 360.0 / (samples - spread))
        self.step = 360.0 / samples
        self.theta = 0.3 * self.step  # unwrapped nominal angle of the next sample
        self.turn = 0

    def __call__(self) -> np.ndarray:
        end = 360.0 * (self.turn + 1)
        count = int(np.ceil((end - self.theta) / self.step))
        nominal = self.theta + np.arange(count) * self.step
        self.theta = float(nominal[-1] + self.step)
        deg = nominal - 360.0 * self.turn + self.rng.uniform(-self.jitter, self.jitter, count) * self.step
        self.step = float(np.clip(self.step * (1.0 + self.rng.normal(0.0, 0.002)), *self.step_range))
        self.turn += 1
        return np.maximum.accumulate(np.clip(deg, 0.001, 359.999))


def scan_model_source(map_path: str, pose, rate_hz: float, seed: int,
                      lidar_yaw_rad: float = 0.0) -> RevolutionSource:
    """Revolutions cast by the simulator's scan model (device degrees, mm, quality) at ``pose``:
    a fixed (x, y, theta), or a callable returning the pose to cast the next revolution from
    (a PoseFollower). Sample angles come at a constant rate (ConstantRateAngles)."""
    from services.maps.map_io import load_map

    return map_source(load_map(map_path), pose, rate_hz, seed, lidar_yaw_rad)


def map_source(grid, pose, rate_hz: float, seed: int, lidar_yaw_rad: float = 0.0) -> RevolutionSource:
    """``scan_model_source`` on a loaded map (``services.maps.map_io.MapImage``)."""
    from services.sim.scan_model import ScanModel, ScanModelOptions

    model = ScanModel(grid, ScanModelOptions(rate_hz=rate_hz, lidar_yaw_rad=lidar_yaw_rad), seed=seed)
    angles = ConstantRateAngles(seed + 1, model.options.angle_jitter_frac)
    turn: dict[str, np.ndarray] = {}
    model.device_angles_deg = lambda: turn["deg"]  # the scan model casts at this turn's angles
    pose_now = pose if callable(pose) else (lambda: pose)

    def source() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        turn["deg"] = deg = angles()
        _robot_rad, ranges, quality = model.scan(*pose_now())
        return deg, ranges * 1000.0, np.asarray(quality, np.uint8)

    return source


# ---------------------------------------------------------------- transport

class _Link:
    """One byte pipe to the host: a pty master or an accepted TCP connection."""

    def fileno(self) -> int: ...
    def read(self) -> bytes: ...
    def write(self, data: bytes) -> None: ...
    def close(self) -> None: ...


class PtyLink(_Link):
    """A pseudo-terminal; the host opens ``path`` (``link`` is kept as a stable symlink to it)."""

    def __init__(self, link: str | None = None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the host configures the port
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link:
            tmp = f"{link}.tmp{os.getpid()}"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.path, tmp)
            os.replace(tmp, link)
        self._pending = bytearray()

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError:  # EIO: no process has the slave open (we keep one, so rare)
            return b""

    def write(self, data: bytes) -> None:
        self._pending += data
        if len(self._pending) > 1 << 16:  # host not reading: a UART would lose these bytes
            del self._pending[:len(self._pending) - (1 << 16)]
        try:
            n = os.write(self.master, self._pending)
            del self._pending[:n]
        except (BlockingIOError, InterruptedError):
            pass

    def close(self) -> None:
        if self.link:
            try:
                if os.path.islink(self.link) and os.readlink(self.link) == self.path:
                    os.unlink(self.link)
            except OSError:
                pass
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpLink(_Link):
    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.closed = False

    def fileno(self) -> int:
        return self.conn.fileno()

    def read(self) -> bytes:
        try:
            data = self.conn.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self.closed = True
        return data

    def write(self, data: bytes) -> None:
        try:
            self.conn.sendall(data)
        except BlockingIOError:
            pass  # host not reading: drop, like a UART overrun
        except OSError:
            self.closed = True

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


def parse_pose(text: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"pose must be x,y[,theta] in metres/radians, got {text!r}")
    try:
        vals = [float(p) for p in parts] + ([0.0] if len(parts) == 2 else [])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"pose must be numbers x,y[,theta], got {text!r}") from exc
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"pose must be finite, got {text!r}")
    return vals[0], vals[1], vals[2]


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"--tcp needs HOST:PORT (port 0 picks a free one), got {text!r}")
    return host or "127.0.0.1", int(port)


def _rate(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], got {text}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", default="generic",
                        help="map YAML/PNG the scan model casts against, or a bundled map name "
                             "(generic, maze, complex)")
    parser.add_argument("--pose", type=parse_pose, default=None, metavar="X,Y[,THETA]",
                        help="lidar pose in the map frame [m, m, rad] (default: where `lasernav sim` starts: the "
                             "bundled map's start pose, else the free point farthest from walls); with --pose-key: "
                             "the pose until the first message")
    parser.add_argument("--pose-key", default=None, metavar="KEY",
                        help="follow a moving robot: cast each revolution from the latest Truth on this bus key "
                             "(sim/truth: `lasernav sim --no-scan`'s robot; needs the bus flags to reach the sim)")
    parser.add_argument("--tcp", type=parse_hostport, default=None, metavar="HOST:PORT",
                        help="listen on TCP for a pyserial socket:// client instead of opening a pseudo-terminal")
    parser.add_argument("--link", default=None, metavar="PATH",
                        help="keep a symlink at PATH to the current pseudo-terminal (stable across reconnects, "
                             "like a udev rule)")
    parser.add_argument("--rate-hz", type=float, default=7.0, help="revolutions per second [Hz]")
    parser.add_argument("--health", choices=HEALTH_CHOICES, default="good",
                        help="reported health; 'error' is a protection stop that a RESET clears")
    parser.add_argument("--health-sticky", action="store_true", help="a RESET does not clear --health error")
    parser.add_argument("--garbage-rate", type=_rate, default=0.0,
                        help="chance per packet of a burst of random bytes before it [0..1]")
    parser.add_argument("--drop-rate", type=_rate, default=0.0,
                        help="chance per packet that it is lost or truncated [0..1]")
    parser.add_argument("--disconnect-after", type=float, default=0.0, metavar="S",
                        help="unplug the link S seconds after each (re)connection (a pty: after the host's "
                             "first bytes, so a slow-starting host still sees it plugged in); 0 = never [s]")
    parser.add_argument("--reconnect-after", type=float, default=1.0, metavar="S",
                        help="after an unplug, the device is back after S seconds [s]")
    parser.add_argument("--seed", type=int, default=0, help="random seed (scan noise and faults)")
    # the shared bus flags (services/bus.py add_bus_arguments, --log-level among them) are added by the
    # CLI; the bus is opened only with --pose-key


def _resolve_map(name: str) -> tuple[str, tuple[float, float, float]]:
    """The map file and the free start pose the simulator would use on it, whatever form the map
    is given in (bundled name, its YAML or image path, or any map of your own)."""
    from services.maps.map_io import load_map, resolve_map_argument
    from services.maps.start_pose import free_start_pose

    path = resolve_map_argument(name)
    return path, free_start_pose(load_map(path), path)


def run(args: argparse.Namespace) -> int:
    from services.runtime import setup_logging, stop_event
    from services.maps.map_io import MapError

    setup_logging(getattr(args, "log_level", "INFO"))
    stop = stop_event()
    try:
        map_path, start = _resolve_map(args.map)
        pose = args.pose or start
        follower = PoseFollower(pose) if getattr(args, "pose_key", None) else None
        source = scan_model_source(map_path, follower or pose, args.rate_hz, args.seed)
        options = EmulatorOptions(rate_hz=args.rate_hz, health=args.health, health_sticky=args.health_sticky,
                                  garbage_rate=args.garbage_rate, drop_rate=args.drop_rate, seed=args.seed)
    except (MapError, ValueError, OSError) as exc:
        sys.stderr.write(f"lasernav a1m8-emulator: {exc}\n")
        return EXIT_USAGE
    if follower is None:
        return _serve(args, stop, map_path, pose, source, options)
    from schemas import Truth
    from services.bus import Bus

    with Bus.open(args, "a1m8-emulator", stop, announce=False) as bus:
        bus.subscribe(args.pose_key, Truth, follower.on_truth)
        bus.announce()
        log.info("following the robot pose on '%s' (%s until the first one)", bus.key(args.pose_key),
                 "%.2f,%.2f,%.2f" % pose)
        return _serve(args, stop, map_path, f"from {args.pose_key}", source, options)


def _serve(args, stop, map_path: str, pose, source: RevolutionSource, options: EmulatorOptions) -> int:
    """Serve the emulated device on a pty (reopened after each unplug) or a TCP port until stop."""
    pose_text = pose if isinstance(pose, str) else "%.2f,%.2f,%.2f" % tuple(pose)
    server = None
    if args.tcp:
        try:
            server = socket.create_server(args.tcp, reuse_port=False)
        except OSError as exc:
            sys.stderr.write(f"lasernav a1m8-emulator: cannot listen on {args.tcp[0]}:{args.tcp[1]}: {exc.strerror}\n")
            return EXIT_USAGE
        server.setblocking(False)
        host, port = server.getsockname()[:2]
        print(f"socket://{host}:{port}", flush=True)
        log.info("emulated A1M8 listening on tcp %s:%d (map %s, pose %s)", host, port, map_path, pose_text)
    while not stop.is_set():
        link: _Link | None = None
        if server is None:
            link = PtyLink(args.link)
            print(args.link or link.path, flush=True)
            log.info("emulated A1M8 on %s%s (map %s, pose %s)", link.path,
                     f" (link {args.link})" if args.link else "", map_path, pose_text)
        else:
            while not stop.is_set():
                r, _, _ = select.select([server], [], [], 0.1)
                if r:
                    conn, peer = server.accept()
                    link = TcpLink(conn)
                    log.info("host connected from %s:%d", *peer[:2])
                    break
            if link is None:
                break
        device = EmulatedDevice(source, options)
        unplugged = serve_link(link, device, stop, args.disconnect_after)
        link.close()
        if unplugged and not stop.is_set():
            log.info("link unplugged; back in %.1f s", args.reconnect_after)
            stop.wait(args.reconnect_after)
    if server is not None:
        server.close()
    return 0


def serve_link(link: _Link, device: EmulatedDevice, stop, disconnect_after_s: float) -> bool:
    """Pump bytes until stop, the host leaves (TCP) or the unplug time; True when unplugged. The unplug
    time counts from the connection: TCP's accept, or a pty's first bytes from the host (its open
    cannot be seen)."""
    t0 = time.monotonic() if isinstance(link, TcpLink) else None
    while not stop.is_set():
        now = time.monotonic()
        if disconnect_after_s > 0 and t0 is not None and now - t0 >= disconnect_after_s:
            return True
        r, _, _ = select.select([link], [], [], 0.005)
        if r:
            data = link.read()
            if isinstance(link, TcpLink) and link.closed:
                log.info("host disconnected")
                return False
            if data:
                if t0 is None:
                    t0 = time.monotonic()
                out = device.receive(data, time.monotonic())
                if out:
                    link.write(out)
        out = device.poll(time.monotonic())
        if out:
            link.write(out)
        elif isinstance(link, PtyLink) and link._pending:
            link.write(b"")
    return False
