"""Imports: CARMEN logs (via the one CARMEN reader) and ROS 2 bags written here with rosbags."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas import device_deg_to_robot_rad
from services.logs.importer import import_carmen, import_rosbag
from services.logs.mcap_io import read_all
from services.logs.rosbag import RosbagError

REPO = Path(__file__).resolve().parents[3]
CARMEN_DIR = Path("/work/shared/data/carmen")

CARMEN = """\
PARAM robot_frontlaser_offset 0.1 nohost 0
PARAM robot_front_laser_max 8.0 nohost 0
ODOM 0 0 0 0 0 0 10.0 host 10.0
ODOM 0.5 0.0 0.0 0.2 0 0 10.5 host 10.5
FLASER 5 1.0 2.0 8.0 3.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 10.1 host 10.1
FLASER 5 1.5 2.5 8.0 3.5 4.0 1.0 0.0 1.5708 1.0 0.0 1.5708 11.0 host 11.0
"""


def test_carmen_scans_reference_and_odometry(tmp_path):
    src = tmp_path / "tiny.log"
    src.write_text(CARMEN)
    counts = import_carmen(str(src), str(tmp_path / "tiny.mcap"))
    assert counts == {"scan": 2, "reference/pose": 2, "odom": 2}
    msgs, report = read_all(tmp_path / "tiny.mcap")
    assert report.complete and report.metadata["source"] == "carmen"
    assert [m.key for m in msgs] == ["odom", "scan", "reference/pose", "odom", "scan", "reference/pose"]
    scan = [m.decode() for m in msgs if m.key == "scan"]
    a, r = scan[0].to_polar()
    # 8.0 = max range and 0.0: no return; the others at -90, -45, 45 deg
    np.testing.assert_allclose(np.sort(a), np.radians([-90, -45, 45]), atol=1e-4)
    np.testing.assert_allclose(r[np.argsort(a)], [1.0, 2.0, 3.0], atol=3e-4)
    assert scan[1].stamp == 11.0 and scan[1].source == "carmen"
    ref = [m.decode() for m in msgs if m.key == "reference/pose"]
    # the laser's pose: 0.1 m ahead of the robot pose (1, 0, 90 deg) -> (1, 0.1)
    assert (ref[1].x, ref[1].y) == pytest.approx((1.0, 0.1), abs=1e-4) and ref[1].theta == pytest.approx(1.5708)
    odom = [m.decode() for m in msgs if m.key == "odom"]
    assert (odom[1].x, odom[1].stamp) == (pytest.approx(0.6), 10.5)


@pytest.mark.skipif(not CARMEN_DIR.is_dir(), reason="shared CARMEN logs not on this machine")
def test_shared_carmen_logs_import_via_the_cli(tmp_path):
    for src in sorted(CARMEN_DIR.glob("*.log.gz")):
        out = tmp_path / (src.name.split(".")[0] + ".mcap")
        proc = subprocess.run([sys.executable, "-m", "services.cli", "import", "carmen", str(src), "-o", str(out)],
                              capture_output=True, text=True, timeout=120, cwd=REPO)
        assert proc.returncode == 0, proc.stderr
        msgs, report = read_all(out)
        keys = {m.key for m in msgs}
        assert report.complete and keys == {"scan", "reference/pose", "odom"}
        stamps = [m.stamp_s for m in msgs if m.key == "scan"]
        assert len(stamps) > 200 and np.all(np.diff(stamps) > 0)


def _write_ros2_bag(path: Path, n: int = 12):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    LaserScan, Odometry = T["sensor_msgs/msg/LaserScan"], T["nav_msgs/msg/Odometry"]
    PoseStamped, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    PWC, TWC = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
    Twist, Vec3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(3)
    sent = []
    with Writer(path, version=9) as w:
        c_scan = w.add_connection("/scan", LaserScan.__msgtype__, typestore=ts)
        c_odom = w.add_connection("/odom", Odometry.__msgtype__, typestore=ts)
        c_gt = w.add_connection("/ground_truth", PoseStamped.__msgtype__, typestore=ts)
        for i in range(n):
            sec, nsec = 1000 + i // 10, (i % 10) * 100_000_000
            t_ns = sec * 1_000_000_000 + nsec
            hdr = Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="laser")
            ranges = rng.uniform(0.3, 10.0, 360).astype(np.float32)
            ranges[::17] = np.inf
            ranges[5] = 0.05                      # below range_min: no return
            ranges[6] = 25.0                      # above range_max: no return
            scan = LaserScan(header=hdr, angle_min=-math.pi, angle_max=math.pi - math.radians(1),
                             angle_increment=math.radians(1.0), time_increment=0.0, scan_time=0.1,
                             range_min=0.1, range_max=20.0, ranges=ranges, intensities=np.zeros(0, np.float32))
            w.write(c_scan, t_ns, ts.serialize_cdr(scan, LaserScan.__msgtype__))
            yaw = 0.1 * i
            q = Quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
            pose = Pose(position=Point(x=0.2 * i, y=-0.1 * i, z=0.0), orientation=q)
            cov = np.zeros(36)
            cov[0], cov[7], cov[35] = 0.01, 0.02, 0.03
            odom = Odometry(header=hdr, child_frame_id="base_link", pose=PWC(pose=pose, covariance=cov),
                            twist=TWC(twist=Twist(linear=Vec3(x=0.5, y=0.0, z=0.0), angular=Vec3(x=0, y=0, z=0.2)),
                                      covariance=np.zeros(36)))
            w.write(c_odom, t_ns + 1, ts.serialize_cdr(odom, Odometry.__msgtype__))
            gt = PoseStamped(header=hdr, pose=pose)
            w.write(c_gt, t_ns + 2, ts.serialize_cdr(gt, PoseStamped.__msgtype__))
            sent.append((sec + nsec * 1e-9, ranges.astype(np.float64), 0.2 * i, -0.1 * i, yaw))
    return sent


def test_ros2_bag_imports_to_the_same_scans(tmp_path):
    bag = tmp_path / "bag"
    sent = _write_ros2_bag(bag)
    counts, topics = import_rosbag(str(bag), str(tmp_path / "bag.mcap"))
    assert (topics.scan, topics.odom, topics.reference) == ("/scan", "/odom", "/ground_truth")
    assert counts == {"scan": 12, "odom": 12, "reference/pose": 12}
    msgs, report = read_all(tmp_path / "bag.mcap")
    assert report.complete and report.metadata["source"] == "rosbag"
    scans = [m.decode() for m in msgs if m.key == "scan"]
    angles_in = -math.pi + math.radians(1.0) * np.arange(360)
    for scan, (stamp, ranges, *_p) in zip(scans, sent):
        assert scan.stamp == pytest.approx(stamp, abs=1e-9) and len(scan) == 360 and scan.source == "rosbag"
        got_a = device_deg_to_robot_rad(scan.device_angles_deg())
        got_r = scan.ranges_m()
        # same beams in the same order: angles within the q14 quantum, ranges within 0.25 mm
        d = (got_a - angles_in + math.pi) % (2 * math.pi) - math.pi
        assert np.abs(d).max() < math.radians(90 / 16384)
        valid = np.isfinite(ranges) & (ranges >= 0.1) & (ranges <= 20.0)
        np.testing.assert_array_equal(got_r > 0, valid)
        np.testing.assert_allclose(got_r[valid], ranges[valid], atol=1.3e-4)
    odom = [m.decode() for m in msgs if m.key == "odom"]
    ref = [m.decode() for m in msgs if m.key == "reference/pose"]
    for o, g, (_s, _r, x, y, yaw) in zip(odom, ref, sent):
        assert (o.x, o.y, o.theta, o.vx, o.wz) == pytest.approx((x, y, math.atan2(math.sin(yaw), math.cos(yaw)), 0.5, 0.2))
        assert o.cov.reshape(3, 3).diagonal() == pytest.approx([0.01, 0.02, 0.03])
        assert (g.x, g.y) == pytest.approx((x, y))


def test_rosbag_errors_are_clear(tmp_path):
    with pytest.raises(RosbagError, match="no such bag"):
        import_rosbag(str(tmp_path / "nope"), str(tmp_path / "x.mcap"))
    bag = tmp_path / "bag"
    _write_ros2_bag(bag, n=2)
    with pytest.raises(RosbagError, match="not in the bag"):
        import_rosbag(str(bag), str(tmp_path / "x.mcap"), scan_topic="/laser")
    with pytest.raises(RosbagError, match="expected"):
        import_rosbag(str(bag), str(tmp_path / "x.mcap"), scan_topic="/odom")
    proc = subprocess.run([sys.executable, "-m", "services.cli", "import", "rosbag", str(tmp_path / "nope"),
                           "-o", str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "no such bag" in proc.stderr


def test_ros1_bag_imports_too(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    LaserScan = T["sensor_msgs/msg/LaserScan"]
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    bag = tmp_path / "run.bag"
    ranges = np.linspace(0.5, 5.0, 181).astype(np.float32)
    with Writer(bag) as w:
        conn = w.add_connection("/base_scan", LaserScan.__msgtype__, typestore=ts)
        for i in range(5):
            msg = LaserScan(header=Header(seq=i, stamp=Time(sec=50 + i, nanosec=0), frame_id="laser"),
                            angle_min=-math.pi / 2, angle_max=math.pi / 2, angle_increment=math.pi / 180,
                            time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=30.0,
                            ranges=ranges, intensities=np.zeros(0, np.float32))
            w.write(conn, (50 + i) * 1_000_000_000, ts.serialize_ros1(msg, LaserScan.__msgtype__))
    counts, topics = import_rosbag(str(bag), str(tmp_path / "run.mcap"))
    assert topics.scan == "/base_scan" and topics.odom is None and counts == {"scan": 5}
    msgs, _ = read_all(tmp_path / "run.mcap")
    scan = msgs[-1].decode()
    a, r = scan.to_polar()
    assert scan.stamp == 54.0 and len(a) == 181
    order = np.argsort(a)
    np.testing.assert_allclose(a[order], np.linspace(-math.pi / 2, math.pi / 2, 181), atol=1e-4)
    np.testing.assert_allclose(r[order], ranges, atol=1.3e-4)


@pytest.mark.skipif(not CARMEN_DIR.is_dir(), reason="shared CARMEN logs not on this machine")
def test_imported_carmen_log_replays_close_to_its_reference(tmp_path):
    """Import conventions (beam order, laser offset, frames) checked end to end by SLAM accuracy."""
    import json

    out = tmp_path / "freiburg.mcap"
    import_carmen(str(CARMEN_DIR / "freiburg-101-corrected.log.gz"), str(out))
    proc = subprocess.run([sys.executable, "-m", "services.cli", "slam", "--replay", str(out), "--range-max-m", "30",
                           "--replay-max-scans", "60", "--no-progress"],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert figures["prior"] == "odom" and figures["accuracy"]["reference"] == "reference/pose"
    assert figures["accuracy"]["evaluated_scans"] == 60 and figures["accuracy"]["length_m"] > 30
    assert figures["accuracy"]["ate_rmse_m"] < 0.3 and figures["accuracy"]["mean_heading_err_deg"] < 2.0
