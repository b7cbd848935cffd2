"""Slamtec RPLIDAR serial protocol (A1M8 and family): requests, response descriptors, replies.

Pure byte codec, no serial I/O. Layouts follow Slamtec's "RPLIDAR Interface Protocol and
Application Notes" (v2.x) and the SDK header ``sl_lidar_cmd.h`` / ``rplidar_cmd.h``:

- request:  ``A5 cmd`` or, for commands with bit 7 set, ``A5 cmd size payload[size] checksum``
  where ``checksum = 0 ^ A5 ^ cmd ^ size ^ payload[0] ^ ...``.
- response descriptor (7 bytes): ``A5 5A`` + little-endian u32 whose low 30 bits are the
  data-response length and high 2 bits the send mode (0 single, 1 multiple) + data type.
- GET_INFO (0x50) -> type 0x04, 20 bytes: model, firmware minor, firmware major, hardware,
  serial number [16].
- GET_HEALTH (0x52) -> type 0x06, 3 bytes: status (0 good, 1 warning, 2 error), error code u16 LE.
- GET_SAMPLERATE (0x59) -> type 0x15, 4 bytes: standard, express sample duration [us] u16 LE.
- SCAN (0x20) / FORCE_SCAN (0x21) -> type 0x81, 5-byte nodes (see ``nodes``), multiple.
- EXPRESS_SCAN (0x82, 5-byte payload, working mode 0 = legacy) -> type 0x82, 84-byte capsules.
- STOP (0x25), RESET (0x40): no response (RESET reboots the core, which prints a text banner).
- SET_MOTOR_PWM (0xF0, u16 LE payload): A2/A3 only; the A1 drives its motor from DTR.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

SYNC_BYTE = 0xA5
"""First byte of every request and every response descriptor."""
SYNC_BYTE2 = 0x5A
"""Second byte of every response descriptor."""
DESCRIPTOR_LEN = 7
"""Response descriptor length [bytes]."""
CMD_HAS_PAYLOAD = 0x80
"""Commands with this bit set carry ``size payload checksum``."""

STANDARD_NODE_LEN = 5
EXPRESS_CAPSULE_LEN = 84
INFO_LEN = 20
HEALTH_LEN = 3
SAMPLERATE_LEN = 4

A1M8_MODEL = 0x18
"""Model id the A1M8 reports in GET_INFO (major 1 = A1, minor 8 = M8)."""
MAX_MOTOR_PWM = 1023


class Cmd(enum.IntEnum):
    """Request command bytes."""

    STOP = 0x25
    RESET = 0x40
    SCAN = 0x20
    FORCE_SCAN = 0x21
    EXPRESS_SCAN = 0x82
    GET_INFO = 0x50
    GET_HEALTH = 0x52
    GET_SAMPLERATE = 0x59
    GET_LIDAR_CONF = 0x84
    SET_MOTOR_PWM = 0xF0
    GET_ACC_BOARD_FLAG = 0xFF


class AnsType(enum.IntEnum):
    """Response descriptor data types."""

    DEVINFO = 0x04
    DEVHEALTH = 0x06
    SAMPLE_RATE = 0x15
    MEASUREMENT = 0x81
    MEASUREMENT_CAPSULED = 0x82
    MEASUREMENT_HQ = 0x83


class SendMode(enum.IntEnum):
    SINGLE = 0
    MULTIPLE = 1


class Health(enum.IntEnum):
    GOOD = 0
    WARNING = 1
    ERROR = 2


class ProtocolError(ValueError):
    """Bytes that do not follow the RPLIDAR protocol."""


def checksum(data: bytes) -> int:
    """XOR of all bytes (the request checksum covers ``A5 cmd size payload``)."""
    c = 0
    for b in data:
        c ^= b
    return c


def build_request(cmd: int, payload: bytes = b"") -> bytes:
    """Encode one request; commands with bit 7 set always carry ``size payload checksum``."""
    if not 0 <= cmd <= 0xFF:
        raise ValueError(f"command byte out of range: {cmd}")
    if payload or cmd & CMD_HAS_PAYLOAD:
        if len(payload) > 255:
            raise ValueError(f"payload too long: {len(payload)} bytes (max 255)")
        head = bytes((SYNC_BYTE, cmd, len(payload))) + bytes(payload)
        return head + bytes((checksum(head),))
    return bytes((SYNC_BYTE, cmd))


def express_scan_request(working_mode: int = 0) -> bytes:
    """EXPRESS_SCAN request; working mode 0 = legacy express capsules (A1M8)."""
    return build_request(Cmd.EXPRESS_SCAN, struct.pack("<BHH", working_mode, 0, 0))


def motor_pwm_request(pwm: int) -> bytes:
    """SET_MOTOR_PWM request (A2/A3 accessory board); 0 stops, 1023 is full speed."""
    if not 0 <= pwm <= MAX_MOTOR_PWM:
        raise ValueError(f"motor PWM out of range 0..{MAX_MOTOR_PWM}: {pwm}")
    return build_request(Cmd.SET_MOTOR_PWM, struct.pack("<H", pwm))


@dataclass(frozen=True)
class Request:
    """One decoded request (used by the emulator)."""

    cmd: int
    payload: bytes = b""


def parse_requests(buf: bytearray) -> tuple[list[Request], int]:
    """Decode complete requests from the front of ``buf`` (consumed in place).

    Returns ``(requests, bad_bytes)``: bytes before a sync byte and requests with a wrong
    checksum are dropped and counted; an incomplete request stays in ``buf``.
    """
    out: list[Request] = []
    bad = 0
    while buf:
        if buf[0] != SYNC_BYTE:
            i = buf.find(SYNC_BYTE)
            n = len(buf) if i < 0 else i
            bad += n
            del buf[:n]
            continue
        if len(buf) < 2:
            break
        cmd = buf[1]
        if not cmd & CMD_HAS_PAYLOAD:
            out.append(Request(cmd))
            del buf[:2]
            continue
        if len(buf) < 3:
            break
        size = buf[2]
        if len(buf) < 4 + size:
            break
        frame = bytes(buf[:4 + size])
        if checksum(frame[:-1]) != frame[-1]:
            bad += 1
            del buf[:1]
            continue
        out.append(Request(cmd, frame[3:-1]))
        del buf[:4 + size]
    return out, bad


@dataclass(frozen=True)
class Descriptor:
    """Response descriptor: data length [bytes] per response, send mode, data type."""

    size: int
    mode: int
    data_type: int

    def encode(self) -> bytes:
        if not 0 <= self.size < (1 << 30):
            raise ValueError(f"descriptor size out of range: {self.size}")
        word = (self.size & 0x3FFFFFFF) | ((self.mode & 0x3) << 30)
        return struct.pack("<BBIB", SYNC_BYTE, SYNC_BYTE2, word, self.data_type)

    @classmethod
    def decode(cls, data: bytes) -> "Descriptor":
        if len(data) != DESCRIPTOR_LEN:
            raise ProtocolError(f"descriptor must be {DESCRIPTOR_LEN} bytes, got {len(data)}")
        a, b, word, dtype = struct.unpack("<BBIB", bytes(data))
        if (a, b) != (SYNC_BYTE, SYNC_BYTE2):
            raise ProtocolError(f"descriptor starts with {a:02X} {b:02X}, expected A5 5A")
        return cls(word & 0x3FFFFFFF, word >> 30, dtype)


INFO_DESCRIPTOR = Descriptor(INFO_LEN, SendMode.SINGLE, AnsType.DEVINFO)
HEALTH_DESCRIPTOR = Descriptor(HEALTH_LEN, SendMode.SINGLE, AnsType.DEVHEALTH)
SAMPLERATE_DESCRIPTOR = Descriptor(SAMPLERATE_LEN, SendMode.SINGLE, AnsType.SAMPLE_RATE)
SCAN_DESCRIPTOR = Descriptor(STANDARD_NODE_LEN, SendMode.MULTIPLE, AnsType.MEASUREMENT)
EXPRESS_DESCRIPTOR = Descriptor(EXPRESS_CAPSULE_LEN, SendMode.MULTIPLE, AnsType.MEASUREMENT_CAPSULED)

MODEL_NAMES = {0x18: "A1M8", 0x28: "A2M8", 0x2C: "A2M12", 0x31: "A3M1", 0x61: "S1"}


def model_name(model: int) -> str:
    """Human-readable model ('A1M8' for 0x18; otherwise 'A<major>M<minor>' from the nibbles)."""
    return MODEL_NAMES.get(model, f"A{model >> 4}M{model & 0xF}")


@dataclass(frozen=True)
class DeviceInfo:
    """GET_INFO reply."""

    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial: bytes  # 16 raw bytes

    @property
    def firmware(self) -> str:
        return f"{self.firmware_major}.{self.firmware_minor:02d}"

    @property
    def serial_hex(self) -> str:
        return self.serial.hex().upper()

    @property
    def model_name(self) -> str:
        return model_name(self.model)

    def encode(self) -> bytes:
        if len(self.serial) != 16:
            raise ValueError("serial number must be 16 bytes")
        return bytes((self.model, self.firmware_minor, self.firmware_major, self.hardware)) + self.serial

    @classmethod
    def decode(cls, data: bytes) -> "DeviceInfo":
        if len(data) != INFO_LEN:
            raise ProtocolError(f"GET_INFO reply must be {INFO_LEN} bytes, got {len(data)}")
        return cls(data[0], data[2], data[1], data[3], bytes(data[4:20]))


@dataclass(frozen=True)
class DeviceHealth:
    """GET_HEALTH reply: status 0 good / 1 warning / 2 error (protection stop), error code."""

    status: int
    error_code: int = 0

    def encode(self) -> bytes:
        return struct.pack("<BH", self.status, self.error_code)

    @classmethod
    def decode(cls, data: bytes) -> "DeviceHealth":
        if len(data) != HEALTH_LEN:
            raise ProtocolError(f"GET_HEALTH reply must be {HEALTH_LEN} bytes, got {len(data)}")
        status, code = struct.unpack("<BH", bytes(data))
        if status > 2:
            raise ProtocolError(f"GET_HEALTH status {status} is not 0, 1 or 2")
        return cls(status, code)


@dataclass(frozen=True)
class SampleRate:
    """GET_SAMPLERATE reply: time per sample [us] in standard and express scan."""

    standard_us: int
    express_us: int

    @property
    def standard_hz(self) -> float:
        return 1e6 / self.standard_us if self.standard_us else 0.0

    @property
    def express_hz(self) -> float:
        return 1e6 / self.express_us if self.express_us else 0.0

    def encode(self) -> bytes:
        return struct.pack("<HH", self.standard_us, self.express_us)

    @classmethod
    def decode(cls, data: bytes) -> "SampleRate":
        if len(data) != SAMPLERATE_LEN:
            raise ProtocolError(f"GET_SAMPLERATE reply must be {SAMPLERATE_LEN} bytes, got {len(data)}")
        return cls(*struct.unpack("<HH", bytes(data)))


def response(descriptor: Descriptor, payload: bytes) -> bytes:
    """Descriptor followed by one data response (single-mode replies)."""
    return descriptor.encode() + payload


def find_descriptor(buf: bytes | bytearray, start: int = 0) -> int:
    """Index of the next ``A5 5A`` in ``buf`` at or after ``start``, or -1."""
    return bytes(buf).find(bytes((SYNC_BYTE, SYNC_BYTE2)), start)
