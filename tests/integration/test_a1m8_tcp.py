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


LDS2D_SCRIPT = r"""
import itertools, json, sys
import serial
from lds2d import Lidar

where, mode = sys.argv[1], sys.argv[2]
if mode == "object":   # the emulator's TCP endpoint: pass lds2d an opened pyserial URL object as its transport
    lidar = Lidar.open("RPLIDAR-A1", transport=serial.serial_for_url(where, baudrate=115200, timeout=1))
else:                  # a path: lds2d opens serial.Serial(path) itself
    lidar = Lidar.open("RPLIDAR-A1", where)
scans = []
for scan in itertools.islice(lidar.scans(), 5):
    scans.append([[p.angle_deg, p.dist_mm, p.quality] for p in scan.points])
lidar.stop()
lidar.close()
print(json.dumps(scans))
"""


def check_lds2d_scans(stdout: str, map_name: str, pose: tuple[float, float, float]) -> list[int]:
    """lds2d's points, placed in the world at the emulator's pose, lie on the map's walls; returns the
    revolution sizes."""
    import json

    import cv2

    from schemas import device_deg_to_robot_rad
    from services.maps.map_io import load_map, resolve_map_argument

    scans = json.loads(stdout)
    assert len(scans) == 5
    grid = load_map(resolve_map_argument(map_name))
    walls = cv2.dilate((~grid.free).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # +-2 px = 10 cm
    sizes = []
    for scan in scans[1:]:  # the first group starts wherever the stream was joined
        pts = np.asarray(scan, dtype=np.float64)
        deg, mm, quality = pts[:, 0], pts[:, 1], pts[:, 2]
        assert np.all((deg >= 0) & (deg < 360))
        assert np.mean(np.diff(deg) > 0) > 0.99  # one revolution, in angle order
        assert deg[0] < 5.0 and deg[-1] > 355.0
        hit = (mm > 0) & (quality > 0)
        assert hit.mean() > 0.5
        a = device_deg_to_robot_rad(deg[hit]) + pose[2]
        x = pose[0] + mm[hit] / 1000.0 * np.cos(a)
        y = pose[1] + mm[hit] / 1000.0 * np.sin(a)
        row, col = grid.world_to_pixel(x, y)
        row, col = np.asarray(row, int), np.asarray(col, int)
        inside = (row >= 0) & (row < grid.height) & (col >= 0) & (col < grid.width)
        assert inside.all()
        on_wall = walls[row, col]
        assert on_wall.mean() > 0.97, f"{(~on_wall).sum()} of {on_wall.size} points off the walls"
        sizes.append(len(scan))
    return sizes


@pytest.mark.parametrize("endpoint", ["tcp", "pty"])
def test_unmodified_lds2d_library_reads_scans_from_the_emulator(emulators, endpoint):  # noqa: F811
    """lds2d (PyPI, pinned in requirements-dev.txt) reads standard scans from the emulator with no change
    to the library: over TCP given a pyserial `serial_for_url('socket://...')` object as its transport, over
    the pty given the path. Its points land on the map's walls at the emulator's pose."""
    pytest.importorskip("lds2d")
    import subprocess
    import sys

    from tests.conftest import REPO, _env

    pose = (2.0, 2.0, 0.3)
    args = ["--map", "generic", "--pose", "2,2,0.3", "--seed", "3"]
    if endpoint == "tcp":
        where = emulator_port(emulators(*args, "--tcp", "127.0.0.1:0"), r"^(socket://\S+)$")
        mode = "object"
    else:
        where = emulator_port(emulators(*args), r"^(/dev/pts/\d+)$")
        mode = "path"
    res = subprocess.run([sys.executable, "-c", LDS2D_SCRIPT, where, mode], capture_output=True, text=True,
                         timeout=60, cwd=REPO, env=_env())
    assert res.returncode == 0, res.stderr
    sizes = check_lds2d_scans(res.stdout, "generic", pose)
    assert all(200 <= n <= 330 for n in sizes), sizes  # standard: every other scan-model sample
