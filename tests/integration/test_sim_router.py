"""`lasernav router`: serves clients, busy or bad endpoints exit 2 with one line, SIGTERM exits 0."""

from __future__ import annotations

import subprocess

import pytest

from tests.conftest import REPO, _env, lasernav_cmd
from tests.helpers import wait_for

pytestmark = pytest.mark.integration


def run_router(*args, timeout=20):
    return subprocess.run(lasernav_cmd("router", *args, "--no-multicast-scouting"), capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=_env(), stdin=subprocess.DEVNULL)


def test_router_logs_endpoint_and_serves_liveliness(router, client):
    # the port opens a moment before the router declares its token
    wait_for(lambda: "router" in client.bus.alive_services(0.5), 10.0, what="router liveliness")
    assert f"listening on {router.endpoint}" in router.proc.log()


def test_busy_port_exits_2_with_one_line(router):
    out = run_router("--listen", router.endpoint)
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "Address already in use" in errors[0] and "--listen" in errors[0]


def test_bad_endpoint_exits_2_with_one_line():
    out = run_router("--listen", "not-an-endpoint")
    assert out.returncode == 2
    errors = [line for line in out.stderr.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "invalid --listen endpoint" in errors[0]
    assert "Traceback" not in out.stderr


def test_sigterm_exits_zero(router):
    assert router.proc.stop(timeout_s=3.0) == 0
