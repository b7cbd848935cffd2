"""`lasernav status / echo / hz / goal / cancel` as real processes against a running stack
(a real router and a real simulator; a real planner where it exists)."""

from __future__ import annotations

import math

import importlib.util
import json

import msgpack
import pytest

from schemas import Goal, NavStatus, keys
from tests.helpers import Collector, wait_for, wait_ready


def available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


needs_sim = pytest.mark.skipif(not available("services.sim.service"), reason="services.sim.service is not written yet")


@pytest.fixture
def sim(services, client):
    proc = services.start("sim")
    wait_for(lambda: "sim" in client.bus.alive_services() or proc.popen.poll() is not None, 30.0, what="sim alive")
    assert proc.alive(), proc.log()
    return proc


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


@needs_sim
def test_status_lists_services_and_key_rates(services, sim):
    out = services.run("status", "--json", "--window-s", "1.5")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert "sim" in report["alive"] and "router" in report["alive"]
    assert not any(name.startswith("cli") for name in report["alive"]), "tools must not list themselves"
    scan = report["keys"]["robot/scan"]
    assert scan["type"] == "Scan" and scan["msgs"] >= 2 and scan["rate_hz"] > 0 and scan["age_s"] is not None
    assert report["keys"]["robot/sim/truth"]["type"] == "Truth"
    table = services.run("status", "--window-s", "0.5")
    assert table.returncode == 0 and "sim" in table.stdout and "scan" in table.stdout
    check = services.run("status", "--check", "sim", "--check", "router")
    assert check.returncode == 0, check.stderr
    missing = services.run("status", "--check", "sim", "--check", "no_such_service")
    assert missing.returncode == 1 and "no_such_service" in missing.stderr


@needs_sim
def test_echo_and_hz_on_the_simulator(services, sim):
    out = services.run("echo", "sim/truth", "--once")
    assert out.returncode == 0, out.stderr
    (truth,) = json_lines(out.stdout)
    assert {"x", "y", "theta", "vx", "collisions"} <= set(truth)
    out = services.run("echo", "scan", "--count", "2", "--no-arrays", "--show-key")
    assert out.returncode == 0, out.stderr
    lines = json_lines(out.stdout)
    assert len(lines) == 2 and all(line["key"] == "robot/scan" and line["type"] == "Scan" for line in lines)
    assert lines[0]["value"]["angle_z_q14"].endswith("items>")
    out = services.run("hz", "scan", "--count", "4", "--json")
    assert out.returncode == 0, out.stderr
    final = json_lines(out.stdout)[-1]
    assert final["final"] and final["count"] >= 4 and final["rate_hz"] > 0 and final["min_s"] <= final["max_s"]


def test_echo_prints_latched_and_raw_payloads(services, client):
    latched = client.bus.latched(keys.NAV_STATUS)
    latched.put(NavStatus(2.0, "idle"))
    out = services.run("echo", "nav/status", "--once", "--timeout-s", "10")
    assert out.returncode == 0, out.stderr
    assert json_lines(out.stdout)[0]["state"] == "idle"
    nothing = services.run("echo", "nothing/here", "--once", "--timeout-s", "0.5")
    assert nothing.returncode == 1 and "0 message(s)" in nothing.stderr


def test_goal_and_cancel_reach_the_bus(services, client):
    goals = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, goals)
    cancels: list[bytes] = []
    client.bus.subscribe_raw(keys.GOAL_CANCEL, cancels.append)
    refused = services.run("goal", "2.5", "-1.0", "--theta", "0.5", "--ack-timeout-s", "0")
    assert refused.returncode == 1 and "no planner alive" in refused.stderr  # nobody listens: not sent, exit 1
    assert "--no-check" in refused.stderr
    out = services.run("goal", "2.5", "-1.0", "--theta", "0.5", "--ack-timeout-s", "0", "--no-check")
    assert out.returncode == 0, out.stderr
    goal = goals.wait(1, 10.0)[0]
    assert (goal.x, goal.y, goal.theta) == (2.5, -1.0, 0.5) and goal.stamp is not None
    assert len(goals.items) == 1  # the refused one was never sent
    out = services.run("goal", "1.0", "1.0", "--theta-deg", "90", "--ack-timeout-s", "0", "--no-check")
    assert out.returncode == 0, out.stderr
    assert abs(goals.wait(2, 10.0)[1].theta - math.pi / 2) < 1e-9
    out = services.run("cancel", "--ack-timeout-s", "0")
    assert out.returncode == 0, out.stderr
    wait_for(lambda: cancels, 10.0, what="cancel payload")
    assert "stamp" in msgpack.unpackb(cancels[0])


@pytest.mark.skipif(not available("services.planner.service"), reason="services.planner.service is not written yet")
def test_goal_and_cancel_with_a_real_planner(services, client):
    statuses = Collector(NavStatus)
    client.bus.subscribe(keys.NAV_STATUS, NavStatus, statuses)
    planner = services.start("planner")
    wait_for(lambda: "planner" in client.bus.alive_services() or planner.popen.poll() is not None, 60.0,
             what="planner alive")  # its kernels compile first when numba's cache is cold
    wait_ready(client.bus, "planner")  # its token shows before its goal subscriber; `goal` sends once
    out = services.run("goal", "1.0", "2.0", "--ack-timeout-s", "10")
    assert out.returncode == 0, out.stderr + planner.log()[-2000:]
    assert "planner:" in out.stdout, out.stderr
    statuses.wait(1, 10.0, where=lambda s: s.goal is not None and s.goal["x"] == 1.0 and s.goal["y"] == 2.0)
    out = services.run("cancel", "--ack-timeout-s", "10")
    assert out.returncode == 0
    statuses.wait(1, 10.0, where=lambda s: s.state == "canceled")


@pytest.mark.parametrize("argv", [["echo", "a b"], ["hz", "pose//x"], ["goal", "1", "nan"], ["goal", "x", "1"],
                                  ["hz", "scan", "--window", "0"]])
def test_bad_tool_input_is_one_line_and_exit_2(services, argv):
    out = services.run(*argv)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr and out.stderr.strip()
