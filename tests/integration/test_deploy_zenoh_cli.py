"""The real `zenoh` command (PyPI zenoh-cli) as a subprocess: JSON and msgpack goals reach the
planner (a real process), and `subscribe --decoder msgpack` prints lasernav messages as JSON."""

from __future__ import annotations

import importlib.util
import json
import queue
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from schemas import Goal, NavStatus, Pose, keys
from tests.helpers import Collector, wait_for, wait_ready

ZENOH = Path(sys.executable).with_name("zenoh")
pytestmark = pytest.mark.skipif(not ZENOH.exists(), reason="zenoh-cli not installed (pip install -r requirements-dev.txt)")


def zenoh_cli(router, *args: str) -> list[str]:
    """The documented command line, plus no multicast scouting so parallel test runs stay apart."""
    return [str(ZENOH), "--mode", "client", "--connect", router.endpoint,
            "--cfg", "scouting/multicast/enabled:false", *args]


def run_cli(router, *args: str) -> subprocess.CompletedProcess:
    out = subprocess.run(zenoh_cli(router, *args), capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    return out


def planner_available() -> bool:
    try:
        return importlib.util.find_spec("services.planner.service") is not None
    except ModuleNotFoundError:
        return False


@pytest.mark.parametrize("encoder", ["json", "msgpack"])
def test_cli_goal_arrives_decoded(router, client, encoder):
    got = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, got)
    x, y = (2.0, 1.5) if encoder == "json" else (-1.25, 0.5)
    value = json.dumps({"x": x, "y": y})

    def put_once():
        run_cli(router, "put", "-k", "robot/goal", "-v", value, "--encoder", encoder)
        return got.items

    wait_for(put_once, 30.0, interval_s=0.2, what=f"{encoder} goal on a subscriber")
    goal = got.items[0]
    assert (goal.x, goal.y) == (x, y)


@pytest.mark.skipif(not planner_available(), reason="services.planner.service is not written yet")
def test_planner_accepts_json_and_msgpack_goals_from_the_cli(router, services, client):
    statuses = Collector(NavStatus)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, statuses)
    planner = services.start("planner")
    wait_for(lambda: "planner" in client.bus.alive_services() or planner.popen.poll() is not None, 60.0,
             what="planner alive")  # its kernels compile first when numba's cache is cold
    assert planner.alive(), planner.log()
    wait_ready(client.bus, "planner")  # its token shows before its goal subscriber; each goal is put once
    for encoder, (x, y) in (("json", (2.0, 1.5)), ("msgpack", (-1.0, 0.5))):
        def matching(status, x=x, y=y):
            return status.goal is not None and abs(status.goal["x"] - x) < 1e-6 and abs(status.goal["y"] - y) < 1e-6

        value = json.dumps({"x": x, "y": y})
        run_cli(router, "put", "-k", "robot/goal", "-v", value, "--encoder", encoder)
        try:
            statuses.wait(1, 15.0, where=matching)
        except AssertionError:
            raise AssertionError(f"planner ignored the {encoder} goal {value}:\n{planner.log()[-3000:]}")
    assert "dropped bad payload" not in planner.log()


class LineReader:
    """Reads a subprocess's stdout lines on a thread."""

    def __init__(self, popen: subprocess.Popen) -> None:
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, args=(popen,), daemon=True).start()

    def _read(self, popen: subprocess.Popen) -> None:
        for line in popen.stdout:
            self.lines.put(line)


def test_cli_subscribe_with_msgpack_decoder_prints_a_pose_as_json(router, client):
    sub = subprocess.Popen(zenoh_cli(router, "subscribe", "-k", "robot/pose", "--decoder", "msgpack"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    reader = LineReader(sub)
    try:
        seq = 0

        def published_and_printed():
            nonlocal seq
            seq += 1
            client.bus.publish(keys.POSE, Pose(1797000000.0, seq, 1.25, -0.5, 0.75, 0.9, 3.0))
            try:
                return reader.lines.get(timeout=0.2)
            except queue.Empty:
                return None

        line = wait_for(published_and_printed, 30.0, interval_s=0.0, what="a pose line from `zenoh subscribe`")
        pose = json.loads(line)
        assert pose["x"] == 1.25 and pose["y"] == -0.5 and pose["theta"] == 0.75 and pose["score"] == 0.9
        assert pose["seq"] >= 1 and pose["stamp"] == 1797000000.0
    finally:
        sub.send_signal(signal.SIGINT)
        try:
            sub.wait(10)
        except subprocess.TimeoutExpired:
            sub.kill()
            sub.wait(5)


def test_cli_get_with_msgpack_decoder_reads_a_latched_status(router, client):
    latched = client.bus.latched(keys.NAV_STATUS)
    latched.put(NavStatus(5.0, "navigating", {"x": 1.0, "y": 2.0}, 3.5, 2, "ok"))
    out = run_cli(router, "get", "-s", "robot/nav/status", "--decoder", "msgpack")
    status = json.loads(out.stdout.strip().splitlines()[0])
    assert status["state"] == "navigating" and status["goal"] == {"x": 1.0, "y": 2.0}


def test_cli_msgpack_put_of_a_bad_goal_is_one_line_and_exit_2():
    out = subprocess.run([str(ZENOH), "--mode", "peer", "--cfg", "scouting/multicast/enabled:false", "put",
                          "-k", "robot/goal", "-v", '{"x": 1.0}', "--encoder", "msgpack"],
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and "robot/goal" in out.stderr and "missing" in out.stderr
