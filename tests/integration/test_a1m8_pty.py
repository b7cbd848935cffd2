"""`lasernav a1m8` <-> `lasernav a1m8-emulator` over a real pseudo-terminal, on a real router."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from schemas import DeviceStatus, Scan, keys
from tests.conftest import REPO, _env
from tests.helpers import Collector, wait_for
from tests.integration.a1m8_support import emulator_port, emulators  # noqa: F401 (fixture)

pytestmark = pytest.mark.integration


def test_driver_publishes_device_scans_and_latched_status_then_exits_cleanly(services, client, emulators):
    emu = emulators("--map", "generic", "--seed", "1")
    port = emulator_port(emu)
    scans = Collector(Scan)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    driver = services.start("a1m8", "--port", port)
    got = scans.wait(4, timeout_s=20.0)
    for scan in got:
        assert scan.source == "a1m8"
        assert 520 <= len(scan) <= 640  # express: every scan-model sample (530..630 per turn)
        deg = scan.device_angles_deg()
        assert np.all(np.diff(deg) > 0), "device angles must increase within a revolution"
        assert deg[0] < 2.0 and deg[-1] > 358.0
        assert 0.1 < scan.scan_time < 0.2
        angles, ranges = scan.to_polar()
        assert ranges.size > 0.5 * len(scan) and ranges.max() <= 8.1
    assert np.all(np.diff([s.seq for s in got]) > 0)
    status = wait_for(lambda: client.bus.get_latest(keys.A1M8_STATUS, DeviceStatus, timeout_s=1.0), 10.0,
                      what="latched a1m8 status")
    assert status.state == "connected" and status.model == "A1M8" and status.firmware == "1.29"
    assert status.port == port and status.scan_mode == "express" and status.health == 0
    # run-time config: a range limit applies to the next revolutions
    values = json.loads(client.bus.get("a1m8/config")[0])
    assert values["min_quality"] == 0 and values["range_min_m"] == 0.15  # the A1M8's range: 0.15-12 m
    patched = json.loads(client.bus.get("a1m8/config", json.dumps({"range_max_m": 1.5}).encode())[0])
    assert patched["range_max_m"] == 1.5
    n = len(scans.items)
    limited = scans.wait(n + 3, timeout_s=10.0)[-1]
    assert limited.ranges_m().max() <= 1.5 and len(limited) >= 520
    assert driver.stop() == 0
    log = driver.log()
    assert "Traceback" not in log and "cannot toggle DTR" in log


def test_health_error_resets_and_unplug_reconnects_and_resumes(services, client, emulators, tmp_path):
    link = str(tmp_path / "rplidar")
    emu = emulators("--map", "maze", "--link", link, "--health", "error", "--disconnect-after", "2.5",
                    "--reconnect-after", "1.0")
    assert emulator_port(emu, r"^(" + re.escape(link) + r")$") == link
    scans = Collector(Scan)
    states = Collector(DeviceStatus)
    client.bus.subscribe(keys.SCAN, Scan, scans)
    client.bus.subscribe(keys.A1M8_STATUS, DeviceStatus, states)
    driver = services.start("a1m8", "--port", link, "--scan-mode", "standard")
    scans.wait(2, timeout_s=20.0)
    states.wait(1, where=lambda s: s.state == "disconnected" and s.scans > 0, timeout_s=15.0)
    before = len(scans.items)
    states.wait(2, where=lambda s: s.state == "connected", timeout_s=20.0)
    after = scans.wait(before + 2, timeout_s=20.0)
    assert all(120 <= len(s) <= 330 for s in after)  # standard: every other sample
    assert np.all(np.diff([s.seq for s in after]) > 0)  # the sequence continues across the reconnection
    log = driver.log()
    assert log.count("resetting it") >= 2  # health error on each (re)connection -> RESET
    assert emu.log().count("request RESET") >= 2
    assert driver.stop() == 0


def test_wrong_port_is_one_clear_line_and_exit_2(services):
    res = services.run("a1m8", "--port", "/dev/ttyUSB-does-not-exist", timeout_s=20.0)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "does not exist" in lines[0] and "udev" in lines[0]


def test_third_party_rplidar_library_reads_our_emulator(emulators):
    """rplidar-roboticia (a host library from PyPI) speaks to the emulator; only its DTR call is neutralised."""
    pytest.importorskip("rplidar")
    emu = emulators("--map", "generic")
    port = emulator_port(emu)
    script = r"""
import sys, serial, rplidar
serial.Serial.setDTR = lambda self, value=True: None   # a pseudo-terminal has no DTR line
lidar = rplidar.RPLidar(sys.argv[1], timeout=3)
info = lidar.get_info()
assert info["model"] == 0x18 and info["firmware"] == (1, 29) and info["hardware"] == 7, info
assert lidar.get_health() == ("Good", 0)
sizes = []
for i, scan in enumerate(lidar.iter_scans()):
    assert all(0 <= a < 360 and 0 < d <= 8100 for _q, a, d in scan)
    angles = [a for _q, a, _d in scan]
    assert angles == sorted(angles)
    sizes.append(len(scan))
    if i >= 3:
        break
lidar.stop()
express = 0
for _new, _q, angle, dist in lidar.iter_measures(scan_type="express"):
    assert 0 <= angle < 360
    express += 1
    if express >= 2000:
        break
lidar.stop()
lidar.stop_motor()
lidar.disconnect()
print("OK", sizes, express)
"""
    res = subprocess.run([sys.executable, "-c", script, port], capture_output=True, text=True, timeout=30,
                         cwd=REPO, env=_env())
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("OK")
    sizes = [int(x) for x in re.findall(r"\d+", res.stdout.split("]")[0])]
    assert sizes and all(100 <= n <= 330 for n in sizes[1:])  # standard scans with a return


def test_driver_import_closure_has_no_opencv_or_textual():
    code = ("import sys, services.a1m8.service, services.a1m8.driver; "
            "bad = [m for m in ('cv2', 'textual') if m in sys.modules]; assert not bad, bad")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env=_env(), timeout=30)
    assert res.returncode == 0, res.stderr
    for mod in ("schemas", "services.bus"):
        res = subprocess.run([sys.executable, "-c", f"import sys, {mod}; assert 'cv2' not in sys.modules "
                              "and 'textual' not in sys.modules"], capture_output=True, text=True, cwd=REPO,
                             env=_env(), timeout=30)
        assert res.returncode == 0, f"{mod}: {res.stderr}"
    assert os.path.exists(os.path.join(REPO, "requirements-pi.txt"))
