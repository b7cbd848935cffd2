"""Every message of DESIGN.md as a small typed class with ``encode()`` / ``decode()``.

Frames: ``map`` (x east, y north) and robot (x forward, y left); SI units;
angles CCW positive, except the Scan's device angle, which is the A1M8's own
clockwise convention. ``schemas/README.md`` documents every field.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from .codec import (
    SchemaError,
    array_to_bin,
    as_float,
    check_finite_array,
    get_array,
    get_float,
    get_int,
    get_opt_float,
    get_str,
    pack,
    req,
    unpack,
    where,
)

Q14_PER_DEG = 16384.0 / 90.0  # device angle units (q14) per degree
Q2_PER_MM = 4.0  # device distance units (q2) per millimetre
FLAG_START = 0x01  # Scan.flag bit 0: first sample of a revolution


def wrap_angle(theta: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(theta, dtype=np.float64), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def device_deg_to_robot_rad(device_deg: np.ndarray, lidar_yaw_rad: float = 0.0) -> np.ndarray:
    """A1M8 angle (degrees clockwise from the lidar front) -> robot-frame CCW radians in (-pi, pi]."""
    return wrap_angle(lidar_yaw_rad - np.radians(np.asarray(device_deg, dtype=np.float64)))


def robot_rad_to_device_deg(angle_rad: np.ndarray, lidar_yaw_rad: float = 0.0) -> np.ndarray:
    """Robot-frame CCW radians -> A1M8 angle, degrees clockwise from the lidar front, in [0, 360)."""
    deg = np.degrees(lidar_yaw_rad - np.asarray(angle_rad, dtype=np.float64))
    return np.mod(deg, 360.0)


class Message:
    """Base of every message: JSON-able view and the type name on the wire."""

    TYPE: ClassVar[str] = ""

    def to_jsonable(self) -> dict[str, Any]:
        """Plain dict (numpy arrays as lists) for ``lasernav echo`` and zenoh-cli."""
        out: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out


# --------------------------------------------------------------------------- Scan


@dataclass(eq=False)
class Scan(Message):
    """One lidar revolution in the A1M8's own (SDK HQ node) format.

    stamp      acquisition time of the first sample [s, epoch]
    seq        revolution counter
    source     producer: sim | a1m8 | replay | ...
    scan_time  duration of the revolution [s]
    angle_z_q14  u2[N] device angle, degrees CLOCKWISE from the lidar front x 16384/90
    dist_mm_q2   u4[N] distance, mm x 4; 0 = no return
    quality      u1[N] return strength (0 for no return)
    flag         u1[N] bit 0: first sample of a revolution
    """

    TYPE: ClassVar[str] = "Scan"
    stamp: float
    seq: int
    source: str
    scan_time: float
    angle_z_q14: np.ndarray
    dist_mm_q2: np.ndarray
    quality: np.ndarray
    flag: np.ndarray

    def __len__(self) -> int:
        return int(self.angle_z_q14.size)

    def encode(self) -> bytes:
        n = self.angle_z_q14.size
        for name in ("dist_mm_q2", "quality", "flag"):
            if getattr(self, name).size != n:
                raise SchemaError(f"{where('', name)}: has {getattr(self, name).size} items, expected {n}")
        return pack(self.TYPE, {
            "stamp": float(self.stamp), "seq": int(self.seq), "source": self.source,
            "scan_time": float(self.scan_time),
            "angle_z_q14": array_to_bin(self.angle_z_q14, "<u2"),
            "dist_mm_q2": array_to_bin(self.dist_mm_q2, "<u4"),
            "quality": array_to_bin(self.quality, "u1"),
            "flag": array_to_bin(self.flag, "u1"),
        })

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Scan":
        b = unpack(payload, key, cls.TYPE)
        angle = get_array(b, "angle_z_q14", key, "<u2")
        n = angle.size
        scan_time = get_float(b, "scan_time", key)
        if scan_time < 0:
            raise SchemaError(f"{where(key, 'scan_time')}: must be >= 0, got {scan_time}")
        return cls(
            stamp=get_float(b, "stamp", key), seq=get_int(b, "seq", key), source=get_str(b, "source", key),
            scan_time=scan_time, angle_z_q14=angle,
            dist_mm_q2=get_array(b, "dist_mm_q2", key, "<u4", n),
            quality=get_array(b, "quality", key, "u1", n), flag=get_array(b, "flag", key, "u1", n),
        )

    # -- conversions: the only place the device convention is undone --------------

    def device_angles_deg(self) -> np.ndarray:
        """Device angles, degrees clockwise from the lidar front, [0, 360)."""
        return self.angle_z_q14.astype(np.float64) / Q14_PER_DEG

    def ranges_m(self) -> np.ndarray:
        """Distances in metres, 0.0 where the device saw no return."""
        return self.dist_mm_q2.astype(np.float64) / (Q2_PER_MM * 1000.0)

    def to_polar(self, lidar_yaw_rad: float = 0.0, range_min_m: float = 0.0,
                 range_max_m: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
        """Valid samples as robot-frame CCW radians in (-pi, pi] and metres, in measurement order.

        No-return samples (distance 0) and ranges outside [range_min_m, range_max_m] are dropped.
        """
        ranges = self.ranges_m()
        keep = (ranges > 0.0) & (ranges >= range_min_m) & (ranges <= range_max_m)
        angles = device_deg_to_robot_rad(self.device_angles_deg()[keep], lidar_yaw_rad)
        return angles, ranges[keep]

    @classmethod
    def from_polar(cls, angles_rad: np.ndarray, ranges_m: np.ndarray, *, stamp: float, seq: int = 0,
                   source: str = "sim", scan_time: float = 0.0, quality: np.ndarray | None = None,
                   lidar_yaw_rad: float = 0.0) -> "Scan":
        """Build a Scan from robot-frame CCW angles [rad] and ranges [m] in measurement order.

        A range of 0, NaN or inf means no return (distance 0, quality 0). Values are
        quantised to q14 angle / q2 mm as the device reports them; flag bit 0 marks sample 0.
        """
        angles = np.asarray(angles_rad, dtype=np.float64)
        ranges = np.asarray(ranges_m, dtype=np.float64)
        if angles.shape != ranges.shape or angles.ndim != 1:
            raise SchemaError(f"Scan.from_polar: angles {angles.shape} and ranges {ranges.shape} must be equal 1-D shapes")
        if not np.all(np.isfinite(angles)):
            raise SchemaError("Scan.from_polar: angles must be finite")
        hit = np.isfinite(ranges) & (ranges > 0.0)
        dist_q2 = np.where(hit, np.rint(np.where(hit, ranges, 0.0) * 1000.0 * Q2_PER_MM), 0.0)
        dist_q2 = np.clip(dist_q2, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        angle_q14 = np.rint(robot_rad_to_device_deg(angles, lidar_yaw_rad) * Q14_PER_DEG).astype(np.int64) % 65536
        if quality is None:
            qual = np.where(dist_q2 > 0, 188, 0).astype(np.uint8)
        else:
            qual = np.where(dist_q2 > 0, np.asarray(quality), 0).astype(np.uint8)
        flag = np.zeros(angles.size, dtype=np.uint8)
        if flag.size:
            flag[0] = FLAG_START
        return cls(stamp=float(stamp), seq=int(seq), source=source, scan_time=float(scan_time),
                   angle_z_q14=angle_q14.astype(np.uint16), dist_mm_q2=dist_q2, quality=qual, flag=flag)


# --------------------------------------------------------------------------- small messages


@dataclass
class Twist(Message):
    """Velocity command in the robot frame: vx, vy [m/s] (vy only on omni bases), wz [rad/s, CCW]."""

    TYPE: ClassVar[str] = "Twist"
    stamp: float
    vx: float
    vy: float = 0.0
    wz: float = 0.0
    source: str = "teleop"

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "vx": float(self.vx), "vy": float(self.vy),
                                "wz": float(self.wz), "source": self.source})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Twist":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), vx=get_float(b, "vx", key), vy=get_float(b, "vy", key, 0.0),
                   wz=get_float(b, "wz", key, 0.0), source=get_str(b, "source", key, "other"))


POSE_STATUSES = ("matched", "predicted", "rejected", "lost")


@dataclass
class Pose(Message):
    """Robot pose in the map frame: x, y [m], theta [rad CCW from +x]; score 0..1; update_ms [ms];
    status (one of POSE_STATUSES): matched = scan matched; predicted = motion prior only (scan
    skipped); rejected = a match was found but refused; lost = localization has no fix."""

    TYPE: ClassVar[str] = "Pose"
    stamp: float
    seq: int
    x: float
    y: float
    theta: float
    score: float = 1.0
    update_ms: float = 0.0
    status: str = "matched"

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "seq": int(self.seq), "x": float(self.x),
                                "y": float(self.y), "theta": float(self.theta), "score": float(self.score),
                                "update_ms": float(self.update_ms), "status": self.status})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Pose":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), seq=get_int(b, "seq", key), x=get_float(b, "x", key),
                   y=get_float(b, "y", key), theta=get_float(b, "theta", key), score=get_float(b, "score", key, 1.0),
                   update_ms=get_float(b, "update_ms", key, 0.0),
                   status=get_str(b, "status", key, "matched", choices=POSE_STATUSES))


@dataclass
class Odometry(Message):
    """Wheel odometry of a base with encoders: pose x, y [m], theta [rad] in the odom frame (drifts;
    only differences are used), velocities vx, vy [m/s], wz [rad/s] in the robot frame, and cov, the
    3x3 row-major covariance of (x, y, theta) [m^2, m^2, rad^2] (f8[9])."""

    TYPE: ClassVar[str] = "Odometry"
    stamp: float
    x: float
    y: float
    theta: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    cov: np.ndarray = field(default_factory=lambda: np.zeros(9))

    def encode(self) -> bytes:
        cov = np.asarray(self.cov, dtype=np.float64).reshape(-1)
        return pack(self.TYPE, {"stamp": float(self.stamp), "x": float(self.x), "y": float(self.y),
                                "theta": float(self.theta), "vx": float(self.vx), "vy": float(self.vy),
                                "wz": float(self.wz), "cov": array_to_bin(cov, "<f8")})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Odometry":
        b = unpack(payload, key, cls.TYPE)
        cov = get_array(b, "cov", key, "<f8", 9) if "cov" in b else np.zeros(9)
        check_finite_array(cov, "cov", key)
        return cls(stamp=get_float(b, "stamp", key), x=get_float(b, "x", key), y=get_float(b, "y", key),
                   theta=get_float(b, "theta", key), vx=get_float(b, "vx", key, 0.0), vy=get_float(b, "vy", key, 0.0),
                   wz=get_float(b, "wz", key, 0.0), cov=cov.astype(np.float64))


SLAM_MODES = ("mapping", "localizing")
SLAM_STATES = ("tracking", "lost", "relocalizing")


@dataclass
class SlamStatus(Message):
    """SLAM's state: mode (mapping | localizing), state (tracking | lost | relocalizing), pose-graph
    nodes, loop closures accepted, stamp of the last one [s] (0 = none yet), a human-readable message."""

    TYPE: ClassVar[str] = "SlamStatus"
    stamp: float
    mode: str
    state: str
    nodes: int = 0
    loop_closures: int = 0
    last_closure_stamp: float = 0.0
    message: str = ""

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "mode": self.mode, "state": self.state,
                                "nodes": int(self.nodes), "loop_closures": int(self.loop_closures),
                                "last_closure_stamp": float(self.last_closure_stamp), "message": self.message})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "SlamStatus":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), mode=get_str(b, "mode", key, choices=SLAM_MODES),
                   state=get_str(b, "state", key, choices=SLAM_STATES), nodes=get_int(b, "nodes", key, 0, minimum=0),
                   loop_closures=get_int(b, "loop_closures", key, 0, minimum=0),
                   last_closure_stamp=get_float(b, "last_closure_stamp", key, 0.0),
                   message=get_str(b, "message", key, ""))


SAFETY_STATES = ("ok", "slowed", "stopped", "stale")


@dataclass
class SafetyStatus(Message):
    """Safety layer state: state (ok | slowed | stopped | stale), nearest obstacle from the footprint
    [m] (inf encoded as -1: no return), the command source driving now ("" = none), a message."""

    TYPE: ClassVar[str] = "SafetyStatus"
    stamp: float
    state: str
    nearest_m: float = -1.0
    source: str = ""
    message: str = ""

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "state": self.state, "nearest_m": float(self.nearest_m),
                                "source": self.source, "message": self.message})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "SafetyStatus":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), state=get_str(b, "state", key, choices=SAFETY_STATES),
                   nearest_m=get_float(b, "nearest_m", key, -1.0), source=get_str(b, "source", key, ""),
                   message=get_str(b, "message", key, ""))


EXPLORE_STATES = ("idle", "exploring", "returning", "done", "stopped", "failed")


@dataclass
class ExploreStatus(Message):
    """Frontier exploration: state (one of EXPLORE_STATES), frontiers left, explored (known free)
    area [m^2], distance driven since start [m], a message."""

    TYPE: ClassVar[str] = "ExploreStatus"
    stamp: float
    state: str
    frontiers: int = 0
    explored_m2: float = 0.0
    distance_m: float = 0.0
    message: str = ""

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "state": self.state, "frontiers": int(self.frontiers),
                                "explored_m2": float(self.explored_m2), "distance_m": float(self.distance_m),
                                "message": self.message})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "ExploreStatus":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), state=get_str(b, "state", key, choices=EXPLORE_STATES),
                   frontiers=get_int(b, "frontiers", key, 0, minimum=0),
                   explored_m2=get_float(b, "explored_m2", key, 0.0), distance_m=get_float(b, "distance_m", key, 0.0),
                   message=get_str(b, "message", key, ""))


def _parse_json_object(payload: bytes, key: str) -> dict[str, Any] | None:
    """A UTF-8 JSON object, or None when the payload does not look like one."""
    text = bytes(payload).lstrip()
    if not text.startswith(b"{"):
        return None
    try:
        body = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
        raise SchemaError(f"{where(key)}: not valid JSON ({exc})") from exc
    if not isinstance(body, dict):
        raise SchemaError(f"{where(key)}: JSON goal must be an object")
    return body


@dataclass
class Goal(Message):
    """Navigation goal in the map frame: x, y [m], optional theta [rad], optional stamp [s].

    Decodes from msgpack or from a UTF-8 JSON object such as ``{"x": 2.0, "y": 1.5}``.
    """

    TYPE: ClassVar[str] = "Goal"
    x: float
    y: float
    theta: float | None = None
    stamp: float | None = None

    def encode(self) -> bytes:
        body: dict[str, Any] = {"x": float(self.x), "y": float(self.y)}
        if self.theta is not None:
            body["theta"] = float(self.theta)
        if self.stamp is not None:
            body["stamp"] = float(self.stamp)
        return pack(self.TYPE, body)

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Goal":
        body = _parse_json_object(payload, key) if isinstance(payload, (bytes, bytearray)) else None
        if body is None:
            body = unpack(payload, key, cls.TYPE, require_version=False)
        return cls(x=get_float(body, "x", key), y=get_float(body, "y", key), theta=get_opt_float(body, "theta", key),
                   stamp=get_opt_float(body, "stamp", key))


NAV_STATES = ("idle", "navigating", "reached", "no_path", "blocked", "canceled")


@dataclass
class NavStatus(Message):
    """Planner state: state (one of NAV_STATES), goal {x, y} [m, map] or None, remaining_m [m]."""

    TYPE: ClassVar[str] = "NavStatus"
    stamp: float
    state: str
    goal: dict[str, float] | None = None
    remaining_m: float = 0.0
    replans: int = 0
    message: str = ""

    def encode(self) -> bytes:
        goal = None if self.goal is None else {"x": float(self.goal["x"]), "y": float(self.goal["y"])}
        return pack(self.TYPE, {"stamp": float(self.stamp), "state": self.state, "goal": goal,
                                "remaining_m": float(self.remaining_m), "replans": int(self.replans),
                                "message": self.message})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "NavStatus":
        b = unpack(payload, key, cls.TYPE)
        goal = b.get("goal")
        if goal is not None:
            if not isinstance(goal, dict):
                raise SchemaError(f"{where(key, 'goal')}: must be a map {{x, y}} or nil")
            goal = {"x": get_float(goal, "x", key), "y": get_float(goal, "y", key)}
        return cls(stamp=get_float(b, "stamp", key), state=get_str(b, "state", key, choices=NAV_STATES), goal=goal,
                   remaining_m=get_float(b, "remaining_m", key, 0.0), replans=get_int(b, "replans", key, 0, minimum=0),
                   message=get_str(b, "message", key, ""))


@dataclass
class Truth(Message):
    """Simulator ground truth: pose (map frame, m / rad), velocity (robot frame), collisions (count)."""

    TYPE: ClassVar[str] = "Truth"
    stamp: float
    x: float
    y: float
    theta: float
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    collisions: int = 0

    def encode(self) -> bytes:
        return pack(self.TYPE, {"stamp": float(self.stamp), "x": float(self.x), "y": float(self.y),
                                "theta": float(self.theta), "vx": float(self.vx), "vy": float(self.vy),
                                "wz": float(self.wz), "collisions": int(self.collisions)})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Truth":
        b = unpack(payload, key, cls.TYPE)
        return cls(stamp=get_float(b, "stamp", key), x=get_float(b, "x", key), y=get_float(b, "y", key),
                   theta=get_float(b, "theta", key), vx=get_float(b, "vx", key, 0.0), vy=get_float(b, "vy", key, 0.0),
                   wz=get_float(b, "wz", key, 0.0), collisions=get_int(b, "collisions", key, 0, minimum=0))


DEVICE_STATES = ("connected", "disconnected", "error")


@dataclass
class DeviceStatus(Message):
    """A1M8 driver state; health 0 good, 1 warning, 2 error; counts since the driver started."""

    TYPE: ClassVar[str] = "DeviceStatus"
    stamp: float
    state: str
    port: str = ""
    model: str = ""
    firmware: str = ""
    hardware: str = ""
    serial: str = ""
    health: int = 0
    error_code: int = 0
    scan_mode: str = ""
    scans: int = 0
    bad_bytes: int = 0
    message: str = ""
    dropped_samples: int = 0  # decoded samples not published: untrusted (lost neighbours, garbage)

    _STR = ("port", "model", "firmware", "hardware", "serial", "scan_mode", "message")
    _INT = ("health", "error_code", "scans", "bad_bytes", "dropped_samples")

    def encode(self) -> bytes:
        body: dict[str, Any] = {"stamp": float(self.stamp), "state": self.state}
        body.update({n: str(getattr(self, n)) for n in self._STR})
        body.update({n: int(getattr(self, n)) for n in self._INT})
        return pack(self.TYPE, body)

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "DeviceStatus":
        b = unpack(payload, key, cls.TYPE)
        kw: dict[str, Any] = {n: get_str(b, n, key, "") for n in cls._STR}
        kw.update({n: get_int(b, n, key, 0, minimum=0) for n in cls._INT})
        return cls(stamp=get_float(b, "stamp", key), state=get_str(b, "state", key, choices=DEVICE_STATES), **kw)


# --------------------------------------------------------------------------- grids and paths


COMPRESS_ABOVE_BYTES = 16 * 1024
MAX_GRID_CELLS = 64 * 1024 * 1024  # 400 m x 400 m at 0.05 m; larger grids are refused on decode


def _encode_cells(data: np.ndarray, dtype: str, compression: str) -> tuple[bytes, str]:
    raw = array_to_bin(data, dtype)
    if compression == "auto":
        compression = "zlib" if len(raw) > COMPRESS_ABOVE_BYTES else "none"
    if compression == "zlib":
        return zlib.compress(raw, 1), "zlib"
    if compression != "none":
        raise SchemaError(f"compression must be 'auto', 'zlib' or 'none', got {compression!r}")
    return raw, "none"


def _decode_cells(b: dict[str, Any], key: str, dtype: str, width: int, height: int) -> np.ndarray:
    compression = get_str(b, "compression", key, "none", choices=("none", "zlib"))
    raw = req(b, "data", key)
    if not isinstance(raw, (bytes, bytearray)):
        raise SchemaError(f"{where(key, 'data')}: must be binary, got {type(raw).__name__}")
    if width * height > MAX_GRID_CELLS:
        raise SchemaError(f"{where(key, 'width')}: {width} x {height} cells is more than the {MAX_GRID_CELLS} allowed")
    if compression == "zlib":
        expected = width * height * np.dtype(dtype).itemsize
        try:
            inflater = zlib.decompressobj()
            raw = inflater.decompress(raw, expected + 1)  # never inflate past the declared size (zip bombs)
        except zlib.error as exc:
            raise SchemaError(f"{where(key, 'data')}: bad zlib data ({exc})") from exc
    data = get_array({"data": raw}, "data", key, dtype, width * height)
    return data.reshape(height, width)


def _grid_header(b: dict[str, Any], key: str) -> dict[str, Any]:
    resolution = get_float(b, "resolution", key)
    if resolution <= 0:
        raise SchemaError(f"{where(key, 'resolution')}: must be > 0, got {resolution}")
    return {"resolution": resolution, "width": get_int(b, "width", key, minimum=0),
            "height": get_int(b, "height", key, minimum=0), "origin_x": get_float(b, "origin_x", key),
            "origin_y": get_float(b, "origin_y", key)}


class _GridGeometry:
    """Cell <-> map-frame conversions and encoding shared by OccupancyGrid and CellGrid (row 0 = lowest y)."""

    TYPE: ClassVar[str]
    stamp: float
    resolution: float
    width: int
    height: int
    origin_x: float
    origin_y: float
    data: np.ndarray

    def _encode_grid(self, extra: dict[str, Any], dtype: str, compression: str) -> bytes:
        if self.data.shape != (self.height, self.width):
            raise SchemaError(f"{where('', 'data')}: shape {self.data.shape} != (height, width) ({self.height}, {self.width})")
        raw, used = _encode_cells(self.data, dtype, compression)
        body = {"stamp": float(self.stamp), **extra, "resolution": float(self.resolution), "width": int(self.width),
                "height": int(self.height), "origin_x": float(self.origin_x), "origin_y": float(self.origin_y),
                "data": raw, "compression": used}
        return pack(self.TYPE, body)

    def world_to_cell(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple[Any, Any]:
        """Map-frame metres -> fractional (row, col); floor() gives the cell index."""
        return ((np.asarray(y) - self.origin_y) / self.resolution, (np.asarray(x) - self.origin_x) / self.resolution)

    def cell_to_world(self, row: float | np.ndarray, col: float | np.ndarray) -> tuple[Any, Any]:
        """(row, col) cell index -> map-frame metres of the cell centre."""
        return (self.origin_x + (np.asarray(col) + 0.5) * self.resolution,
                self.origin_y + (np.asarray(row) + 0.5) * self.resolution)


@dataclass(eq=False)
class OccupancyGrid(Message, _GridGeometry):
    """ROS nav_msgs/OccupancyGrid semantics.

    resolution  [m/cell]; width, height [cells]
    origin_x, origin_y  map-frame position of cell (0,0)'s outer corner [m]
    data        i1[height, width], row-major, row 0 at the lowest y; -1 unknown, 0..100 occupancy %
    On the wire ``data`` may be zlib-compressed (``compression``).
    """

    TYPE: ClassVar[str] = "OccupancyGrid"
    stamp: float
    seq: int
    resolution: float
    width: int
    height: int
    origin_x: float
    origin_y: float
    data: np.ndarray = field(repr=False)

    def encode(self, compression: str = "auto") -> bytes:
        return self._encode_grid({"seq": int(self.seq)}, "i1", compression)

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "OccupancyGrid":
        b = unpack(payload, key, cls.TYPE)
        h = _grid_header(b, key)
        data = _decode_cells(b, key, "i1", h["width"], h["height"])
        if data.size and (data.min() < -1 or data.max() > 100):
            raise SchemaError(f"{where(key, 'data')}: values must be -1 or 0..100")
        return cls(stamp=get_float(b, "stamp", key), seq=get_int(b, "seq", key), data=data, **h)


@dataclass(eq=False)
class CellGrid(Message, _GridGeometry):
    """The planner's cell decomposition; cell side = safety distance [m].

    data u1[height, width], row 0 at the lowest y: 0 free, 1 occupied, 2 unknown.
    """

    TYPE: ClassVar[str] = "CellGrid"
    FREE: ClassVar[int] = 0
    OCCUPIED: ClassVar[int] = 1
    UNKNOWN: ClassVar[int] = 2
    stamp: float
    resolution: float
    width: int
    height: int
    origin_x: float
    origin_y: float
    data: np.ndarray = field(repr=False)

    def encode(self, compression: str = "auto") -> bytes:
        return self._encode_grid({}, "u1", compression)

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "CellGrid":
        b = unpack(payload, key, cls.TYPE)
        h = _grid_header(b, key)
        data = _decode_cells(b, key, "u1", h["width"], h["height"])
        if data.size and data.max() > 2:
            raise SchemaError(f"{where(key, 'data')}: values must be 0 (free), 1 (occupied) or 2 (unknown)")
        return cls(stamp=get_float(b, "stamp", key), data=data, **h)


@dataclass(eq=False)
class Path(Message):
    """Planned path: points f4[N, 2] (x, y) in the map frame [m], length_m [m], cells (count),
    plan_ms (A* time [ms]), heuristic (manhattan | euclidean | octile)."""

    TYPE: ClassVar[str] = "Path"
    stamp: float
    points: np.ndarray
    length_m: float = 0.0
    cells: int = 0
    plan_ms: float = 0.0
    heuristic: str = ""

    def encode(self) -> bytes:
        pts = np.asarray(self.points, dtype=np.float32).reshape(-1, 2)
        return pack(self.TYPE, {"stamp": float(self.stamp), "points": array_to_bin(pts, "<f4"),
                                "length_m": float(self.length_m), "cells": int(self.cells),
                                "plan_ms": float(self.plan_ms), "heuristic": self.heuristic})

    @classmethod
    def decode(cls, payload: bytes, key: str = "") -> "Path":
        b = unpack(payload, key, cls.TYPE)
        flat = get_array(b, "points", key, "<f4")
        if flat.size % 2:
            raise SchemaError(f"{where(key, 'points')}: {flat.size} floats is not a list of (x, y) pairs")
        check_finite_array(flat, "points", key)
        return cls(stamp=get_float(b, "stamp", key), points=flat.reshape(-1, 2),
                   length_m=get_float(b, "length_m", key, 0.0), cells=get_int(b, "cells", key, 0, minimum=0),
                   plan_ms=get_float(b, "plan_ms", key, 0.0), heuristic=get_str(b, "heuristic", key, ""))


ALL_MESSAGES: tuple[type[Message], ...] = (Scan, Twist, Pose, Goal, NavStatus, Truth, DeviceStatus,
                                           OccupancyGrid, CellGrid, Path, Odometry, SlamStatus, SafetyStatus,
                                           ExploreStatus)


def to_jsonable(msg: Message) -> dict[str, Any]:
    """Plain dict of a message, arrays as lists (what ``lasernav echo`` prints)."""
    return msg.to_jsonable()


def as_finite(value: Any, name: str) -> float:
    """Validate one user-supplied number (CLI helpers)."""
    return as_float(value, name, "")
