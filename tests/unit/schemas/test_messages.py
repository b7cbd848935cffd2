"""Round trips and validation of every message in schemas/."""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import (ALL_MESSAGES, CellGrid, DeviceStatus, ExploreStatus, Goal, NavStatus, OccupancyGrid, Odometry,
                     Path, Pose, SafetyStatus, Scan, SchemaError, SlamStatus, Truth, Twist, device_deg_to_robot_rad, robot_rad_to_device_deg, to_jsonable)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


def sample_messages():
    rng = np.random.default_rng(1)
    n = 571
    scan = Scan(stamp=12.5, seq=3, source="sim", scan_time=0.142,
                angle_z_q14=rng.integers(0, 65536, n, dtype=np.uint16), dist_mm_q2=rng.integers(0, 32000, n, dtype=np.uint32),
                quality=rng.integers(0, 256, n, dtype=np.uint8), flag=np.r_[1, np.zeros(n - 1)].astype(np.uint8))
    grid = OccupancyGrid(1.0, 2, 0.05, 640, 480, -16.0, -12.0,
                         rng.choice(np.array([-1, 0, 100], np.int8), size=(480, 640)))
    cells = CellGrid(1.0, 0.3, 40, 30, -6.0, -4.5, rng.integers(0, 3, (30, 40), dtype=np.uint8))
    return [
        scan, grid, cells,
        Twist(1.0, 0.3, -0.1, 0.5, "planner"), Pose(2.0, 5, 1.0, -2.0, 3.1, 0.9, 3.2),
        Goal(2.0, 1.5), Goal(2.0, 1.5, theta=0.5, stamp=9.0),
        NavStatus(3.0, "navigating", {"x": 1.0, "y": 2.0}, 4.5, 12, "ok"), NavStatus(3.0, "idle"),
        Truth(4.0, 1.0, 2.0, 0.1, 0.2, 0.0, 0.3, 4),
        DeviceStatus(5.0, "connected", "/dev/ttyUSB0", "A1M8 (0x18)", "1.29", "7", "ABCDEF", 0, 0, "express", 10, 3, ""),
        Path(6.0, rng.normal(size=(17, 2)).astype(np.float32), 4.2, 17, 0.4, "octile"),
        Pose(2.0, 6, 1.0, -2.0, 3.1, 0.2, 1.0, "rejected"),
        Odometry(7.0, 1.0, 2.0, 0.3, 0.2, 0.0, 0.1, np.diag([0.01, 0.01, 0.002]).ravel()),
        SlamStatus(8.0, "localizing", "relocalizing", 12, 3, 7.5, "searching the whole map"),
        SafetyStatus(9.0, "slowed", 0.42, "planner", "obstacle ahead"),
        ExploreStatus(10.0, "exploring", 4, 55.5, 12.25, "3 blacklisted"),
    ]


def equal(a, b) -> bool:
    ja, jb = to_jsonable(a), to_jsonable(b)
    return json.dumps(ja, sort_keys=True) == json.dumps(jb, sort_keys=True)


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    back = type(msg).decode(msg.encode(), "robot/x")
    assert equal(msg, back)


def test_every_message_is_covered():
    assert {type(m) for m in sample_messages()} == set(ALL_MESSAGES)


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: type(m).__name__)
def test_truncated_and_garbage_raise_schema_error(msg):
    payload = msg.encode()
    cls = type(msg)
    for cut in (0, 1, len(payload) // 2, len(payload) - 1):
        with pytest.raises(SchemaError):
            cls.decode(payload[:cut], "robot/x")
    for garbage in (b"\xc1", b"hello world", msgpack.packb([1, 2, 3]), msgpack.packb({"v": 99}), b"\xff" * 40):
        with pytest.raises(SchemaError):
            cls.decode(garbage, "robot/x")


@pytest.mark.parametrize("cls,field", [(Twist, "vx"), (Pose, "x"), (Truth, "theta"), (NavStatus, "remaining_m")])
def test_nan_and_inf_rejected_naming_key_and_field(cls, field):
    msg = next(m for m in sample_messages() if type(m) is cls)
    body = msgpack.unpackb(msg.encode())
    for bad in (float("nan"), float("inf")):
        body[field] = bad
        with pytest.raises(SchemaError, match=rf"robot/k.*{field}"):
            cls.decode(msgpack.packb(body), "robot/k")


def test_missing_field_and_wrong_type_named():
    body = msgpack.unpackb(Pose(1, 2, 3, 4, 5).encode())
    del body["y"]
    with pytest.raises(SchemaError, match="field 'y': missing"):
        Pose.decode(msgpack.packb(body), "robot/pose")
    body = msgpack.unpackb(Twist(1, 2).encode())
    body["vx"] = "fast"
    with pytest.raises(SchemaError, match="'vx': must be a number"):
        Twist.decode(msgpack.packb(body))


def test_array_length_mismatch_rejected():
    scan = sample_messages()[0]
    body = msgpack.unpackb(scan.encode())
    body["quality"] = body["quality"][:-1]
    with pytest.raises(SchemaError, match="quality.*expected 571"):
        Scan.decode(msgpack.packb(body), "robot/scan")
    grid = msgpack.unpackb(sample_messages()[1].encode())
    grid["width"] = 641
    with pytest.raises(SchemaError, match="data"):
        OccupancyGrid.decode(msgpack.packb(grid), "robot/map")


def test_grid_compression_is_used_when_large_and_values_checked():
    grid = sample_messages()[1]
    body = msgpack.unpackb(grid.encode())
    assert body["compression"] == "zlib"
    small = OccupancyGrid(0, 0, 0.05, 4, 2, 0, 0, np.zeros((2, 4), np.int8))
    assert msgpack.unpackb(small.encode())["compression"] == "none"
    body = msgpack.unpackb(small.encode())
    body["data"] = np.full(8, 101, np.int8).tobytes()
    with pytest.raises(SchemaError, match="-1 or 0..100"):
        OccupancyGrid.decode(msgpack.packb(body))


def test_goal_from_json_and_bare_msgpack():
    assert Goal.decode(b'{"x": 2.0, "y": 1.5}') == Goal(2.0, 1.5)
    assert Goal.decode(b'  {"x": 1, "y": -3, "theta": 0.5}') == Goal(1.0, -3.0, 0.5)
    assert Goal.decode(msgpack.packb({"x": 1.0, "y": 2.0})) == Goal(1.0, 2.0)  # zenoh-cli style, no "v"
    for bad in (b'{"x": 1}', b'{"x": "a", "y": 1}', b'{"x": 1, "y": NaN}', b'{not json', b'{"x": 1e999, "y": 0}',
                b'{"x": ' + b"[" * 100000):  # nested too deep for json: RecursionError -> SchemaError
        with pytest.raises(SchemaError):
            Goal.decode(bad, "robot/goal")


def test_grid_geometry_row_zero_is_lowest_y():
    grid = OccupancyGrid(0, 0, 0.1, 10, 5, -1.0, 2.0, np.zeros((5, 10), np.int8))
    x, y = grid.cell_to_world(0, 0)
    assert (x, y) == pytest.approx((-0.95, 2.05))
    row, col = grid.world_to_cell(-0.95, 2.45)
    assert (math.floor(row), math.floor(col)) == (4, 0)


# -- scan conventions -------------------------------------------------------------------


def test_device_angle_convention_left_is_270():
    assert robot_rad_to_device_deg(np.pi / 2) == pytest.approx(270.0)
    assert robot_rad_to_device_deg(-np.pi / 2) == pytest.approx(90.0)
    assert device_deg_to_robot_rad(90.0) == pytest.approx(-np.pi / 2)
    assert robot_rad_to_device_deg(0.0, lidar_yaw_rad=np.pi / 2) == pytest.approx(90.0)


def test_scan_from_polar_quantises_like_the_device_and_drops_no_returns():
    angles = np.array([0.0, 0.5, 1.0, -2.0, 3.0])
    ranges = np.array([1.23456, 0.0, np.nan, 7.9999, np.inf])
    scan = Scan.from_polar(angles, ranges, stamp=1.0, seq=4, scan_time=0.15)
    assert scan.flag.tolist() == [1, 0, 0, 0, 0]
    assert scan.dist_mm_q2.tolist() == [4938, 0, 0, 32000, 0]
    assert scan.quality[1] == scan.quality[2] == scan.quality[4] == 0
    a, r = Scan.decode(scan.encode()).to_polar()
    assert r == pytest.approx([1.2345, 8.0], abs=1e-9)
    assert a == pytest.approx([0.0, -2.0], abs=90 / 16384 * np.pi / 180)
    a2, r2 = scan.to_polar(range_min_m=2.0)
    assert r2.tolist() == [8.0]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(0.15, 12.0)), min_size=1, max_size=50))
def test_scan_polar_round_trip_within_quantisation(samples):
    angles = np.array([s[0] for s in samples])
    ranges = np.array([s[1] for s in samples])
    a, r = Scan.decode(Scan.from_polar(angles, ranges, stamp=0.0).encode()).to_polar()
    assert r == pytest.approx(ranges, abs=0.000126)
    diff = np.angle(np.exp(1j * (a - angles)))
    assert np.all(np.abs(diff) <= np.radians(90 / 16384) * 0.51 + 1e-12)


@settings(max_examples=100, deadline=None)
@given(finite, finite, finite, st.sampled_from(["teleop", "planner", "other"]))
def test_twist_round_trip_property(vx, vy, wz, source):
    twist = Twist(1.0, vx, vy, wz, source)
    assert Twist.decode(twist.encode()) == twist


def test_grid_decode_refuses_zip_bombs_and_huge_sizes():
    import zlib

    bomb = zlib.compress(bytes(50_000_000), 9)  # 50 MB of zeros in ~50 KB
    body = {"v": 1, "t": "OccupancyGrid", "stamp": 0.0, "seq": 0, "resolution": 0.05, "width": 100, "height": 100,
            "origin_x": 0.0, "origin_y": 0.0, "data": bomb, "compression": "zlib"}
    with pytest.raises(SchemaError, match="expected 10000"):
        OccupancyGrid.decode(msgpack.packb(body), "robot/map")
    body.update(width=100_000, height=100_000)
    with pytest.raises(SchemaError, match="more than"):
        OccupancyGrid.decode(msgpack.packb(body), "robot/map")
