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
        paused_at = time.monotonic()
        assert "a1m8" in client.bus.alive_services(timeout_s=1.0)

        def quiet_for_a_second() -> bool:
            return time.monotonic() - max([paused_at, *scans.times[-1:]]) > 1.0

        # the scan the sim's loop was casting when it paused may still arrive; none after it
        wait_for(quiet_for_a_second, 10.0, what="a second without sim scans while the a1m8 is alive")
        late = [t for t in scans.times if t > paused_at]
        assert len(late) <= 1, f"{len(late)} sim scans after it paused for the a1m8"
    finally:
        lidar.close()
    n = len(scans.items)
    scans.wait(n + 2, 15.0)  # the token is gone: scans again
    wait_for(lambda: "resuming" in sim.log(), 10.0, what="sim resuming")
