"""The CARMEN reader on small hand-written logs (FLASER, RLASER, ROBOTLASER1, ODOM, PARAM, .gz)."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from services.logs.carmen import CarmenFormatError, flaser_angles, read_carmen

LOG = """\
# message formats defined: PARAM SYNC ODOM FLASER RLASER
PARAM robot_frontlaser_offset -0.04 nohost 0
PARAM robot_front_laser_max 8.0 nohost 0
ODOM 0 0 0 0 0 0 10.0 host 10.0
ODOM 0.1 0.0 0.05 0.2 0 0 10.5 host 10.5
FLASER 5 1.0 2.0 8.0 3.0 0.0 1.0 2.0 0.5 1.1 2.1 0.6 11.0 host 11.0
NEFF 30
RLASER 3 1.0 1.0 1.0 1.0 2.0 0.5 1.1 2.1 0.6 11.1 host 11.1
ROBOTLASER1 0 -1.0 2.0 0.5 4.0 0.01 0 5 0.5 1.5 4.0 2.5 3.5 0 2.0 3.2 1.5708 2.0 3.0 1.5708 0 0 0 0 0 12.0 host 12.0
FLASER 3 1.0 broken
ODOM 1 2 3 bad
"""


def test_reads_a_hand_written_log(tmp_path):
    f = tmp_path / "small.log"
    f.write_text(LOG)
    log = read_carmen(f)
    assert log.params["robot_frontlaser_offset"] == "-0.04"
    assert log.front_laser_offset == (-0.04, 0.0, 0.0)
    assert log.odom == [(10.0, 0.0, 0.0, 0.0), (10.5, 0.1, 0.0, 0.05)]
    assert log.skipped_lines == 2                       # the broken FLASER and ODOM lines
    assert [s.kind for s in log.scans] == ["FLASER", "ROBOTLASER1"]   # RLASER off by default
    fl, rl = log.scans
    assert fl.stamp == 11.0 and fl.pose == (1.0, 2.0, 0.5) and fl.odom == (1.1, 2.1, 0.6)
    np.testing.assert_allclose(fl.angles_rad, np.radians([-90, -45, 0, 45, 90]))
    np.testing.assert_allclose(fl.ranges_m, [1.0, 2.0, 8.0, 3.0, 0.0])
    assert fl.max_range_m == 8.0                        # from the PARAM
    assert fl.valid.tolist() == [True, True, False, True, False]   # max range and 0: no return
    # ROBOTLASER1: angles and max range from the line; laser 0.2 m ahead of the robot (robot faces +y)
    np.testing.assert_allclose(rl.angles_rad, [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert rl.max_range_m == 4.0 and rl.valid.tolist() == [True, True, False, True, True]
    assert rl.pose == (2.0, 3.0, 1.5708) and rl.stamp == 12.0
    np.testing.assert_allclose(rl.laser_offset, (0.2, 0.0, 0.0), atol=1e-4)


def test_gzip_rear_laser_fov_and_inferred_max(tmp_path):
    text = "\n".join(l for l in LOG.splitlines() if not l.startswith("PARAM robot_front_laser_max"))
    f = tmp_path / "small.log.gz"
    with gzip.open(f, "wt") as g:
        g.write(text + "\n")
    log = read_carmen(f, include_rear=True, fov_rad=math.radians(100))
    fl, rear = log.scans[0], log.scans[1]
    assert rear.kind == "RLASER"
    np.testing.assert_allclose(rear.angles_rad, math.pi + np.radians([-50, 0, 50]))
    np.testing.assert_allclose(fl.angles_rad, np.radians([-50, -25, 0, 25, 50]))
    # no max-range PARAM: FLASER/RLASER readings are not saturated (8.0 occurs once) -> no limit
    assert math.isinf(fl.max_range_m) and fl.valid.sum() == 4
    assert read_carmen(f, max_range_m=2.5).scans[0].valid.tolist() == [True, True, False, False, False]


def test_even_beam_counts_are_centred_and_saturation_is_inferred(tmp_path):
    np.testing.assert_allclose(flaser_angles(4, math.pi), np.radians([-67.5, -22.5, 22.5, 67.5]))
    lines = [f"FLASER 4 1.0 81.91 2.0 81.91 {k} 0 0 {k} 0 0 {k}.0 h {k}.0" for k in range(3)]
    f = tmp_path / "sat.log"
    f.write_text("\n".join(lines) + "\n")
    log = read_carmen(f)
    assert len(log.scans) == 3 and log.odom == []
    assert log.scans[2].pose == (2.0, 0.0, 0.0)
    assert log.scans[0].max_range_m == pytest.approx(0.99 * 81.91)
    assert log.scans[0].valid.tolist() == [True, False, True, False]


def test_not_a_log_is_one_clear_error(tmp_path):
    f = tmp_path / "x.log"
    f.write_text("hello\nworld\n")
    with pytest.raises(CarmenFormatError, match="no laser lines"):
        read_carmen(f)
    with pytest.raises(CarmenFormatError, match="no such file"):
        read_carmen(tmp_path / "missing.log.gz")


def test_reads_the_shared_real_logs_when_present():
    from pathlib import Path
    d = Path("/work/shared/data/carmen")
    files = sorted(d.glob("*.log.gz")) if d.is_dir() else []
    if not files:
        pytest.skip("shared CARMEN logs not on this machine")
    log = read_carmen(d / "freiburg-101-corrected.log.gz")
    assert len(log.scans) == 292 and len(log.scans[0].ranges_m) == 360 and len(log.odom) == 4569
    assert 0.9 < log.scans[0].valid.mean() <= 1.0
