"""The CARMEN log reader (FLASER / RLASER / ROBOTLASER1 / RAWLASERn / ODOM / PARAM; .log or .log.gz).

One record a line, space-separated (CARMEN logger format):

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp``
  (``RLASER`` the same for the rear laser): ranges [m] over a field of view centred on the
  laser's front, right to left (CCW). The line carries no angles: the FOV is ``fov_rad``
  (default 180 deg) with ``n`` beams centred on the front (an odd count has a beam straight
  ahead and one at each end, an even count is offset by half a step). RLASER angles are
  turned by pi (the rear laser looks backwards).
- ``ROBOTLASER1 laser_type start_angle fov angular_resolution max_range accuracy remission_mode
  n r1..rn n_remissions e1..em laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv
  forward_safety side_safety turn_axis ipc_timestamp hostname logger_timestamp``: angles
  ``start_angle + i * angular_resolution`` in the laser frame; the laser's pose relative to
  the robot pose gives ``CarmenScan.laser_offset``.
- ``RAWLASER1..4`` like ROBOTLASER1 up to the remissions, without poses: ``pose`` and ``odom``
  are the latest ODOM pose before the line (None before the first ODOM).
- ``ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp``.
- ``PARAM name value`` (e.g. ``robot_frontlaser_offset``, the laser's forward offset [m]).
Other records (NEFF, SYNC, TRUEPOS, comments) are skipped.

Frames: ``angles_rad`` are in the laser frame for ROBOTLASER1 (apply ``laser_offset``) and in
the robot frame for FLASER (CARMEN puts the front laser ``robot_frontlaser_offset`` metres ahead
of the robot centre, yaw 0; ``CarmenLog.front_laser_offset``). Poses: the map/odometry frame,
x, y [m], theta [rad] CCW.

No return: a reading ``>= max_range_m`` (or ``<= 0``) is "no return" (``CarmenScan.valid``).
FLASER lines do not carry the maximum range: it is ``max_range_m`` if given, else the
``robot_front_laser_max`` / ``laser_front_laser_max`` PARAM, else inferred as 99 % of the
log's largest reading when that reading repeats (a saturated sensor), else infinity.

In the Radish "corrected" logs (e.g. ../shared/data/carmen/) the pose and the odometry on a
laser line are both the corrected (reference) pose, and the ODOM lines pass through the laser
lines' corrected poses too: these files hold no raw odometry (see docs/slam.md).
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

Pose3 = tuple[float, float, float]


class CarmenFormatError(ValueError):
    """The file is not a readable CARMEN log; the message names the file and line."""


@dataclass(frozen=True)
class CarmenScan:
    """One laser line. ``stamp`` [s] (ipc timestamp); ``ranges_m`` f8[N]; ``angles_rad`` f8[N]
    CCW (robot frame for FLASER/RLASER, laser frame for ROBOTLASER1/RAWLASER); ``pose`` the
    line's reference pose (x, y, theta), ``odom`` its odometry pose; ``laser_offset`` the laser
    pose in the robot frame (x, y, yaw) when the line gives it."""

    stamp: float
    ranges_m: np.ndarray
    angles_rad: np.ndarray
    max_range_m: float
    pose: Pose3 | None
    odom: Pose3 | None
    kind: str = "FLASER"
    laser_offset: Pose3 | None = None

    @property
    def valid(self) -> np.ndarray:
        """bool[N]: a return (finite, > 0 and < max_range_m)."""
        r = self.ranges_m
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r > 0) & (r < self.max_range_m)


@dataclass
class CarmenLog:
    """A parsed log: laser lines in file order, ODOM lines as (stamp, x, y, theta), PARAMs."""

    scans: list[CarmenScan] = field(default_factory=list)
    odom: list[tuple[float, float, float, float]] = field(default_factory=list)
    params: dict[str, str] = field(default_factory=dict)
    skipped_lines: int = 0          # malformed laser/ODOM lines (not other record types)

    @property
    def front_laser_offset(self) -> Pose3:
        """The FLASER's mount pose in the robot frame (robot_frontlaser_offset [m] ahead, yaw 0)."""
        try:
            return (float(self.params.get("robot_frontlaser_offset", "0").split()[0]), 0.0, 0.0)
        except ValueError:
            return (0.0, 0.0, 0.0)


def flaser_angles(n: int, fov_rad: float = math.pi) -> np.ndarray:
    """Beam angles [rad] of an n-beam FLASER line over fov_rad, right to left, centred on 0."""
    if n <= 0:
        return np.zeros(0)
    step = fov_rad / (n - 1) if n % 2 == 1 and n > 1 else fov_rad / n
    return (np.arange(n) - (n - 1) / 2.0) * step


def _open(path: Path):
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    return gzip.open(path, "rt", errors="replace") if gz else open(path, "rt", errors="replace")


def _floats(tok: list[str]) -> list[float]:
    return [float(t) for t in tok]


def read_carmen(path: str | Path, *, fov_rad: float = math.pi, max_range_m: float | None = None,
                include_rear: bool = False) -> CarmenLog:
    """Parse a CARMEN log (.log or .log.gz, detected by content).

    fov_rad: the FLASER/RLASER field of view (the lines do not say). max_range_m: readings at or
    beyond are no return (default: from PARAMs or inferred, see the module docstring).
    include_rear: keep RLASER lines (off: most SLAM uses the front laser only).
    Malformed laser/ODOM lines are counted in ``skipped_lines``; a file with no laser line at all
    raises CarmenFormatError.
    """
    p = Path(path)
    if not p.is_file():
        raise CarmenFormatError(f"{p}: no such file (give a CARMEN .log or .log.gz)")
    log = CarmenLog()
    raw: list[tuple] = []           # (kind, stamp, ranges, angles, explicit max, pose, odom, offset)
    last_odom: Pose3 | None = None
    try:
        with _open(p) as f:
            for line in f:
                tok = line.split()
                if not tok or tok[0].startswith("#"):
                    continue
                kind = tok[0]
                try:
                    if kind == "PARAM" and len(tok) >= 3:
                        # "PARAM name value [host stamp]"; a value may hold spaces (rare): keep all but host/stamp
                        val = tok[2:-2] if len(tok) >= 5 else tok[2:]
                        log.params[tok[1]] = " ".join(val)
                    elif kind == "ODOM":
                        v = _floats(tok[1:8])
                        if len(v) < 7:
                            raise ValueError("short ODOM line")
                        last_odom = (v[0], v[1], v[2])
                        log.odom.append((v[6], v[0], v[1], v[2]))
                    elif kind in ("FLASER", "RLASER"):
                        n = int(tok[1])
                        r = np.array(_floats(tok[2:2 + n]))
                        rest = _floats(tok[2 + n:2 + n + 7])
                        if len(r) != n or len(rest) < 7:
                            raise ValueError("short laser line")
                        a = flaser_angles(n, fov_rad)
                        if kind == "RLASER":
                            if not include_rear:
                                continue
                            a = a + math.pi
                        raw.append((kind, rest[6], r, a, None, tuple(rest[0:3]), tuple(rest[3:6]), None))
                    elif kind == "ROBOTLASER1":
                        start, fov, res, mr = _floats(tok[2:6])
                        n = int(tok[8])
                        r = np.array(_floats(tok[9:9 + n]))
                        m = int(tok[9 + n])
                        rest = _floats(tok[10 + n + m:10 + n + m + 12])
                        if len(r) != n or len(rest) < 12:
                            raise ValueError("short ROBOTLASER1 line")
                        lp, rp = tuple(rest[0:3]), tuple(rest[3:6])
                        c, s = math.cos(rp[2]), math.sin(rp[2])
                        dx, dy = lp[0] - rp[0], lp[1] - rp[1]
                        off = (c * dx + s * dy, -s * dx + c * dy,
                               math.atan2(math.sin(lp[2] - rp[2]), math.cos(lp[2] - rp[2])))
                        a = start + res * np.arange(n)
                        raw.append((kind, rest[11], r, a, mr if mr > 0 else None, rp, rp, off))
                    elif kind.startswith("RAWLASER") and kind[8:].isdigit():
                        start, fov, res, mr = _floats(tok[2:6])
                        n = int(tok[8])
                        r = np.array(_floats(tok[9:9 + n]))
                        m = int(tok[9 + n])
                        rest = _floats(tok[10 + n + m:11 + n + m])
                        if len(r) != n or len(rest) < 1:
                            raise ValueError("short RAWLASER line")
                        a = start + res * np.arange(n)
                        raw.append((kind, rest[0], r, a, mr if mr > 0 else None, last_odom, last_odom, None))
                except (ValueError, IndexError):
                    if kind in ("ODOM", "FLASER", "RLASER", "ROBOTLASER1") or kind.startswith("RAWLASER"):
                        log.skipped_lines += 1
    except (OSError, EOFError, UnicodeError) as exc:
        raise CarmenFormatError(f"{p}: cannot read ({exc})") from exc
    if not raw:
        raise CarmenFormatError(f"{p}: no laser lines (FLASER / RLASER / ROBOTLASER1 / RAWLASERn); "
                                f"is it a CARMEN log?")
    default_max = _default_max(log.params, raw, max_range_m)
    for kind, stamp, r, a, mr, pose, odom, off in raw:
        use = max_range_m if max_range_m is not None else (mr if mr is not None else default_max)
        log.scans.append(CarmenScan(float(stamp), r, a, float(use), pose, odom, kind, off))
    return log


def _default_max(params: dict[str, str], raw: list[tuple], given: float | None) -> float:
    if given is not None:
        return float(given)
    for name in ("robot_front_laser_max", "laser_front_laser_max"):
        try:
            return float(params[name].split()[0])
        except (KeyError, ValueError, IndexError):
            pass
    flat = np.concatenate([x[2] for x in raw if x[4] is None] or [np.zeros(0)])
    flat = flat[np.isfinite(flat)]
    if len(flat) == 0:
        return math.inf
    top = float(flat.max())
    if top > 0 and int((flat >= top - 1e-9).sum()) >= 2:
        return 0.99 * top
    return math.inf
