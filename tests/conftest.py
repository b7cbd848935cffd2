"""Fixtures for integration tests: a real Zenoh router process on an ephemeral loopback port,
real service processes connected to it, and a client Bus for the test itself."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.helpers import free_port, wait_for

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


def lasernav_cmd(*args: str) -> list[str]:
    """The command line that runs ``lasernav ARGS`` with this interpreter."""
    return [PYTHON, "-m", "services.cli", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    for name in list(env):  # a developer's LASERNAV_* settings must not leak into tests
        if name.startswith("LASERNAV_"):
            del env[name]
    # SLAM autosaves go to a fresh directory per command, never the user's state dir nor another test's
    env["LASERNAV_STATE_DIR"] = tempfile.mkdtemp(prefix="lasernav-test-state-")
    return env


@dataclass
class Proc:
    """A lasernav process started by a test; its stdout+stderr go to a log file."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    stopped_rc: int | None = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, wait up to ``timeout_s``; SIGKILL if it hangs (and fail loudly). Returns the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
                raise AssertionError(f"{self.name} did not exit within {timeout_s} s of SIGTERM\n{self.log()[-3000:]}")
        self.stopped_rc = self.popen.returncode
        return self.popen.returncode


@dataclass
class Router:
    port: int
    proc: Proc

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def start_process(name: str, args: list[str], log_dir: Path) -> Proc:
    log_path = log_dir / f"{name}-{time.monotonic_ns()}.log"
    handle = open(log_path, "wb")
    env = _env()
    env["LASERNAV_STATE_DIR"] = str(log_dir.parent / "state")   # SLAM autosaves: per test, never the user's
    popen = subprocess.Popen(lasernav_cmd(*args), stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             cwd=REPO, env=env)
    handle.close()
    return Proc(name, popen, log_path)


@pytest.fixture
def log_dir(tmp_path: Path) -> Path:
    path = tmp_path / "logs"
    path.mkdir()
    return path


@pytest.fixture
def router(log_dir: Path):
    """A real `lasernav router` process listening on an ephemeral loopback port."""
    for _attempt in range(3):
        port = free_port()
        proc = start_process("router", ["router", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"],
                             log_dir)
        try:
            wait_for(lambda: _port_open(port) or proc.popen.poll() is not None, 10.0, what="router port")
        except AssertionError:
            proc.popen.kill()
            raise
        if proc.alive():
            break
    else:
        raise AssertionError(f"router did not start:\n{proc.log()}")
    yield Router(port, proc)
    proc.stop()


@dataclass
class Services:
    """Starts lasernav services as client processes of the test router; stops them all at teardown."""

    router: Router
    log_dir: Path
    procs: list[Proc] = field(default_factory=list)

    def start(self, name: str, *args: str, namespace: str = "robot") -> Proc:
        argv = [name, *args, "--mode", "client", "--connect", self.router.endpoint, "--namespace", namespace,
                "--no-multicast-scouting"]
        proc = start_process(name, argv, self.log_dir)
        self.procs.append(proc)
        return proc

    def run(self, name: str, *args: str, timeout_s: float = 30.0, bus: bool = True) -> subprocess.CompletedProcess:
        """Run a lasernav command to completion (e.g. a CLI tool) and capture its output."""
        argv = [name, *args]
        if bus:
            argv += ["--mode", "client", "--connect", self.router.endpoint, "--no-multicast-scouting"]
        return subprocess.run(lasernav_cmd(*argv), capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
                              env=_env(), stdin=subprocess.DEVNULL)

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            try:
                proc.stop()
            except AssertionError:
                pass


@pytest.fixture
def services(router: Router, log_dir: Path):
    svc = Services(router, log_dir)
    yield svc
    svc.stop_all()


@dataclass
class Client:
    bus: "object"
    router: Router


def open_client_bus(router: Router, namespace: str = "robot", name: str = "test"):
    from services.bus import Bus

    args = argparse.Namespace(mode="client", connect=[router.endpoint], listen=None, namespace=namespace,
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=10.0)
    return Bus.open(args, name)


@pytest.fixture
def client(router: Router):
    """A Bus (service name 'test') in client mode, connected to the test router."""
    bus = open_client_bus(router)
    yield Client(bus, router)
    bus.close()


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "integration" in str(item.fspath):
            item.add_marker(pytest.mark.integration)
