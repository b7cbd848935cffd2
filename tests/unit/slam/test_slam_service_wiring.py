"""SlamService wiring without Zenoh: newest scan wins (stale ones counted), bad scans skipped."""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from schemas import Scan, keys
from services.runtime import RateLimitedLog
from services.slam.service import SlamService
from services.slam.slam import Slam


class FakeLatched:
    def __init__(self) -> None:
        self.items = []

    def put(self, msg) -> None:
        self.items.append(msg)


class FakeBus:
    def __init__(self) -> None:
        self.bad = RateLimitedLog(logging.getLogger("test.slam"))
        self.published = []
        self.map = FakeLatched()

    def latched(self, name: str) -> FakeLatched:
        return self.map

    def publish(self, name: str, msg) -> None:
        self.published.append((name, msg))


def square_room_scan(seq: int, stamp: float) -> Scan:
    angles = np.linspace(-math.pi, math.pi, 500, endpoint=False)
    ranges = 2.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))
    return Scan.from_polar(angles, ranges, stamp=stamp, seq=seq)


def make_service() -> tuple[SlamService, FakeBus]:
    bus = FakeBus()
    return SlamService(Slam(), bus, threading.Event(), map_rate_hz=2.0, lidar_yaw_rad=0.0,
                       motion_prior="none"), bus


def test_stale_scans_are_dropped_and_counted_newest_wins():
    service, bus = make_service()
    for seq in range(1, 4):  # three scans arrive before the worker gets to any of them
        service.on_scan(square_room_scan(seq, 100.0 + 0.1 * seq))
    assert service.received == 3 and service.dropped == 2
    assert service._slot.seq == 3  # the newest is the one kept
    assert bus.bad.counts.get("scan:stale") == 2


def test_unusable_scan_is_skipped_and_does_not_move_the_pose():
    service, bus = make_service()
    service.process(square_room_scan(1, 100.0))
    assert service.processed == 1 and bus.published[-1][0] == keys.POSE
    pose_before = service.slam.pose
    empty = Scan.from_polar(np.linspace(-3, 3, 400), np.zeros(400), stamp=100.1, seq=2)
    service.process(empty)
    assert service.skipped == 1 and service.processed == 1
    assert service.slam.pose == pose_before
    assert len(bus.published) == 2 and bus.published[-1][1].status == "predicted"   # visible in the pose
    assert bus.bad.counts.get("scan:unusable") == 1


def test_odometry_prior_is_the_pose_difference_with_the_covariance_growth():
    from schemas import Odometry

    bus = FakeBus()
    service = SlamService(Slam(), bus, threading.Event(), map_rate_hz=2.0, lidar_yaw_rad=0.0, motion_prior="odom")
    assert service.use_odom and not service.use_cmd_vel
    service.on_odom(Odometry(stamp=1.0, x=1.0, y=2.0, theta=math.pi / 2, cov=np.diag([1e-4, 1e-4, 1e-6]).ravel()))
    assert service._odom_prior() is None                        # the first odometry: nothing to diff yet
    service.on_odom(Odometry(stamp=1.2, x=1.0, y=2.3, theta=math.pi / 2 + 0.1,
                             cov=np.diag([1e-4 + 0.0009, 1e-4 + 0.0009, 1e-6 + 0.0004]).ravel()))
    (dx, dy, dth), sigma = service._odom_prior()
    assert abs(dx - 0.3) < 1e-9 and abs(dy) < 1e-9 and abs(dth - 0.1) < 1e-9   # robot frame: straight ahead
    assert abs(sigma[0] - 0.031) < 1e-3 and abs(sigma[1] - 0.02) < 1e-3
    service.process(square_room_scan(1, 100.0))
    assert bus.published[-1][1].status == "matched"
