"""`lasernav a1m8 --port socket://...` <-> the emulator's TCP mode (a ser2net-like bridge), with faults."""

from __future__ import annotations

import numpy as np
import pytest

from schemas import DeviceStatus, Scan, keys
from tests.helpers import Collector
from tests.integration.a1m8_support import emulator_port, emulators  # noqa: F401 (fixture)

pytestmark = pytest.mark.integration


def test_socket_url_with_garbage_drops_and_a_dropped_connection(services, client, emulators):  # noqa: F811
    emu = emulators("--map", "complex", "--tcp", "127.0.0.1:0", "--garbage-rate", "0.02", "--drop-rate", "0.02",
                    "--disconnect-after", "3", "--reconnect-after", "0.5", "--seed", "5")
    url = emulator_port(emu, r"^(socket://\S+)$")
    scans = Collector(Scan)
    states = Collector(DeviceStatus)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    client.bus.subscribe(keys.A1M8_STATUS, DeviceStatus, states)
    driver = services.start("a1m8", "--port", url)
    scans.wait(3, timeout_s=20.0)
    states.wait(1, where=lambda s: s.state == "disconnected" and s.scans > 0, timeout_s=15.0)
    before = len(scans.items)
    after = scans.wait(before + 3, timeout_s=20.0)
    for scan in after:
        assert 300 <= len(scan) <= 640  # drops cost samples, garbage never splits a revolution
        deg = scan.device_angles_deg()
        assert np.mean(np.diff(deg) > 0) > 0.98
    last = states.wait(1, where=lambda s: s.state == "connected" and s.bad_bytes > 0, timeout_s=10.0)[-1]
    assert last.port == url
    assert driver.stop() == 0
    assert "Traceback" not in driver.log()


def test_unmodified_pyserial_url_client_reads_the_emulator_over_tcp(emulators):  # noqa: F811
    """The README's claim for host programs that open ports with pyserial's serial_for_url: over the
    emulator's TCP endpoint nothing needs patching (modem-line calls are accepted), GET_INFO answers."""
    import subprocess
    import sys

    from tests.conftest import REPO, _env

    emu = emulators("--map", "maps/maze.yaml", "--tcp", "127.0.0.1:0")
    url = emulator_port(emu, r"^(socket://\S+)$")
    script = r"""
import sys, serial
port = serial.serial_for_url(sys.argv[1], baudrate=115200, timeout=3)
port.setDTR(False)                      # what host libraries do to start the A1's motor
port.dtr = True
port.write(bytes([0xA5, 0x50]))         # GET_INFO
descriptor = port.read(7)
assert descriptor[:2] == bytes([0xA5, 0x5A]) and descriptor[6] == 0x04, descriptor.hex()
info = port.read(20)
assert len(info) == 20 and info[0] == 0x18, info.hex()
print("OK model 0x%02x firmware %d.%02d" % (info[0], info[2], info[1]))
port.close()
"""
    res = subprocess.run([sys.executable, "-c", script, url], capture_output=True, text=True, timeout=60, cwd=REPO,
                         env=_env())
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("OK model 0x18 firmware 1.29"), res.stdout
