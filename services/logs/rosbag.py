"""ROS 1 / ROS 2 bags -> lasernav messages (the one place that knows ROS message layouts).

Reads with the pure-Python ``rosbags`` package (``AnyReader``: ROS 1 ``.bag`` files, ROS 2 bag
directories, sqlite3 or mcap storage). Conversions:

- ``sensor_msgs/msg/LaserScan`` -> Scan (key ``scan``): beam i at ``angle_min + i *
  angle_increment`` [rad, laser frame, CCW]; a range that is not finite or outside
  ``[range_min, range_max]`` is no return; stamp = ``header.stamp``; ``scan_time`` kept;
  ``Scan.from_polar`` quantises to the A1M8 fields (q14 angle, q2 mm distance); source ``rosbag``.
  The laser frame is taken as the robot frame (no tf lookup).
- ``nav_msgs/msg/Odometry`` -> Odometry (key ``odom``): pose x, y, yaw of the quaternion,
  twist linear x/y and angular z, covariance of (x, y, yaw) from the 6x6 pose covariance.
- reference poses (key ``reference/pose``, Pose): a ``geometry_msgs/msg/PoseStamped``,
  ``PoseWithCovarianceStamped`` or ``nav_msgs/msg/Odometry`` topic named by ``reference_topic``
  (auto: the first PoseStamped / PoseWithCovarianceStamped topic; odometry is never taken as
  reference unless named).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

LASERSCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped")


class RosbagError(ValueError):
    """The bag cannot be read or holds nothing to import; the message says what to do."""


def yaw_of(q) -> float:
    """Yaw [rad] of a geometry_msgs Quaternion (rotation about z)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp_of(header) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def laserscan_to_scan(msg, seq: int):
    """A sensor_msgs/LaserScan -> schemas.Scan (see the module docstring)."""
    from schemas import Scan

    ranges = np.asarray(msg.ranges, np.float64)
    angles = float(msg.angle_min) + float(msg.angle_increment) * np.arange(ranges.size)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(ranges) & (ranges >= float(msg.range_min)) & (ranges <= float(msg.range_max)) & (ranges > 0)
    return Scan.from_polar(angles, np.where(valid, ranges, 0.0), stamp=stamp_of(msg.header), seq=seq,
                           source="rosbag", scan_time=max(float(msg.scan_time), 0.0))


def odometry_to_odom(msg):
    from schemas import Odometry

    p = msg.pose.pose
    c = np.asarray(msg.pose.covariance, np.float64).reshape(6, 6)
    idx = [0, 1, 5]
    cov = c[np.ix_(idx, idx)].reshape(-1)
    if not np.all(np.isfinite(cov)):
        cov = np.zeros(9)
    t = msg.twist.twist
    return Odometry(stamp=stamp_of(msg.header), x=float(p.position.x), y=float(p.position.y), theta=yaw_of(p.orientation),
                    vx=float(t.linear.x), vy=float(t.linear.y), wz=float(t.angular.z), cov=cov)


def pose_to_reference(msg, msgtype: str, seq: int):
    from schemas import Pose

    if msgtype == "geometry_msgs/msg/PoseStamped":
        p = msg.pose
    else:                                   # PoseWithCovarianceStamped, Odometry
        p = msg.pose.pose
    return Pose(stamp=stamp_of(msg.header), seq=seq, x=float(p.position.x), y=float(p.position.y),
                theta=yaw_of(p.orientation))


@dataclass
class BagTopics:
    scan: str | None
    odom: str | None
    reference: str | None
    all: dict[str, str] = field(default_factory=dict)    # topic -> msgtype


def _choose(topics: dict[str, str], given: str | None, types: tuple[str, ...], what: str) -> str | None:
    if given == "none":
        return None
    if given:
        if given not in topics:
            raise RosbagError(f"{what} topic '{given}' is not in the bag (topics: {', '.join(sorted(topics)) or 'none'})")
        if topics[given] not in types:
            raise RosbagError(f"{what} topic '{given}' is a {topics[given]}, expected {' or '.join(types)}")
        return given
    found = sorted(t for t, ty in topics.items() if ty in types)
    return found[0] if found else None


def convert_bag(path: str | Path, *, scan_topic: str | None = None, odom_topic: str | None = None,
                reference_topic: str | None = None) -> tuple[BagTopics, Iterator[tuple[str, int, object]]]:
    """(chosen topics, iterator of (key, bag time ns, message)) in bag time order."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise RosbagError(f"'{p}': no such bag (give a ROS 1 .bag file or a ROS 2 bag directory)")
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, Exception) as exc:  # rosbags raises several reader-specific errors
        raise RosbagError(f"'{p}': not a readable ROS bag ({type(exc).__name__}: {exc})") from exc
    topics = {c.topic: c.msgtype for c in reader.connections}
    chosen = BagTopics(_choose(topics, scan_topic, (LASERSCAN,), "scan"),
                       _choose(topics, odom_topic, (ODOMETRY,), "odometry"),
                       _choose(topics, reference_topic, POSE_TYPES if not reference_topic else POSE_TYPES + (ODOMETRY,),
                               "reference"), topics)
    if chosen.scan is None:
        reader.close()
        raise RosbagError(f"'{p}': no {LASERSCAN} topic (topics: "
                          f"{', '.join(f'{t} [{ty}]' for t, ty in sorted(topics.items())) or 'none'})")
    if chosen.reference is not None and chosen.reference == chosen.odom:
        chosen.odom = None
    role = {chosen.scan: "scan"}
    if chosen.odom:
        role[chosen.odom] = "odom"
    if chosen.reference:
        role[chosen.reference] = "reference/pose"

    def gen():
        seqs = {k: 0 for k in role.values()}
        try:
            conns = [c for c in reader.connections if c.topic in role]
            for conn, t_ns, raw in reader.messages(connections=conns):
                key = role[conn.topic]
                msg = reader.deserialize(raw, conn.msgtype)
                seqs[key] += 1
                if key == "scan":
                    yield key, t_ns, laserscan_to_scan(msg, seqs[key])
                elif key == "odom":
                    yield key, t_ns, odometry_to_odom(msg)
                else:
                    yield key, t_ns, pose_to_reference(msg, conn.msgtype, seqs[key])
        finally:
            reader.close()

    return chosen, gen()
