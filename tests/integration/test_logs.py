"""Record / play / replay / Foxglove bridge / map save on a real router with real sim and slam processes."""

from __future__ import annotations

import asyncio
import json
import math
import re
import signal
import struct
import threading
import time

import numpy as np
import pytest

from schemas import Pose, Scan, Twist, keys
from services.logs.mcap_io import read_all
from tests.conftest import open_client_bus
from tests.helpers import Collector, declared, free_port, wait_for

pytestmark = pytest.mark.integration


def start_stack(services, client, slam: bool = True):
    procs = [services.start("sim", "--map", "generic", "--start", "2,2,0", "--seed", "1")]
    want = {"sim"}
    if slam:
        procs.append(services.start("slam", "--initial-pose", "2,2,0"))
        want.add("slam")
    wait_for(lambda: want <= client.bus.alive_services(0.5) or not all(p.alive() for p in procs), 30.0,
             what="stack liveliness")
    for p in procs:
        assert p.alive(), p.log()
    return procs


class Driver:
    """Publishes a slow curve on cmd_vel at 10 Hz until stopped (the command rate, not a sync)."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.wait(0.1):
            self.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.25, vy=0.0, wz=0.25))

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *_exc):
        self.stop.set()
        self.thread.join(5)


def recorded_scan_seqs(path) -> list[int]:
    """The scan seqs in a log being written (tolerant read: it has no footer yet)."""
    from services.logs.mcap_io import LogError

    try:
        msgs, _report = read_all(path, keys=["scan"], warn=lambda _text: None)
    except LogError:  # not created yet
        return []
    return [m.decode().seq for m in msgs]


def wait_recording(proc):
    wait_for(lambda: "recording" in proc.log() or not proc.alive(), 30.0, what="recorder subscribed")
    assert proc.alive(), proc.log()


def test_record_a_real_run_play_it_into_slam_and_match_slam_replay(services, client, router, tmp_path):
    start_stack(services, client)
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    out = tmp_path / "run.mcap"
    view = tmp_path / "view.mcap"
    rec = services.start("record", "-o", str(out), "--quiet", "--foxglove", str(view))
    wait_recording(rec)
    with Driver(client.bus):
        scans.clear()
        scans.wait(33, timeout_s=60.0)      # 30 plus a margin for the first ones (below)
        seen = [s.seq for s in scans.items]
        # Ctrl-C drops what has not reached the recorder yet, and on a loaded machine it may lag the
        # test by a few scans: wait until its file (chunks closed every --flush-s) holds all the test saw
        wait_for(lambda: seen[-1] in recorded_scan_seqs(out), 30.0, interval_s=0.2,
                 what=f"scan {seen[-1]} in the recorder's file")
    # Ctrl-C closes the file cleanly
    rec.popen.send_signal(signal.SIGINT)
    assert rec.popen.wait(20) == 0, rec.log()
    assert "recorded" in rec.log() and "foxglove view" in rec.log()
    from mcap.reader import make_reader

    with open(view, "rb") as f:
        fox = make_reader(f).get_summary()
    assert {"foxglove.LaserScan", "foxglove.Grid", "foxglove.PoseInFrame"} <= {s.name for s in fox.schemas.values()}
    msgs, report = read_all(out)
    assert report.complete and report.namespace == "robot"
    by_key: dict[str, list] = {}
    for m in msgs:
        by_key.setdefault(m.key, []).append(m)
    assert {"scan", "pose", "sim/truth", "map", "cmd_vel", "sim/map"} <= set(by_key), sorted(by_key)
    assert {m.type_name for m in by_key["scan"]} == {"Scan"} and {m.type_name for m in by_key["map"]} == {"OccupancyGrid"}
    rec_scans = [m.decode() for m in by_key["scan"]]
    seqs = [s.seq for s in rec_scans]
    assert len(seqs) >= 30 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))     # none lost, in order
    # all the test saw, recorded: but the first one or two, in flight to the test when the recorder's
    # subscription reached the router (its "recording" line follows a round trip through the router)
    assert set(seen[2:]) <= set(seqs)
    for key in ("scan", "pose", "sim/truth", "cmd_vel"):
        for m in by_key[key]:
            assert m.publish_time_ns == int(round(m.decode().stamp * 1e9))           # producer stamp kept
            assert m.log_time_ns >= m.publish_time_ns - int(0.5e9)                   # received after produced
        t = [m.log_time_ns for m in by_key[key]]
        assert t == sorted(t) or np.mean(np.diff(t) >= 0) > 0.95
    assert len(by_key["sim/truth"]) > 3 * len(by_key["scan"])                        # 30 Hz vs 7 Hz

    # slam --replay on the file (no bus)
    maps = tmp_path / "maps" / "run"
    proc = services.run("slam", "--replay", str(out), "--initial-pose", "2,2,0", "-o", str(maps),
                        "--no-progress", bus=False, timeout_s=300)
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert figures["timing"]["scans"] == len(rec_scans)
    assert figures["accuracy"]["ate_rmse_m"] < 0.1
    replayed = np.loadtxt(str(maps) + ".trajectory.csv", delimiter=",", skiprows=1, ndmin=2)

    # the same file played (lockstep) into a fresh SLAM process on another namespace
    ns = "replay"
    rbus = open_client_bus(router, ns, "test-replay")
    try:
        slam2 = services.start("slam", "--initial-pose", "2,2,0", namespace=ns)
        wait_for(lambda: "slam" in rbus.alive_services(0.5) or not slam2.alive(), 30.0, what="replay slam")
        assert slam2.alive(), slam2.log()
        poses = Collector(Pose)
        rbus.subscribe(keys.POSE, Pose, poses)
        declared(rbus)    # the subscriber's route reaches the router before play starts
        play = services.run("play", str(out), "--keys", "scan", "--rate", "0", "--namespace", ns,
                            "--no-progress", timeout_s=300)
        assert play.returncode == 0, play.stderr
        assert f"played {len(rec_scans)} messages" in play.stdout
        live = poses.wait(len(rec_scans), timeout_s=60.0)
    finally:
        rbus.close()
    live_xyz = np.array([(p.stamp, p.x, p.y, p.theta) for p in live])
    assert len(live_xyz) == len(replayed)
    np.testing.assert_allclose(live_xyz[:, 0], replayed[:, 0], atol=2e-6)
    np.testing.assert_allclose(live_xyz[:, 1:], replayed[:, 1:4], atol=2e-5)          # CSV has 5 decimals
    # and exactly, against the replay core in this process
    from services.logs.replay import load_input, replay_slam
    from services.slam.options import SlamOptions

    core = replay_slam(load_input(str(out)), SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    np.testing.assert_allclose(live_xyz[:, 1:], core.poses, atol=1e-9, rtol=0)

    # map save from the live bus (the first slam, still running)
    saved = services.run("map", "save", str(tmp_path / "live"), timeout_s=60)
    assert saved.returncode == 0, saved.stderr
    from services.maps.map_io import load_map

    assert load_map(str(tmp_path / "live.yaml")).occupied.any()


def test_kill_loses_at_most_about_a_second_and_disk_errors_are_clear(services, client, tmp_path):
    start_stack(services, client, slam=False)
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    out = tmp_path / "killed.mcap"
    rec = services.start("record", "-o", str(out), "--quiet", "scan", "sim/truth")
    wait_recording(rec)
    scans.clear()
    scans.wait(25, timeout_s=60.0)
    last_seen = scans.last.seq
    rec.popen.send_signal(signal.SIGKILL)
    rec.popen.wait(10)
    warnings: list[str] = []
    msgs, report = read_all(out, warn=warnings.append)
    assert not report.complete and len(warnings) == 1 and "ends early" in warnings[0]
    got = [m.decode().seq for m in msgs if m.key == "scan"]
    assert {m.key for m in msgs} == {"scan", "sim/truth"}
    # chunks close every second: what is lost is the last ~1 s (generous bound for a loaded machine: 3 s)
    assert got and last_seen - got[-1] <= 3 * 7, (last_seen, got[-1])
    info = services.run("info", str(out), bus=False)
    assert info.returncode == 0 and "Closed cleanly:    NO" in info.stdout and "warning" in info.stderr

    full = services.run("record", "-o", "/dev/full", "--quiet", "--duration-s", "30", timeout_s=60)
    assert full.returncode == 1
    err = [line for line in full.stderr.splitlines() if "lasernav record:" in line]
    assert len(err) == 1 and "disk full" in err[0], full.stderr
    bad = services.run("record", "-o", str(tmp_path / "no" / "dir" / "x.mcap"), timeout_s=60)
    assert bad.returncode == 1 and "cannot create" in bad.stderr and "Traceback" not in bad.stderr


def test_play_selects_keys_and_span_and_serves_latched(services, router, tmp_path):
    from schemas import OccupancyGrid, Truth
    from services.logs.mcap_io import LogWriter

    src = tmp_path / "small.mcap"
    t0 = 1.8e9
    with LogWriter(src) as w:
        w.write_message("map", OccupancyGrid(stamp=t0, seq=1, resolution=0.1, width=4, height=3, origin_x=0,
                                             origin_y=0, data=np.zeros((3, 4), np.int8)))
        for i in range(40):
            w.write_message("pose", Pose(stamp=t0 + 0.05 * i, seq=i, x=float(i), y=0.0, theta=0.0))
            w.write_message("sim/truth", Truth(stamp=t0 + 0.05 * i + 0.001, x=float(i), y=0.0, theta=0.0))
    bus = open_client_bus(router, "p2", "test-play")
    try:
        poses, truths = Collector(Pose), Collector(Truth)
        bus.subscribe(keys.POSE, Pose, poses)
        bus.subscribe(keys.SIM_TRUTH, Truth, truths)
        declared(bus)     # subscriber routes reach the router before play starts
        proc = services.run("play", str(src), "--keys", "pose", "map", "--start", "0.5", "--end", "1.5",
                            "--rate", "4", "--namespace", "p2", "--no-progress", timeout_s=120)
        assert proc.returncode == 0, proc.stderr
        got = poses.wait(21, timeout_s=30.0)
        assert [p.seq for p in got] == list(range(10, 31))            # 0.5 .. 1.5 s of the log, in order
        assert truths.items == []                                     # --keys: not played
        # the latched map is served to a late get while play runs (loop keeps it alive)
        looping = services.start("play", str(src), "--keys", "map", "--loop", "--rate", "1", "--no-progress",
                                 namespace="p2")
        grid = wait_for(lambda: bus.get_latest(keys.MAP, OccupancyGrid, timeout_s=1.0) or not looping.alive(), 30.0,
                        what="latched map from play")
        assert looping.alive(), looping.log()
        assert grid.width == 4 and grid.height == 3
        looping.popen.send_signal(signal.SIGINT)
        looping.popen.wait(20)
        # --loop: each pass's stamps come after the previous pass's (shifted by the played span + one interval)
        poses.clear()
        looped = services.start("play", str(src), "--keys", "pose", "--end", "0.47", "--loop", "--rate", "4",
                                "--no-progress", namespace="p2")
        got = poses.wait(30, timeout_s=60.0)
        looped.popen.send_signal(signal.SIGINT)
        assert looped.popen.wait(20) == 0, looped.log()
        got = got[:30]
        stamps = np.array([p.stamp for p in got])
        assert np.all(np.diff(stamps) > 0), stamps                    # monotonic across the passes
        passes = (stamps - (t0 + 0.05 * np.array([p.seq for p in got]))) / (0.45 + 0.05)
        np.testing.assert_allclose(passes, np.round(passes), atol=1e-5)   # pass k: shifted by k x (span + interval)
        assert passes.min() > -0.5 and np.round(passes).max() >= 2, passes
        assert all(0 <= p.seq <= 9 for p in got)
    finally:
        bus.close()


async def _foxglove_client(port: int, enough, timeout_s: float) -> tuple[str, dict, dict]:
    """Subscribe to every channel the bridge advertises; read until ``enough(topics, counts)`` (or the
    timeout) and return the subprotocol, the channels by topic and (count, [(log time, size)]) by topic."""
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        channels: dict[int, dict] = {}
        counts: dict[int, int] = {}
        times: dict[int, list] = {}
        subscribed: dict[int, int] = {}
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while loop.time() < end and not enough({c["topic"] for c in channels.values()},
                                                 {channels[c]["topic"]: n for c, n in counts.items()}):
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                body = json.loads(frame)
                new = [c for c in body.get("channels", []) if c["id"] not in channels]
                for c in new:
                    channels[c["id"]] = c
                if new:
                    subs = [{"id": 100 + c["id"], "channelId": c["id"]} for c in new]
                    subscribed.update({s["id"]: s["channelId"] for s in subs})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame and frame[0] == 0x01:                   # MessageData: op, subscription id, log time, payload
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                cid = subscribed[sub_id]
                counts[cid] = counts.get(cid, 0) + 1
                times.setdefault(cid, []).append((log_time, len(frame) - 13))
        return ws.subprotocol, {c["topic"]: c for c in channels.values()}, \
            {channels[c]["topic"]: (n, times[c]) for c, n in counts.items()}


def test_live_foxglove_bridge_seen_by_a_real_websocket_client(services, client):
    start_stack(services, client)
    port = free_port()
    bridge = services.start("foxglove", "--port", str(port))
    wait_for(lambda: "foxglove bridge: ws://" in bridge.log() or not bridge.alive(), 30.0, what="bridge listening")
    assert bridge.alive(), bridge.log()
    expect = {"/scan": "foxglove.LaserScan", "/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
              "/map": "foxglove.Grid", "/sim/truth": "foxglove.PoseInFrame"}

    def enough(topics, counts):
        return (set(expect) <= topics and counts.get("/scan", 0) >= 5 and counts.get("/pose", 0) >= 5
                and counts.get("/sim/truth", 0) > counts["/scan"])

    with Driver(client.bus):
        proto, channels, data = asyncio.run(_foxglove_client(port, enough, 60.0))
    assert proto in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    for topic, schema in expect.items():
        assert topic in channels, sorted(channels)
        assert channels[topic]["schemaName"] == schema and channels[topic]["encoding"] == "protobuf"
    n_scan, scan_frames = data["/scan"]
    assert n_scan >= 5 and all(size > 500 for _t, size in scan_frames)          # ~540 ranges each
    stamps = [t for t, _s in scan_frames]
    assert stamps == sorted(stamps)
    assert data["/pose"][0] >= 5 and data["/sim/truth"][0] > data["/scan"][0]
    bridge.popen.send_signal(signal.SIGINT)
    assert bridge.popen.wait(20) == 0, bridge.log()
    assert re.search(r"/scan \d+", bridge.log())
