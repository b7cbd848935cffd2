"""slam --replay on a recorded tour, the Foxglove export re-read with mcap, and the map tools."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas import Goal, NavStatus, OccupancyGrid, Path as PathMsg, Pose
from services.logs.mcap_io import LogWriter, read_all

REPO = Path(__file__).resolve().parents[3]


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.fixture(scope="module")
def tour(tmp_path_factory):
    from services.logs.bench import write_tour

    path = tmp_path_factory.mktemp("tour") / "tour.mcap"
    info = write_tour(str(path), "generic", 4.0)
    return path, info


def test_replay_core_follows_the_truth_and_is_deterministic(tour):
    from services.logs.replay import accuracy, load_input, replay_slam, timing
    from services.slam.options import SlamOptions

    path, info = tour
    inp = load_input(str(path))
    assert len(inp.scans) == info["scans"] and inp.reference_key == "sim/truth"
    options = SlamOptions(initial_x_m=2.0, initial_y_m=2.0)
    a = replay_slam(inp, options)
    b = replay_slam(inp, options)
    np.testing.assert_array_equal(a.poses, b.poses)
    acc = accuracy(a, inp.reference)
    assert acc["evaluated_scans"] == info["scans"] and acc["length_m"] > 3.0
    assert acc["ate_rmse_m"] < 0.1 and acc["mean_heading_err_deg"] < 2.0
    tm = timing(a, inp.span_s)
    assert tm["scans"] == info["scans"] and tm["median_ms"] > 0 and tm["x_real_time"] > 0


def test_slam_replay_cli_writes_map_trajectory_and_json(tour, tmp_path):
    from services.logs.replay import read_trajectory
    from services.maps.map_io import load_map

    path, info = tour
    out = tmp_path / "maps" / "tour"
    proc = cli("slam", "--replay", str(path), "-o", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert figures["timing"]["scans"] == info["scans"]
    assert figures["accuracy"]["reference"] == "sim/truth" and figures["accuracy"]["ate_rmse_m"] < 0.1
    assert "from sim/truth at the first scan" in proc.stdout
    m = load_map(str(out) + ".yaml")
    assert m.occupied.any() and m.free.any()
    traj = read_trajectory(str(out) + ".trajectory.csv")
    assert traj.shape == (info["scans"], 3)
    # a second parameter set on the same file: directly comparable figures
    proc2 = cli("slam", "--replay", str(path), "--matcher", "bruteforce", "--no-progress")
    assert proc2.returncode == 0, proc2.stderr
    f2 = json.loads(proc2.stdout.strip().splitlines()[-1])
    assert f2["matcher"] == "bruteforce" and f2["timing"]["scans"] == info["scans"]
    assert cli("slam", "--replay", str(tmp_path / "none.mcap")).returncode == 1


def _protobuf_fields(buf: bytes) -> dict[int, list]:
    """Top-level fields of a protobuf message (wire types 0, 1, 2, 5): enough to check a LaserScan."""
    out: dict[int, list] = {}
    i = 0

    def varint(i):
        v = shift = 0
        while True:
            b = buf[i]
            v |= (b & 0x7F) << shift
            i += 1
            shift += 7
            if not b & 0x80:
                return v, i

    while i < len(buf):
        key, i = varint(i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            val, i = varint(i)
        elif wire == 1:
            val, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = varint(i)
            val, i = buf[i:i + n], i + n
        elif wire == 5:
            val, i = buf[i:i + 4], i + 4
        else:
            raise AssertionError(f"unexpected wire type {wire}")
        out.setdefault(num, []).append(val)
    return out


def _view_source(path):
    grid = OccupancyGrid(stamp=1.0, seq=1, resolution=0.1, width=30, height=20, origin_x=-1.0, origin_y=-1.0,
                         data=np.full((20, 30), -1, np.int8))
    with LogWriter(path) as w:
        w.write_message("map", grid, 1_000_000_000)
        for i in range(10):
            t = 1.0 + 0.1 * i
            w.write_message("pose", Pose(stamp=t, seq=i, x=0.1 * i, y=0.0, theta=0.0))
            w.write_message("sim/truth", Pose(stamp=t, seq=i, x=0.1 * i, y=0.01, theta=0.0), int(t * 1e9))
        w.write_message("goal", Goal(x=2.0, y=1.0, stamp=1.5))
        w.write_message("path", PathMsg(stamp=1.5, points=np.array([[0, 0], [1, 0.5], [2, 1]], np.float32)))
        w.write_message("nav/status", NavStatus(stamp=1.6, state="navigating", goal={"x": 2.0, "y": 1.0}))
        w.write_message("nav/status", NavStatus(stamp=1.9, state="reached", goal={"x": 2.0, "y": 1.0}))
        w.write("goal/cancel", b"", 2_000_000_000)


def test_foxglove_export_has_the_well_known_schemas_and_counts(tour, tmp_path):
    from mcap.reader import make_reader

    src = tmp_path / "run.mcap"
    _view_source(src)
    path, info = tour                                     # the tour covers LaserScan
    for source, expect in ((src, {"/map": ("foxglove.Grid", 1), "/pose": ("foxglove.PoseInFrame", 10),
                                  "/tf": ("foxglove.FrameTransform", 10), "/sim/truth": ("foxglove.PoseInFrame", 10),
                                  "/goal": ("foxglove.SceneUpdate", 2), "/path": ("foxglove.SceneUpdate", 1),
                                  "/trajectory": ("foxglove.PosesInFrame", 1)}),
                           (path, {"/scan": ("foxglove.LaserScan", info["scans"]),
                                   "/sim/truth": ("foxglove.PoseInFrame", info["scans"]),
                                   "/tf": ("foxglove.FrameTransform", info["scans"])})):
        view = tmp_path / (Path(source).stem + "-view.mcap")
        proc = cli("export", "foxglove", str(source), "-o", str(view))
        assert proc.returncode == 0, proc.stderr
        with open(view, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            counts = summary.statistics.channel_message_counts
            got = {c.topic: (summary.schemas[c.schema_id].name, counts.get(c.id, 0)) for c in summary.channels.values()}
            encodings = {c.message_encoding for c in summary.channels.values()}
            if "/scan" in got:           # decode the LaserScans: foxglove.LaserScan field numbers
                scan_ch = next(c.id for c in summary.channels.values() if c.topic == "/scan")
                tour_scans = [m.decode() for m in read_all(path)[0] if m.key == "scan"]
                checked = 0
                for (_sch, ch, msg), scan in zip(reader.iter_messages(topics=["/scan"]), tour_scans):
                    assert ch.id == scan_ch
                    f = _protobuf_fields(msg.data)
                    assert f[2] == [b"base_link"]                              # frame_id
                    ranges = np.frombuffer(f[6][0], "<f8")                     # packed doubles
                    start, end = (struct.unpack("<d", f[k][0])[0] for k in (4, 5))
                    assert len(ranges) == len(scan) and -np.pi <= start < end <= np.pi
                    a, r = scan.to_polar()
                    np.testing.assert_allclose(np.sort(ranges[np.isfinite(ranges)]), np.sort(r))
                    checked += 1
                assert checked == info["scans"]
        for topic, (schema, n) in expect.items():
            assert got[topic] == (schema, n), (topic, got)
        assert encodings == {"protobuf"}


def test_map_tools_show_and_info(tour, tmp_path):
    import cv2

    src = tmp_path / "run.mcap"
    _view_source(src)
    png = tmp_path / "run.png"
    proc = cli("map", "show", str(src), "-o", str(png), "--scale", "4")
    assert proc.returncode == 0, proc.stderr
    img = cv2.imread(str(png))
    assert img.shape == (80, 120, 3)
    assert "trajectory 10 points" in proc.stdout and "path 3 points" in proc.stdout
    # the path (red, BGR (40, 40, 220)) is drawn; the unknown background stays grey
    red = (img[:, :, 2] > 180) & (img[:, :, 0] < 90)
    assert red.any() and (img == 205).all(axis=2).mean() > 0.5
    proc = cli("map", "info", str(REPO / "maps" / "generic.yaml"), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["resolution_m"] == 0.05 and info["occupied_cells"] > 0 and info["free_m2"] > 10
    bad = cli("map", "show", str(tmp_path / "nope.yaml"), "-o", str(png))
    assert bad.returncode == 1 and "no such file" in bad.stderr


def test_render_map_places_points_in_the_map_frame():
    from services.maps.render import Overlay, map_stats, render_map

    data = np.zeros((10, 20), np.int8)
    data[0, 0] = 100                                        # lowest row, first column = bottom-left
    img = render_map(data, 0.5, -1.0, -2.0, [Overlay(np.array([[9.0 - 0.25, 3.0 - 0.25]]), (0, 0, 255), 1, True)])
    assert tuple(img[9, 0]) == (0, 0, 0)                    # occupied cell drawn at the bottom left
    ys, xs = np.nonzero((img[:, :, 2] == 255) & (img[:, :, 0] == 0))
    assert abs(xs.mean() - 19.5) < 1.5 and abs(ys.mean() - 0.5) < 1.5   # (8.75, 2.75) m: top-right cell
    s = map_stats(data, 0.5)
    assert s["occupied_cells"] == 1 and s["free_cells"] == 199 and s["free_m2"] == pytest.approx(49.75)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_replay_keeps_freed_memory_for_reuse_in_threads():
    """``keep_freed_memory`` (called by replay_slam): a thread that allocates and frees blocks of
    mixed MB sizes reuses them instead of faulting fresh pages in every time."""
    code = """
import resource, sys, threading
import numpy as np
from services.logs.replay import keep_freed_memory
if sys.argv[1] == "1":
    assert keep_freed_memory() and keep_freed_memory()
def work():
    rng = np.random.default_rng(0)
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):
        a = np.ones(int(rng.integers(1 << 15, 1 << 19)))
        del a
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
t = threading.Thread(target=work)
t.start()
t.join()
"""
    faults = {}
    for mode in ("0", "1"):
        out = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, timeout=60, cwd=REPO)
        assert out.returncode == 0, out.stderr
        faults[mode] = int(out.stdout.split()[-1])
    assert faults["1"] < 0.5 * faults["0"], faults
