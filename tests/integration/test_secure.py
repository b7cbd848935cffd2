"""The secure profile against real router and service processes: usrpwd authentication,
the role ACL (a viewer cannot drive or patch), and the normal stack under the profile."""

from __future__ import annotations

import argparse
import json
import time

import pytest

from schemas import NavStatus, OccupancyGrid, Pose, Scan, Truth, Twist, keys
from services.bus import Bus, BusError
from services.cli import COMMANDS
from services.secure.profile import ProfileOptions, init_profile, role_config
from tests.conftest import Router, Services, _port_open, start_process
from tests.helpers import Collector, free_port, wait_for, wait_ready


def _router(profile, log_dir) -> Router:
    port = free_port()
    proc = start_process("router", ["router", "--zenoh-config", str(profile / "router.json5"),
                                    "--listen", f"tcp/127.0.0.1:{port}"], log_dir)
    wait_for(lambda: _port_open(port) or not proc.alive(), 15.0, what="secure router port")
    assert proc.alive(), proc.log()
    return Router(port, proc)


@pytest.fixture
def profile(tmp_path):
    path = tmp_path / "secure"
    init_profile(path, ProfileOptions())
    return path


@pytest.fixture
def secure_router(profile, log_dir):
    router = _router(profile, log_dir)
    yield router
    router.proc.stop(timeout_s=15.0)


class SecureServices(Services):
    """Services started with their role's client config from the profile."""

    def __init__(self, router, log_dir, profile):
        super().__init__(router, log_dir)
        self.profile = profile

    def start(self, name, *args, namespace="robot"):
        from services.secure.profile import service_flags

        return super().start(name, *args, *service_flags(self.profile, name), namespace=namespace)


@pytest.fixture
def secure_services(secure_router, log_dir, profile):
    svc = SecureServices(secure_router, log_dir, profile)
    yield svc
    svc.stop_all()


def open_bus(router: Router, config=None, name="test", wait_s=10.0) -> Bus:
    args = argparse.Namespace(mode="client", connect=[router.endpoint], listen=None, namespace="robot",
                              zenoh_config=str(config) if config else None, no_multicast_scouting=True,
                              connect_wait_s=wait_s)
    return Bus.open(args, name)


def test_client_without_or_with_wrong_credentials_cannot_connect(secure_router, profile, tmp_path):
    with pytest.raises(BusError):
        open_bus(secure_router, None, wait_s=1.0)
    wrong = tmp_path / "wrong.json5"
    body = json.loads("\n".join(l for l in role_config(profile, "operator").read_text().splitlines()
                                if not l.startswith("//")))
    body["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    wrong.write_text(json.dumps(body))
    with pytest.raises(BusError, match="credentials"):
        open_bus(secure_router, wrong, wait_s=1.0)
    ok = open_bus(secure_router, role_config(profile, "viewer"))
    ok.close()


def _settled(truths: Collector, quiet_s: float = 0.6) -> Truth:
    """The truth once the robot has not moved for ``quiet_s``."""
    def still():
        items = truths.items
        recent = [t for t, at in zip(items, truths.times) if at > time.monotonic() - quiet_s]
        return recent[-1] if len(recent) > 3 and max(abs(t.x - recent[0].x) + abs(t.y - recent[0].y)
                                                      for t in recent) < 1e-6 else None
    return wait_for(still, 15.0, what="robot settled")


def test_viewer_cannot_drive_or_patch_but_reads_and_base_drives(secure_services, secure_router, profile):
    # --secure DIR (LASERNAV_SECURE in compose): the service picks its role's config itself
    sim = Services.start(secure_services, "sim", "--map", "generic", "--secure", str(profile))
    viewer = open_bus(secure_router, role_config(profile, "viewer"), name="cli/viewer")
    operator = open_bus(secure_router, role_config(profile, "operator"), name="cli/operator")
    base = open_bus(secure_router, role_config(profile, "base"), name="sim-driver")
    try:
        truths, scans = Collector(Truth), Collector(Scan)
        viewer.subscribe(keys.SIM_TRUTH, Truth, truths)
        viewer.subscribe(keys.SCAN, Scan, scans)
        wait_for(lambda: sim.alive() and truths.items and scans.items, 30.0, what="viewer reads truth and scans")
        assert "sim" in viewer.alive_services(1.0)
        start = _settled(truths)
        for _ in range(20):  # the viewer tries every command key
            for key in (keys.CMD_VEL, "cmd_vel/teleop", "cmd_vel/planner"):
                viewer.publish(key, Twist(stamp=time.time(), vx=0.4, vy=0.0, wz=1.0, source="teleop"))
            time.sleep(0.02)
        after = _settled(truths)
        assert (after.x, after.y, after.theta) == (start.x, start.y, start.theta), "a viewer drove the robot"
        # patching (or even reading) sim/config is the operator's right only
        assert viewer.query(keys.config_key("sim"), json.dumps({"noise_std_m": 0.1}).encode(), timeout_s=2.0) == []
        assert viewer.query("sim/pose", json.dumps({"x": 3.0, "y": 3.0}).encode(), timeout_s=2.0) == []
        described = json.loads(viewer.get(keys.config_key("sim") + "/describe")[0])
        assert described["max_vx_mps"]["unit"] == "m/s" and described["max_vx_mps"]["read_only"] is True
        values = json.loads(operator.get(keys.config_key("sim"))[0])
        assert values["noise_std_m"] == 0.005
        patched = operator.query(keys.config_key("sim"), json.dumps({"noise_std_m": 0.01}).encode())
        assert patched and patched[0].ok and json.loads(patched[0].payload)["noise_std_m"] == 0.01
        limit = operator.query(keys.config_key("sim"), json.dumps({"max_vx_mps": 2.0}).encode())
        assert limit and not limit[0].ok and "safety limit" in limit[0].payload.decode()
        # nor can a viewer answer gets on another role's latched key (a fake map for the planner)
        viewer.session.declare_queryable("robot/map", lambda q: q.reply("robot/map", b"fake map"))
        time.sleep(0.5)
        assert operator.get(keys.MAP, timeout_s=2.0) == []
        # a base-role client (the safety layer's credentials) may drive: the ACL is what stopped the viewer
        for _ in range(10):
            base.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.3, vy=0.0, wz=0.0, source="safety"))
            time.sleep(0.05)
        wait_for(lambda: abs(truths.last.x - start.x) + abs(truths.last.y - start.y) > 0.05, 10.0,
                 what="base drives the robot")
        assert sim.alive(), sim.log()
    finally:
        for bus in (viewer, operator, base):
            bus.close()


def test_normal_stack_works_under_the_profile(secure_services, secure_router, profile):
    start = "2.0,2.0,0.0"
    for name, args in (("sim", ("--map", "maze", "--start", start)), ("slam", ("--initial-pose", start)),
                       ("planner", ())):
        secure_services.start(name, *args)
    has_safety = "safety" in COMMANDS
    if has_safety:
        secure_services.start("safety")
    viewer = open_bus(secure_router, role_config(profile, "viewer"), name="cli/viewer")
    operator = open_bus(secure_router, role_config(profile, "operator"), name="cli/operator")
    try:
        expected = {"sim", "slam", "planner", *(["safety"] if has_safety else [])}
        wait_for(lambda: expected <= viewer.alive_services(0.5), 60.0, what="stack liveliness")
        poses, status = Collector(Pose), Collector(NavStatus)
        viewer.subscribe(keys.POSE, Pose, poses)
        viewer.subscribe(keys.NAV_STATUS, NavStatus, status)
        poses.wait(3, timeout_s=30.0)
        grid = wait_for(lambda: viewer.get_latest(keys.MAP, OccupancyGrid, timeout_s=1.0), 30.0,
                        what="latched map readable by the viewer")
        assert grid.width > 0
        from schemas import Goal

        wait_ready(operator, "planner")  # its token shows before its goal subscriber; the goal is put once
        operator.publish(keys.GOAL, Goal(x=2.5, y=2.0, stamp=time.time()))
        if has_safety:  # the base obeys the safety layer's cmd_vel: the goal is reached
            wait_for(lambda: status.last is not None and status.last.state == "reached", 60.0, what="goal reached")
        else:  # before the safety layer: the planner navigates, but nav may not put cmd_vel itself
            wait_for(lambda: status.last is not None and status.last.state == "navigating", 30.0,
                     what="planner navigating")
        for proc in secure_services.procs:
            assert proc.alive(), proc.log()
    finally:
        viewer.close()
        operator.close()


def test_mutual_tls_profile(tmp_path, log_dir):
    from services.launch.up import _profile_uses_tls

    profile = tmp_path / "tls"
    init_profile(profile, ProfileOptions(tls=True))
    assert _profile_uses_tls(str(profile))  # `up --secure` keeps such a profile's links on TCP/TLS
    port = free_port()
    proc = start_process("router", ["router", "--zenoh-config", str(profile / "router.json5"),
                                    "--listen", f"tls/127.0.0.1:{port}"], log_dir)
    try:
        wait_for(lambda: _port_open(port) or not proc.alive(), 15.0, what="tls router port")
        assert proc.alive(), proc.log()
        router = Router(port, proc)
        tls_endpoint = f"tls/127.0.0.1:{port}"

        def bus(config, wait_s=10.0):
            args = argparse.Namespace(mode="client", connect=[tls_endpoint], listen=None, namespace="robot",
                                      zenoh_config=str(config) if config else None, no_multicast_scouting=True,
                                      connect_wait_s=wait_s)
            return Bus.open(args, "cli/tls")

        with pytest.raises(BusError):
            bus(None, wait_s=1.0)  # no certificate, no password
        base, viewer = bus(role_config(profile, "base")), bus(role_config(profile, "viewer"))
        try:
            got = Collector(Twist)
            viewer.subscribe(keys.CMD_VEL, Twist, got)
            wait_for(lambda: (base.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.1, vy=0.0, wz=0.0,
                                                               source="x")) or got.items), 10.0,
                     interval_s=0.1, what="twist over mTLS")
        finally:
            base.close()
            viewer.close()
        assert router.proc.alive()
    finally:
        proc.stop(timeout_s=15.0)


def test_up_secure_runs_the_stack_with_role_credentials(profile, tmp_path):
    import signal
    import subprocess

    from services.launch.up import available_services
    from tests.conftest import REPO, _env, lasernav_cmd

    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--port", str(port), "--secure", str(profile),
                                           "--log-dir", str(tmp_path / "logs")),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    try:
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 90.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        router = Router(port, None)  # type: ignore[arg-type]
        with pytest.raises(BusError):
            open_bus(router, None, wait_s=1.0)  # the stack's router wants credentials
        viewer = open_bus(router, role_config(profile, "viewer"), name="cli/viewer")
        try:
            assert {"router", "sim", *available_services()} <= viewer.alive_services(1.0)
        finally:
            viewer.close()
        cmdlines = " ".join(open(f"/proc/{pid}/cmdline").read() for pid in _children(up.pid))
        for role in ("router", "base", "nav"):
            assert f"{role}.json5" in cmdlines
        assert "unixsock-stream/" in cmdlines  # a password profile: the stack's own links are a Unix socket
        up.send_signal(signal.SIGTERM)
        assert up.wait(20) == 0, log_path.read_text()
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


def _children(pid: int) -> list[int]:
    from tests.integration.test_up import descendants

    return sorted(descendants(pid))


def test_router_warns_once_when_exposed_without_auth(log_dir, profile):
    port = free_port()
    exposed = start_process("router", ["router", "--listen", f"tcp/0.0.0.0:{port}", "--no-multicast-scouting"],
                            log_dir)
    try:
        wait_for(lambda: "WITHOUT authentication" in exposed.log() or not exposed.alive(), 15.0, what="warning")
        lines = [l for l in exposed.log().splitlines() if "WITHOUT authentication" in l]
        assert len(lines) == 1 and "WARNING" in lines[0] and "secure init" in lines[0]
    finally:
        exposed.stop(timeout_s=15.0)
    for args in (["--listen", f"tcp/127.0.0.1:{free_port()}"],  # loopback: fine
                 ["--zenoh-config", str(profile / "router.json5"), "--listen", f"tcp/0.0.0.0:{free_port()}"]):
        quiet = start_process("router", ["router", *args, "--no-multicast-scouting"], log_dir)
        try:
            wait_for(lambda: "listening on" in quiet.log() or not quiet.alive(), 15.0, what="router up")
            assert quiet.alive() and "WITHOUT authentication" not in quiet.log(), quiet.log()
        finally:
            quiet.stop(timeout_s=15.0)


def test_recorder_reads_but_cannot_put_and_player_replays_data_but_no_command(secure_services, secure_router,
                                                                             profile, tmp_path):
    """The log tools' roles: `lasernav record --secure` (recorder) records the live stack but nothing it puts
    reaches anyone; `lasernav play --secure` (player) republishes the recorded scans, while the recorded goal
    and teleop Twists are refused by the router (a replayed log cannot drive the robot)."""
    from schemas import Goal
    from services.logs.mcap_io import read_all
    from services.secure.profile import service_flags

    assert service_flags(profile, "cli/record-123")[1].endswith("recorder.json5")
    assert service_flags(profile, "cli/play-9")[1].endswith("player.json5")
    assert service_flags(profile, "cli/foxglove-9")[1].endswith("recorder.json5")
    sim = Services.start(secure_services, "sim", "--map", "generic", "--secure", str(profile))
    viewer = open_bus(secure_router, role_config(profile, "viewer"), name="cli/viewer")
    operator = open_bus(secure_router, role_config(profile, "operator"), name="cli/operator")
    recorder = open_bus(secure_router, role_config(profile, "recorder"), name="cli/record-1")
    player = open_bus(secure_router, role_config(profile, "player"), name="cli/play-1")
    out = tmp_path / "run.mcap"
    try:
        scans, poses, goals, teleops, cmds = (Collector(Scan), Collector(Pose), Collector(Goal), Collector(Twist),
                                              Collector(Twist))
        viewer.subscribe(keys.SCAN, Scan, scans)
        viewer.subscribe(keys.POSE, Pose, poses)
        viewer.subscribe(keys.GOAL, Goal, goals)
        viewer.subscribe("cmd_vel/teleop", Twist, teleops)
        viewer.subscribe(keys.CMD_VEL, Twist, cmds)
        rec = Services.start(secure_services, "record", "-o", str(out), "--quiet", "--secure", str(profile))
        wait_for(lambda: "recording" in rec.log() or not rec.alive(), 30.0, what="recorder subscribed")
        assert rec.alive(), rec.log()
        scans.wait(10, timeout_s=30.0)
        # the operator's commands go into the log (no planner or safety runs: nothing moves)
        for i in range(5):
            operator.publish(keys.GOAL, Goal(stamp=time.time(), x=1.0, y=1.0, theta=0.0))
            operator.publish("cmd_vel/teleop", Twist(stamp=time.time(), vx=0.2, vy=0.0, wz=0.0, source="teleop"))
            time.sleep(0.05)
        goals.wait(5, timeout_s=10.0)
        teleops.wait(5, timeout_s=10.0)
        # the recorder's own puts reach nobody, on data or command keys
        for i in range(20):
            recorder.publish(keys.POSE, Pose(stamp=time.time(), seq=i, x=9.0, y=9.0, theta=0.0))
            recorder.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.5, vy=0.0, wz=0.0, source="safety"))
            recorder.publish(keys.GOAL, Goal(stamp=time.time(), x=9.0, y=9.0, theta=0.0))
            time.sleep(0.02)
        # the player may put the data keys: the same pose from its credentials arrives
        for i in range(20):
            player.publish(keys.POSE, Pose(stamp=time.time(), seq=100 + i, x=8.0, y=8.0, theta=0.0))
            player.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.5, vy=0.0, wz=0.0, source="safety"))
            time.sleep(0.02)
        poses.wait(1, where=lambda p: p.seq >= 100, timeout_s=10.0)
        assert all(p.x == 8.0 for p in poses.items), "a recorder's pose was delivered"
        assert len(goals.items) == 5 and not cmds.items, "a recorder's goal or a recorder's/player's cmd_vel arrived"
        assert rec.stop() == 0
        msgs, report = read_all(out)
        recorded = {m.key for m in msgs}
        assert report.complete and {"scan", "sim/truth", "goal", "cmd_vel/teleop"} <= recorded, recorded
        assert "sim/map" in recorded  # latched: fetched with a get, which the recorder may do
        sim.stop()
        wait_for(lambda: "sim" not in viewer.alive_services(0.5), 15.0, what="sim gone")
        for c in (scans, goals, teleops, cmds):
            c.clear()
        played = secure_services.run("play", str(out), "--secure", str(profile), "--no-progress", timeout_s=120.0)
        assert played.returncode == 0, played.stderr
        n_scans = sum(1 for m in msgs if m.key == "scan")
        scans.wait(int(0.9 * n_scans), timeout_s=10.0)  # the player's scans arrive
        assert not goals.items and not teleops.items and not cmds.items, "a replayed command reached the bus"
    finally:
        for bus in (viewer, operator, recorder, player):
            bus.close()
