"""Driver <-> emulated device over a real pseudo-terminal, in-process (no bus)."""

from __future__ import annotations

import errno
import threading

import numpy as np
import pytest
import serial

from services.a1m8.driver import Driver, DriverOptions, PortError, describe_open_error
from services.a1m8.emulator import EmulatedDevice, EmulatorOptions, PtyLink, serve_link
from services.a1m8.protocol import Cmd
from tests.helpers import Collector, wait_for

N = 580


def source():
    deg = (np.arange(N) + 0.5) * (360.0 / N)
    dist = np.where(np.arange(N) % 10 == 0, 0.0, 500.0 + 10.0 * np.arange(N))
    return deg, dist, np.where(dist > 0, 188, 0).astype(np.uint8)


class Rig:
    """An emulated A1M8 on a pty served by a thread, and a driver thread reading it."""

    def __init__(self, emu: EmulatorOptions = EmulatorOptions(), **driver_opts) -> None:
        self.link = PtyLink()
        self.device = EmulatedDevice(source, emu)
        self.emu_stop = threading.Event()
        self.emu_thread = threading.Thread(target=serve_link, args=(self.link, self.device, self.emu_stop, 0.0),
                                           daemon=True)
        self.scans = Collector()
        self.status = Collector()
        opts = dict(port=self.link.path, reset_wait_s=0.4)
        opts.update(driver_opts)
        self.driver = Driver(DriverOptions(**opts), self.scans, self.status)
        self.stop = threading.Event()
        self.result: list[int] = []
        self.thread = threading.Thread(target=lambda: self.result.append(self.driver.run(self.stop)), daemon=True)

    def __enter__(self) -> "Rig":
        self.emu_thread.start()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5.0)
        # the driver's last bytes (STOP) may still be in the pty: let the emulator read them first
        try:
            wait_for(lambda: self.device.requests and self.device.requests[-1] == Cmd.STOP, 2.0,
                     what="emulator to read the driver's final STOP")
        except AssertionError:
            pass  # the test's own assertion reports it
        self.emu_stop.set()
        self.emu_thread.join(5.0)
        self.link.close()
        assert not self.thread.is_alive(), "driver did not stop"


@pytest.mark.parametrize("mode, size", [("express", N), ("standard", N // 2)])
def test_driver_identifies_device_and_publishes_full_revolutions(mode, size):
    with Rig(scan_mode=mode) as rig:
        scans = rig.scans.wait(3, timeout_s=8.0)
        st = rig.status.wait(1, where=lambda s: s.state == "connected", timeout_s=1.0)[-1]
    assert rig.result == [0]
    assert (st.model, st.firmware, st.hardware, st.health, st.scan_mode) == ("A1M8", "1.29", "7", 0, mode)
    assert st.serial == "A1B2C3D4E5F60718293A4B5C6D7E8F90"
    for scan in scans:
        assert scan.source == "a1m8" and abs(len(scan) - size) <= 1
        deg = scan.device_angles_deg()
        assert np.all(np.diff(deg) > 0) and deg[0] < 1.5
        assert scan.flag[0] == 1 and scan.flag[1:].sum() == 0
        assert 0.10 < scan.scan_time < 0.19  # 7 Hz
    assert [s.seq for s in scans] == list(range(len(scans)))
    assert rig.status.last.state == "disconnected" and rig.status.last.message == "stopped"
    assert rig.device.requests[:3] == [Cmd.STOP, Cmd.GET_INFO, Cmd.GET_HEALTH]
    assert rig.device.requests[-1] == Cmd.STOP  # stopped on the way out


def test_status_is_republished_at_1_hz_while_nothing_changes():
    with Rig(status_period_s=0.5) as rig:
        rig.status.wait(1, where=lambda s: s.state == "connected", timeout_s=8.0)
        start = len(rig.status.items)
        wait_for(lambda: len(rig.status.items) >= start + 3, 3.0, what="periodic statuses")
    scans = [s.scans for s in rig.status.items if s.state == "connected"]
    assert scans == sorted(scans) and scans[-1] > 0  # counts grow in the periodic updates


def test_health_error_triggers_reset_and_then_scans():
    with Rig(EmulatorOptions(health="error", boot_time_s=0.1)) as rig:
        rig.scans.wait(2, timeout_s=8.0)
    reqs = rig.device.requests
    assert Cmd.RESET in reqs and reqs.index(Cmd.RESET) < reqs.index(Cmd.EXPRESS_SCAN)
    assert rig.driver.resets == 1
    assert rig.driver.bad_bytes >= len(EmulatorOptions().banner)  # the boot banner was skipped and counted


def test_persistent_health_error_is_reported_and_retried():
    with Rig(EmulatorOptions(health="error", health_sticky=True, boot_time_s=0.0), backoff_min_s=0.2) as rig:
        st = rig.status.wait(1, where=lambda s: s.state == "error", timeout_s=8.0)[0]
        wait_for(lambda: rig.driver.resets >= 2, 8.0, what="second reset attempt")
    assert st.health == 2 and "persists after RESET" in st.message and not rig.scans.items


def test_no_data_restarts_the_scan():
    with Rig(data_timeout_s=0.5) as rig:
        rig.scans.wait(2, timeout_s=8.0)
        rig.device.mode = None  # the device silently stops streaming
        wait_for(lambda: rig.driver.scan_restarts >= 1, 5.0, what="scan restart")
        count = len(rig.scans.items)
        rig.scans.wait(count + 2, timeout_s=5.0)
    assert rig.device.requests.count(Cmd.EXPRESS_SCAN) >= 2


def test_express_not_answered_falls_back_to_standard_and_pwm_is_sent():
    with Rig(EmulatorOptions(express=False), motor_pwm=660, reply_timeout_s=0.3) as rig:
        scans = rig.scans.wait(2, timeout_s=8.0)
    assert all(abs(len(s) - N // 2) <= 1 for s in scans)
    assert rig.status.last.scan_mode == "standard"
    reqs = rig.device.requests
    assert Cmd.SET_MOTOR_PWM in reqs and reqs.index(Cmd.EXPRESS_SCAN) < reqs.index(Cmd.SCAN)


def test_garbage_and_drops_are_counted_not_fatal():
    with Rig(EmulatorOptions(garbage_rate=0.05, drop_rate=0.05, seed=1)) as rig:
        scans = rig.scans.wait(4, timeout_s=8.0)
        wait_for(lambda: rig.status.last.bad_bytes > 0, 3.0, what="bad bytes in the status")
    assert all(len(s) > N * 0.7 for s in scans)
    assert rig.driver.connections == 1


def test_filters_turn_samples_into_no_return():
    with Rig(min_quality=100, range_min_m=1.0, range_max_m=4.0) as rig:
        scan = rig.scans.wait(1, timeout_s=8.0)[0]
    r = scan.ranges_m()
    kept = r[r > 0]
    assert kept.size and kept.min() >= 1.0 and kept.max() <= 4.0
    assert np.all(scan.quality[r == 0] == 0)


def test_missing_port_at_start_is_a_user_error():
    drv = Driver(DriverOptions(port="/dev/does-not-exist-a1m8"), lambda s: None, lambda s: None)
    with pytest.raises(PortError, match="does not exist.*udev"):
        drv.run(threading.Event())


def test_missing_port_with_wait_retries_until_stopped():
    status = Collector()
    drv = Driver(DriverOptions(port="/dev/does-not-exist-a1m8", wait_for_port=True, backoff_min_s=0.05),
                 lambda s: None, status)
    stop = threading.Event()
    th = threading.Thread(target=drv.run, args=(stop,), daemon=True)
    th.start()
    status.wait(1, where=lambda s: s.state == "disconnected" and "does not exist" in s.message, timeout_s=5.0)
    stop.set()
    th.join(5.0)
    assert not th.is_alive()


def test_open_error_messages_name_the_fix():
    denied = serial.SerialException(errno.EACCES, "could not open port: [Errno 13] Permission denied")
    msg, user = describe_open_error("/dev/ttyUSB0", denied)
    assert user and "dialout" in msg and "udev" in msg
    msg, user = describe_open_error("/dev/ttyUSB0", serial.SerialException(errno.ENOENT, "No such file or directory"))
    assert user and "does not exist" in msg
    msg, user = describe_open_error("foo://x", ValueError("invalid URL, protocol 'foo' not known"))
    assert user and "invalid port" in msg
    refused = serial.SerialException("Could not open port socket://127.0.0.1:1: [Errno 111] Connection refused")
    msg, user = describe_open_error("socket://127.0.0.1:1", refused)
    assert not user and "Connection refused" in msg
