"""`lasernav up --headless`: the stack comes up, every liveliness token appears, SIGTERM leaves no child."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from services.launch.up import available_services
from tests.conftest import REPO, Router, _env, lasernav_cmd, open_client_bus
from tests.helpers import free_port, wait_for

pytestmark = pytest.mark.integration


def descendants(pid: int) -> set[int]:
    """All descendant pids of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            state = handle.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_up_headless_starts_everything_and_stops_cleanly(tmp_path):
    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--port", str(port), "--log-dir", str(tmp_path / "logs")),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    bus = None
    try:
        expected = {"router", "sim", *available_services()}
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 60.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        bus = open_client_bus(Router(port, None))  # type: ignore[arg-type]
        wait_for(lambda: expected <= bus.alive_services(0.5), 10.0, what=f"liveliness of {expected}")
        kids = descendants(up.pid)
        assert len(kids) >= len(expected)
        bus.close()
        bus = None
        up.send_signal(signal.SIGTERM)
        assert up.wait(15) == 0, log_path.read_text()
        wait_for(lambda: not any(running(p) for p in kids), 5.0, what="children gone")
        assert "Traceback" not in log_path.read_text()
    finally:
        if bus is not None:
            bus.close()
        if up.poll() is None:
            up.kill()
            up.wait()


def _child_pids(up_pid: int, name: str) -> list[int]:
    """Pids of `up`'s children running `lasernav NAME`."""
    pids = []
    for pid in descendants(up_pid):
        try:
            argv = open(f"/proc/{pid}/cmdline").read().split("\x00")
        except OSError:
            continue
        if argv[3:4] == [name] and running(pid):
            pids.append(pid)
    return pids


def _up_status(bus) -> dict | None:
    import json

    from schemas import keys

    replies = bus.get(keys.UP_STATUS, timeout_s=1.0)
    return json.loads(replies[0]) if replies else None


def test_up_restarts_a_crashed_child_then_gives_up_when_it_keeps_failing(tmp_path):
    """sim is killed: `up` restarts it (counted in {ns}/up/status and `lasernav status`); killed again
    with --max-restarts 1, `up` says which child failed, stops the rest and exits 1."""
    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--port", str(port), "--log-dir", str(tmp_path / "logs"),
                                           "--max-restarts", "1", "--restart-backoff-s", "0.2"),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    bus = None
    try:
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 60.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        kids = descendants(up.pid)
        first = _child_pids(up.pid, "sim")
        assert len(first) == 1, "sim child not found"
        os.kill(first[0], signal.SIGKILL)
        second = wait_for(lambda: [p for p in _child_pids(up.pid, "sim") if p != first[0]], 30.0, what="sim restarted")
        assert up.poll() is None, log_path.read_text()
        bus = open_client_bus(Router(port, None))  # type: ignore[arg-type]
        wait_for(lambda: "sim" in bus.alive_services(0.5), 30.0, what="restarted sim alive")
        status = wait_for(lambda: (s := _up_status(bus)) and s["children"]["sim"]["restarts"] == 1 and s, 10.0,
                          what="restart counted in up/status")
        assert status["children"]["sim"]["running"] and status["restarts_total"] == 1
        out = subprocess.run(lasernav_cmd("status", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
                                          "--window-s", "0.5"), capture_output=True, text=True, timeout=60,
                             cwd=REPO, env=_env())
        assert out.returncode == 0, out.stderr
        assert "restarts: sim 1" in out.stdout, out.stdout
        bus.close()
        bus = None
        assert "sim exited unexpectedly" in log_path.read_text() and "restarting it" in log_path.read_text()
        os.kill(second[0], signal.SIGKILL)
        assert up.wait(30) == 1, log_path.read_text()
        text = log_path.read_text()
        assert "stopping the stack" in text and "2 crash(es)" in text, text
        wait_for(lambda: not any(running(p) for p in kids | set(second)), 10.0, what="children gone")
    finally:
        if bus is not None:
            bus.close()
        if up.poll() is None:
            up.kill()
            up.wait()


@pytest.mark.parametrize("argv, expect", [(["--speed", "0"], "--speed"), (["--speed", "nan"], "--speed"),
                                          (["--namespace", "a*b"], "--namespace")])
def test_up_bad_flags_exit_2_before_starting_anything(argv, expect):
    out = subprocess.run(lasernav_cmd("up", "--headless", "--port", str(free_port()), *argv), capture_output=True,
                         text=True, timeout=30, cwd=REPO, env=_env())
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and expect in errors[0] and "starting router" not in out.stderr, out.stderr


def test_up_bad_map_exits_2(tmp_path):
    out = subprocess.run(lasernav_cmd("up", "--headless", "--map", str(tmp_path / "none.yaml"), "--port",
                                      str(free_port())), capture_output=True, text=True, timeout=30, cwd=REPO,
                         env=_env())
    assert out.returncode == 2 and "file not found" in out.stderr
