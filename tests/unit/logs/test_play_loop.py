"""`lasernav play --loop`: stamps shifted per pass so they keep increasing."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from schemas import OccupancyGrid, Pose, Scan
from services.logs.mcap_io import LogWriter, read_all
from services.logs.play import loop_period_s, shift_stamp


def _log(tmp_path, n=8, dt=0.1, t0=1.8e9):
    path = tmp_path / "loop.mcap"
    with LogWriter(path) as w:
        for i in range(n):
            w.write_message("scan", Scan.from_polar(np.linspace(0, 6, 50), np.full(50, 2.0 + i), stamp=t0 + dt * i,
                                                    seq=i, source="sim", scan_time=dt))
            w.write_message("pose", Pose(stamp=t0 + dt * i + 0.01, seq=i, x=float(i), y=0.0, theta=0.0))
    return read_all(path)[0]


def test_period_is_the_span_plus_one_mean_interval(tmp_path):
    msgs = _log(tmp_path)
    span = 0.7 + 0.01                                    # first scan .. last pose
    assert loop_period_s(msgs) == pytest.approx(span + span / (len(msgs) - 1), abs=1e-6)
    assert loop_period_s(msgs[:1]) == pytest.approx(1.0)  # one message: 1 s per pass
    assert loop_period_s([]) == 0.0


def test_shift_moves_only_the_top_level_stamp(tmp_path):
    msgs = _log(tmp_path)
    d = loop_period_s(msgs)
    for k in (1, 2, 5):
        shifted = [shift_stamp(m.payload, k * d) for m in msgs]
        for m, p in zip(msgs, shifted):
            a, b = (Scan if m.key == "scan" else Pose).decode(m.payload), (Scan if m.key == "scan" else Pose).decode(p)
            assert b.stamp == pytest.approx(a.stamp + k * d, abs=1e-6)
            assert b.seq == a.seq
            if m.key == "scan":
                np.testing.assert_array_equal(a.ranges_m(), b.ranges_m())
                np.testing.assert_array_equal(a.device_angles_deg(), b.device_angles_deg())
            else:
                assert (b.x, b.y, b.theta) == (a.x, a.y, a.theta)
    # every pass's stamps come after the previous pass's, per key and overall
    stamps = [Pose.decode(shift_stamp(m.payload, k * d)).stamp if m.key == "pose" else
              Scan.decode(shift_stamp(m.payload, k * d)).stamp for k in range(3) for m in msgs]
    assert np.all(np.diff(stamps) > 0)
    assert shift_stamp(msgs[0].payload, 0.0) is msgs[0].payload     # pass 0: unchanged bytes


def test_shift_leaves_payloads_without_a_stamp_alone():
    grid = OccupancyGrid(stamp=0.0, seq=1, resolution=0.1, width=2, height=2, origin_x=0, origin_y=0,
                         data=np.zeros((2, 2), np.int8)).encode()
    assert shift_stamp(grid, 10.0) == grid                      # stamp 0 = none
    assert shift_stamp(b'{"x": 1, "y": 2}', 10.0) == b'{"x": 1, "y": 2}'   # JSON goal
    no_stamp = msgpack.packb({"t": "Goal", "x": 1.0})
    assert shift_stamp(no_stamp, 10.0) == no_stamp
    assert shift_stamp(msgpack.packb([1, 2]), 3.0) == msgpack.packb([1, 2])
