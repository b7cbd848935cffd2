"""`lasernav teleop` on a real pseudo-terminal and `lasernav pub` against a real router."""

from __future__ import annotations

import os
import pty
import signal
import subprocess

import pytest

from schemas import Goal, Twist, keys
from tests.conftest import REPO, _env, lasernav_cmd
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def test_pub_puts_a_validated_goal_and_refuses_a_bad_one(services, client):
    goals = Collector(Goal)
    client.bus.subscribe(keys.GOAL, Goal, goals)
    out = services.run("pub", "goal", '{"x": 2.0, "y": 1.5}')
    assert out.returncode == 0, out.stderr
    goal = goals.wait(1, 10.0)[0]
    assert (goal.x, goal.y) == (2.0, 1.5)
    bad = services.run("pub", "goal", '{"x": "north"}')
    assert bad.returncode == 2 and "Goal" in bad.stderr and "Traceback" not in bad.stderr
    twists = Collector(Twist)
    client.bus.subscribe(keys.CMD_VEL, Twist, twists)
    out = services.run("pub", "cmd_vel", '{"vx": 0.1}', "--rate-hz", "20", "--count", "5")
    assert out.returncode == 0 and "published 5" in out.stdout, out.stderr
    assert len(twists.wait(5, 10.0)) == 5


@pytest.mark.parametrize("with_safety", [False, True])
def test_teleop_keys_drive_and_ctrl_c_stops(router, client, with_safety):
    from tests.conftest import open_client_bus

    twists = Collector(Twist)
    key = keys.cmd_vel_source_key("teleop") if with_safety else keys.CMD_VEL
    client.bus.subscribe(key, Twist, twists)
    safety = open_client_bus(router, name="safety") if with_safety else None  # its liveliness token
    if safety is not None:
        wait_for(lambda: "safety" in client.bus.alive_services(timeout_s=1.0), 10.0, what="safety token")
    master, slave = pty.openpty()
    proc = subprocess.Popen(lasernav_cmd("teleop", "--mode", "client", "--connect", router.endpoint,
                                         "--no-multicast-scouting", "--key-timeout-s", "0.3"),
                            stdin=slave, stdout=slave, stderr=slave, cwd=REPO, env=_env(), start_new_session=True)
    os.close(slave)
    output = bytearray()

    def read_some() -> bytes:
        import select

        while select.select([master], [], [], 0)[0]:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            output.extend(chunk)
        return bytes(output)

    try:
        wait_for(lambda: b"publishing on" in read_some() or proc.poll() is not None, 30.0, what="teleop banner")
        assert proc.poll() is None, read_some().decode(errors="replace")
        # typed again until it drives: keys typed before the terminal is in cbreak mode are flushed
        wait_for(lambda: os.write(master, b"i") and twists.items and twists.last.vx > 0, 10.0, interval_s=0.1,
                 what="forward Twist after 'i'")
        assert twists.last.source == "teleop" and twists.last.wz == 0.0
        os.write(master, b"k")
        twists.wait(1, 5.0, where=lambda t: t.vx == 0.0 and t.vy == 0.0 and t.wz == 0.0)
        os.write(master, b"J")
        twists.wait(1, 5.0, where=lambda t: t.vy > 0)
        twists.clear()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0, read_some().decode(errors="replace")
        assert twists.wait(1, 5.0, where=lambda t: t.vx == 0.0 and t.vy == 0.0)
        assert f"publishing on robot/{key}" in read_some().decode(errors="replace")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
        if safety is not None:
            safety.close()


def test_teleop_without_a_terminal_is_one_line_and_exit_2(router):
    out = subprocess.run(lasernav_cmd("teleop", "--mode", "client", "--connect", router.endpoint),
                         capture_output=True, text=True, timeout=30, cwd=REPO, env=_env(), stdin=subprocess.DEVNULL)
    assert out.returncode == 2 and "needs a terminal" in out.stderr and "Traceback" not in out.stderr
