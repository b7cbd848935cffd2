"""`sim --yield-to a1m8`: the compose lidar profile replaces the simulator (one scan source)."""

from __future__ import annotations

import time

import pytest

from schemas import Scan, keys
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for

pytestmark = pytest.mark.integration


def test_sim_goes_quiet_while_the_lidar_is_alive_and_resumes_after(router, services, client):
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    sim = services.start("sim", "--map", "generic", "--yield-to", "a1m8")
    scans.wait(2, 30.0)
    lidar = open_client_bus(router, name="a1m8")  # a real liveliness token {ns}/alive/a1m8
    try:
        wait_for(lambda: "pausing" in sim.log(), 10.0, what="sim pausing for the a1m8")
        scans.clear()
        wait_for(lambda: "a1m8" in client.bus.alive_services(timeout_s=1.0) and not scans.items, 10.0,
                 what="no sim scans while the a1m8 is alive")
        quiet_since = time.monotonic()
        wait_for(lambda: time.monotonic() - quiet_since > 1.0, 5.0, what="a second of silence")
        assert not scans.items, f"{len(scans.items)} sim scans while the a1m8 was alive"
    finally:
        lidar.close()
    scans.wait(2, 15.0)  # the token is gone: scans again
    assert "resuming" in sim.log()
