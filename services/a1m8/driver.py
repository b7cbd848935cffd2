"""A1M8 device handling over pyserial: connect, identify, check health, spin, scan, survive.

``Driver.run(stop)`` owns the port for the life of the process (no zenoh here; the service
passes callbacks). Per connection: STOP any running scan and flush, GET_INFO, GET_HEALTH
(an error status -> RESET, wait, ask again; still an error -> state ``error`` and retry later),
GET_SAMPLERATE (optional), motor on (DTR low on the A1's USB adapter; optional SET_MOTOR_PWM for
A2/A3; a port that cannot toggle DTR, like a pseudo-terminal, logs one line), then the chosen
scan mode (express falls back to standard if the device does not answer it). The byte stream
is decoded by ``stream.ScanStreamDecoder`` and cut into revolutions; each is filtered and
handed to ``on_scan`` as a ``schemas.Scan`` (``source="a1m8"``).

Survival: an I/O error or unplug -> state ``disconnected``, reopen with backoff (0.5 s doubling
to 5 s), forever; no valid data for ``data_timeout_s`` -> restart the scan; bad bytes are
counted, never fatal. At start only, a port that does not exist, a permission error or an
invalid URL raise ``PortError`` (the service exits 2 with that line) unless ``wait_for_port``.
"""

from __future__ import annotations

import errno
import logging
import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import serial

from schemas import DeviceStatus, Scan

from .nodes import Nodes
from .protocol import (HEALTH_DESCRIPTOR, INFO_DESCRIPTOR, SAMPLERATE_DESCRIPTOR, Cmd, Descriptor, DeviceHealth,
                       DeviceInfo, Health, ProtocolError, SampleRate, build_request, express_scan_request,
                       motor_pwm_request)
from .params import A1M8_RANGE_MAX_M, A1M8_RANGE_MIN_M
from .stream import (SCAN_MODES, Revolution, RevolutionAssembler, ResponseReader, ScanStreamDecoder, drop_intruders,
                     drop_unexplained)

log = logging.getLogger("lasernav.a1m8")

BAUDRATE = 115200
STREAM_READ_S = 0.02  # while scanning, a read returns after this long [s] ...
STREAM_READ_BYTES = 4096  # ... or once this many bytes arrived (115200 baud: ~11.5 kB/s)
HELP_UDEV = "see docs/a1m8.md for the udev rule deploy/99-rplidar.rules"


@dataclass(frozen=True)
class DriverOptions:
    """Driver settings (times in seconds, ranges in metres)."""

    port: str = "/dev/ttyUSB0"  # device path or pyserial URL (socket://host:port, rfc2217://...)
    baudrate: int = BAUDRATE
    scan_mode: str = "express"  # express | standard
    motor_pwm: int = 0  # SET_MOTOR_PWM duty 1..1023 for A2/A3 (0 = do not send; the A1 spins on DTR)
    min_quality: int = 0  # samples with a lower quality byte become "no return"
    range_min_m: float = A1M8_RANGE_MIN_M  # closer samples become "no return"
    range_max_m: float = A1M8_RANGE_MAX_M  # farther samples become "no return"
    reply_timeout_s: float = 1.0  # wait for a reply / the scan descriptor
    data_timeout_s: float = 2.0  # no valid scan data for this long -> restart the scan
    backoff_min_s: float = 0.5  # first reconnection delay
    backoff_max_s: float = 5.0  # longest reconnection delay
    reset_wait_s: float = 1.0  # after RESET, before asking for health again
    status_period_s: float = 1.0  # DeviceStatus at least this often
    wait_for_port: bool = False  # a missing port at start is retried instead of being an error
    scene_check: bool = True  # standard: hold back returns that no neighbour and no earlier revolution vouches for
    max_speed_mps: float = 1.0  # scene check: fastest the lidar moves between two revolutions [m/s]
    max_turn_radps: float = 3.0  # scene check: fastest it turns [rad/s]

    def __post_init__(self) -> None:
        if self.scan_mode not in SCAN_MODES:
            raise ValueError(f"scan mode must be one of {', '.join(SCAN_MODES)}, got {self.scan_mode!r}")
        if not 0 <= self.motor_pwm <= 1023:
            raise ValueError(f"motor PWM must be in 0..1023, got {self.motor_pwm}")
        if not 0 <= self.min_quality <= 255:
            raise ValueError(f"minimum quality must be in 0..255, got {self.min_quality}")
        if not 0.0 <= self.range_min_m < self.range_max_m:
            raise ValueError(f"need 0 <= range min < range max, got {self.range_min_m}, {self.range_max_m}")
        if not (0.0 <= self.max_speed_mps <= 10.0 and 0.0 <= self.max_turn_radps <= 20.0):
            raise ValueError(f"need max speed in 0..10 m/s and max turn in 0..20 rad/s, got "
                             f"{self.max_speed_mps}, {self.max_turn_radps}")


def clean_revolution(nodes: Nodes, mode: str, o: DriverOptions) -> tuple[Nodes, int]:
    """What the driver publishes of one decoded revolution: standard-mode samples that do not fit
    the revolution's spacing removed (3 check bits per node let garbage through), then samples
    below ``min_quality`` (standard: quality 0, which carries no measurement, whatever the
    distance bytes say) or outside ``range_min_m``..``range_max_m`` turned into no return.
    Returns (nodes, count removed)."""
    dropped = 0
    if mode == "standard":
        nodes, dropped = drop_intruders(nodes)
    dist, quality = nodes.dist_mm_q2, nodes.quality
    drop = np.zeros(len(nodes), bool)
    if o.min_quality > 0:
        drop |= quality < o.min_quality
    if mode == "standard":  # the device sends quality 0 with every no return: a distance with it is garbage
        drop |= quality == 0
    if o.range_min_m > 0:
        drop |= dist < int(o.range_min_m * 4000)
    if math.isfinite(o.range_max_m):
        drop |= dist > int(o.range_max_m * 4000)
    if drop.any():
        dist = np.where(drop, 0, dist).astype(np.uint32)
        quality = np.where(drop, 0, quality).astype(np.uint8)
        nodes = Nodes(nodes.angle_z_q14, dist, quality, nodes.flag)
    return nodes, dropped


REFERENCE_MAX_AGE_S = 1.0
"""The scene check compares a revolution with the one before only if that one is this recent [s]."""


class RevolutionCleaner:
    """``clean_revolution`` plus, in standard mode, the scene check (``stream.drop_unexplained``)
    against the previous revolution: what the driver publishes of each revolution, in order."""

    def __init__(self, mode: str, options: DriverOptions) -> None:
        self.mode = mode
        self.options = options
        self._reference: Nodes | None = None
        self._reference_stamp = 0.0
        self.unexplained = 0  # returns the scene check held back

    def reset(self) -> None:
        """A new scan: the previous revolution no longer vouches for anything."""
        self._reference = None

    def clean(self, rev: Revolution) -> tuple[Nodes, int]:
        o = self.options
        nodes, dropped = clean_revolution(rev.nodes, self.mode, o)
        if self.mode != "standard" or not o.scene_check:
            return nodes, dropped
        dt = rev.stamp - self._reference_stamp
        reference = self._reference if self._reference is not None and 0.0 < dt <= REFERENCE_MAX_AGE_S else None
        self._reference, self._reference_stamp = nodes, rev.stamp
        kept, unexplained = drop_unexplained(nodes, reference, dt, o.max_speed_mps, o.max_turn_radps)
        self.unexplained += unexplained
        return kept, dropped + unexplained


class PortError(Exception):
    """The port cannot be used at all (missing, no permission, bad URL): a user error at start."""


class DeviceLost(Exception):
    """The device went away or stopped answering: reconnect with backoff."""


class DeviceFault(Exception):
    """The device answers but reports a health error that a RESET did not clear."""


def describe_open_error(port: str, exc: BaseException) -> tuple[str, bool]:
    """(one-line message, whether it is a user error) for a failed open of ``port``."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    if isinstance(exc, ValueError) or "expected a string in the form" in text or "invalid URL" in text:
        return (f"invalid port {port!r}: {text.splitlines()[0]} (a device path like /dev/ttyUSB0 or a pyserial "
                f"URL like socket://host:port)", True)
    if code == errno.ENOENT or "No such file or directory" in text:
        return (f"port {port} does not exist: is the A1M8 plugged in? (`ls /dev/ttyUSB*`; {HELP_UDEV} "
                f"for a stable /dev/rplidar name)", True)
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return (f"permission denied on {port}: add your user to the dialout group (`sudo usermod -aG dialout "
                f"$USER`, then log in again) or {HELP_UDEV}", True)
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return f"{port} is not a serial port (give the lidar's device, e.g. /dev/ttyUSB0 or /dev/rplidar)", True
    if code == errno.EBUSY or "busy" in text.lower() or "exclusively lock" in text:
        return f"port {port} is busy: another program has it open", False
    return f"cannot open {port}: {text.splitlines()[0] if text else type(exc).__name__}", False


class Driver:
    """Owns one serial port; publishes through ``on_scan(Scan)`` and ``on_status(DeviceStatus)``."""

    def __init__(self, options: DriverOptions, on_scan: Callable[[Scan], None],
                 on_status: Callable[[DeviceStatus], None],
                 open_port: Callable[..., serial.SerialBase] = serial.serial_for_url) -> None:
        self.options = options
        self.on_scan = on_scan
        self.on_status = on_status
        self._open_port = open_port
        self.status = DeviceStatus(stamp=time.time(), state="disconnected", port=options.port,
                                   scan_mode=options.scan_mode, message="starting")
        self._last_status_t = 0.0
        self._published: DeviceStatus | None = None
        self.scans = 0
        self.bad_bytes = 0
        self.dropped_samples = 0  # decoded samples not published: untrusted (see stream.drop_intruders)
        self.scan_restarts = 0
        self.resets = 0
        self.connections = 0
        self._seq = 0
        self._dtr_warned = False
        self._ser: serial.SerialBase | None = None
        self._stop = threading.Event()
        self._mode = options.scan_mode
        self._last_problem = ""
        self._cleaner = RevolutionCleaner(self._mode, options)

    # ------------------------------------------------------------ status
    def _set(self, **fields) -> None:
        self.status = replace(self.status, **fields)
        self._publish_status(force=False)

    def _publish_status(self, force: bool) -> None:
        now = time.time()
        st = replace(self.status, stamp=now, scans=self.scans, bad_bytes=self.bad_bytes,
                     dropped_samples=self.dropped_samples)
        prev = self._published
        changed = prev is None or any(getattr(prev, f) != getattr(st, f) for f in
                                      ("state", "port", "model", "firmware", "hardware", "serial", "health",
                                       "error_code", "scan_mode", "message"))
        if changed or force or now - self._last_status_t >= self.options.status_period_s:
            self._published = st
            self._last_status_t = now
            try:
                self.on_status(st)
            except Exception:  # a publisher problem must not kill the device loop
                log.exception("publishing the device status failed")

    def _tick(self) -> None:
        if time.time() - self._last_status_t >= self.options.status_period_s:
            self._publish_status(force=True)

    def _wait(self, seconds: float) -> None:
        """Sleep up to ``seconds`` while keeping the 1 Hz status going; returns early on stop."""
        end = time.monotonic() + seconds
        while not self._stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return
            self._stop.wait(min(left, 0.2))
            self._tick()

    # ------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> int:
        """Drive the device until ``stop`` is set; returns 0. Raises PortError for a user error at start."""
        self._stop = stop
        o = self.options
        backoff = o.backoff_min_s
        self._publish_status(force=True)
        while not stop.is_set():
            try:
                self._ser = self._open()
            except PortError:
                raise
            except DeviceLost as exc:
                self._set(state="disconnected", message=str(exc))
                self._log_once(logging.WARNING, "%s; retrying in %.1f s", exc, backoff)
                self._wait(backoff)
                backoff = min(backoff * 2, o.backoff_max_s)
                continue
            self.connections += 1
            try:
                self._session()
                backoff = o.backoff_min_s
            except DeviceLost as exc:
                if not stop.is_set():
                    self._set(state="disconnected", message=str(exc))
                    self._log_once(logging.WARNING, "%s; reconnecting in %.1f s", exc, backoff)
            except DeviceFault as exc:
                self._set(state="error", message=str(exc))
                self._log_once(logging.ERROR, "%s; retrying in %.1f s", exc, backoff)
            finally:
                self._close(graceful=stop.is_set())
            if not stop.is_set():
                self._wait(backoff)
                backoff = min(backoff * 2, o.backoff_max_s)
        self._set(state="disconnected", message="stopped")
        return 0

    def _log_once(self, level: int, fmt: str, exc: BaseException, backoff: float) -> None:
        """A problem is logged once at ``level``; its repeats (each retry) only at DEBUG."""
        text = str(exc)
        if text != self._last_problem:
            self._last_problem = text
            log.log(level, fmt, text, backoff)
        else:
            log.debug(fmt, text, backoff)

    def _open(self) -> serial.SerialBase:
        o = self.options
        extra = {} if "://" in o.port else {"exclusive": True}  # one driver per device (flock)
        try:
            return self._open_port(o.port, baudrate=o.baudrate, bytesize=serial.EIGHTBITS,
                                   parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE,
                                   timeout=0.05, write_timeout=1.0, **extra)
        except (serial.SerialException, OSError, ValueError) as exc:
            message, user_error = describe_open_error(o.port, exc)
            if user_error and self.connections == 0 and not o.wait_for_port:
                raise PortError(message) from exc
            raise DeviceLost(message) from exc

    def _close(self, graceful: bool) -> None:
        ser, self._ser = self._ser, None
        if ser is None:
            return
        if graceful:
            try:
                ser.write(build_request(Cmd.STOP))
                if self.options.motor_pwm:
                    ser.write(motor_pwm_request(0))
                ser.flush()
                self._set_dtr(ser, True)
            except (serial.SerialException, OSError, ValueError):
                pass
        try:
            ser.close()
        except (serial.SerialException, OSError):
            pass

    # ------------------------------------------------------------ I/O helpers
    def _write(self, data: bytes) -> None:
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as exc:
            raise DeviceLost(f"write to {self.options.port} failed: {exc}") from exc

    def _read(self, batch: int = 1) -> bytes:
        """What has arrived (at least 1 byte, or ``batch`` bytes, waiting up to the port timeout)."""
        ser = self._ser
        try:
            n = ser.in_waiting
            return ser.read(min(max(n, batch), 1 << 16))
        except (serial.SerialException, OSError) as exc:
            raise DeviceLost(f"{self.options.port} unplugged or unreadable ({str(exc).splitlines()[0]})") from exc

    def _drain(self, seconds: float, count_bad: bool) -> None:
        """Read and discard for ``seconds`` (residual scan data, a boot banner)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self._stop.is_set():
            data = self._read()
            if count_bad:
                self.bad_bytes += len(data)
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass

    def _request(self, cmd: int, descriptor: Descriptor, attempts: int = 2) -> bytes | None:
        """Send ``cmd``; return its payload, or None if no valid reply came (skipped bytes are counted)."""
        for _ in range(attempts):
            self._write(build_request(cmd))
            reader = ResponseReader(descriptor)
            end = time.monotonic() + self.options.reply_timeout_s
            while time.monotonic() < end and not self._stop.is_set():
                payload = reader.feed(self._read())
                if payload is not None:
                    self.bad_bytes += reader.bad_bytes
                    return payload
            self.bad_bytes += reader.bad_bytes
            if self._stop.is_set():
                return None
        return None

    def _set_dtr(self, ser: serial.SerialBase, value: bool) -> None:
        try:
            ser.dtr = value
        except (serial.SerialException, OSError, ValueError, NotImplementedError) as exc:
            if not self._dtr_warned:
                self._dtr_warned = True
                log.info("%s cannot toggle DTR (%s; a pseudo-terminal?): motor control by DTR skipped",
                         self.options.port, getattr(exc, "strerror", None) or exc)

    # ------------------------------------------------------------ one connection
    def _session(self) -> None:
        o = self.options
        # stop a scan left running by a previous process, and drop what it streamed
        self._write(build_request(Cmd.STOP))
        self._drain(0.05, count_bad=False)
        info_raw = self._request(Cmd.GET_INFO, INFO_DESCRIPTOR)
        if info_raw is None:
            raise DeviceLost(f"no answer to GET_INFO on {o.port}: is an RPLIDAR connected there, at "
                             f"{o.baudrate} baud, and powered?")
        info = DeviceInfo.decode(info_raw)
        self._set(model=info.model_name, firmware=info.firmware, hardware=str(info.hardware),
                  serial=info.serial_hex)
        health = self._health()
        if health.status == Health.ERROR:
            log.warning("device reports a health error (code 0x%04X): resetting it", health.error_code)
            self.resets += 1
            self._write(build_request(Cmd.RESET))
            self._drain(o.reset_wait_s, count_bad=True)  # the boot banner
            health = self._health()
            if health.status == Health.ERROR:
                raise DeviceFault(f"device health error (code 0x{health.error_code:04X}) persists after RESET: "
                                  f"check power and the motor")
        elif health.status == Health.WARNING:
            log.warning("device reports a health warning (code 0x%04X)", health.error_code)
        rate_raw = self._request(Cmd.GET_SAMPLERATE, SAMPLERATE_DESCRIPTOR, attempts=1)
        rate = SampleRate.decode(rate_raw) if rate_raw is not None else None
        log.info("connected to %s on %s: firmware %s, hardware %s, serial %s, health %d%s", info.model_name,
                 o.port, info.firmware, info.hardware, info.serial_hex, health.status,
                 f", {rate.standard_hz:.0f}/{rate.express_hz:.0f} samples/s standard/express" if rate else "")
        self._set_dtr(self._ser, False)  # motor on (A1 USB adapter: DTR low)
        if o.motor_pwm:
            self._write(motor_pwm_request(o.motor_pwm))
        self._stream(rate)

    def _health(self) -> DeviceHealth:
        raw = self._request(Cmd.GET_HEALTH, HEALTH_DESCRIPTOR)
        if raw is None:
            raise DeviceLost(f"no answer to GET_HEALTH on {self.options.port}")
        try:
            health = DeviceHealth.decode(raw)
        except ProtocolError as exc:
            raise DeviceLost(f"bad GET_HEALTH reply: {exc}") from exc
        self._set(health=health.status, error_code=health.error_code)
        return health

    def _start_scan(self) -> tuple[ScanStreamDecoder, Nodes]:
        """Send the scan request; return a decoder once its descriptor arrived (express -> standard fallback)."""
        for mode in ([self._mode] + (["standard"] if self._mode == "express" else [])):
            self._write(express_scan_request() if mode == "express" else build_request(Cmd.SCAN))
            dec = ScanStreamDecoder(mode)
            end = time.monotonic() + self.options.reply_timeout_s
            while time.monotonic() < end and not self._stop.is_set():
                nodes = dec.feed(self._read())
                if dec.started:
                    self._mode = mode
                    self._set(scan_mode=mode)
                    return dec, nodes
            self.bad_bytes += dec.bad_bytes
            if self._stop.is_set():
                break
            if mode == "express":
                log.warning("no answer to EXPRESS_SCAN: falling back to standard scan")
                self._write(build_request(Cmd.STOP))
                self._drain(0.05, count_bad=False)
        raise DeviceLost(f"no scan descriptor from {self.options.port}")

    def _stream(self, rate: SampleRate | None) -> None:
        o = self.options
        dec, first_nodes = self._start_scan()
        period = None
        if rate is not None:
            hz = rate.express_hz if self._mode == "express" else rate.standard_hz
            period = 1.0 / hz if hz > 0 else None
        asm = RevolutionAssembler(sample_period_s=period or 1.0 / 4000.0)
        self._cleaner = RevolutionCleaner(self._mode, o)
        self._set(state="connected", message=f"scanning ({self._mode})")
        self._last_problem = ""
        last_data = time.monotonic()
        counted = counted_dropped = 0
        restarts_in_a_row = 0
        asm.push(first_nodes, time.time())
        try:  # batch reads: at most STREAM_READ_S of latency, far fewer decoder calls per second
            self._ser.timeout = STREAM_READ_S
        except (serial.SerialException, OSError, ValueError):
            pass
        while not self._stop.is_set():
            data = self._read(STREAM_READ_BYTES)
            t = time.time()
            nodes = dec.feed(data) if data else Nodes.empty()
            if dec.bad_bytes != counted:
                self.bad_bytes += dec.bad_bytes - counted
                counted = dec.bad_bytes
            if dec.dropped_samples != counted_dropped:
                self.dropped_samples += dec.dropped_samples - counted_dropped
                counted_dropped = dec.dropped_samples
            if len(nodes):
                last_data = time.monotonic()
                restarts_in_a_row = 0
                for rev in asm.push(nodes, t):
                    self._emit(rev)
            elif time.monotonic() - last_data > o.data_timeout_s:
                restarts_in_a_row += 1
                self.scan_restarts += 1
                if restarts_in_a_row > 3:
                    raise DeviceLost(f"no scan data from {o.port} after {restarts_in_a_row - 1} scan restarts")
                log.warning("no scan data for %.1f s: restarting the scan", o.data_timeout_s)
                self._set(message=f"restarting scan (no data for {o.data_timeout_s:.0f} s)")
                self._write(build_request(Cmd.STOP))
                self._drain(0.05, count_bad=False)
                dec, first_nodes = self._start_scan()
                asm.reset()
                self._cleaner = RevolutionCleaner(self._mode, self.options)
                asm.push(first_nodes, time.time())
                counted = counted_dropped = 0
                last_data = time.monotonic()
                self._set(state="connected", message=f"scanning ({self._mode})")
            self._tick()

    def _emit(self, rev: Revolution) -> None:
        self._cleaner.options = self.options  # bus patches replace the options
        n, dropped = self._cleaner.clean(rev)
        self.dropped_samples += dropped
        scan = Scan(stamp=rev.stamp, seq=self._seq, source="a1m8", scan_time=rev.scan_time,
                    angle_z_q14=n.angle_z_q14, dist_mm_q2=n.dist_mm_q2, quality=n.quality, flag=n.flag)
        self._seq += 1
        self.scans += 1
        self.on_scan(scan)
