"""The emulated device's protocol behaviour, driven with a synthetic clock (no I/O)."""

from __future__ import annotations

import numpy as np

from services.a1m8.emulator import EmulatedDevice, EmulatorOptions
from services.a1m8.nodes import Nodes
from services.a1m8.protocol import (Cmd, Descriptor, DeviceHealth, DeviceInfo, SampleRate, build_request,
                                    express_scan_request, motor_pwm_request)
from services.a1m8.stream import RevolutionAssembler, ScanStreamDecoder

N = 580


def source():
    deg = (np.arange(N) + 0.5) * (360.0 / N)
    return deg, 1000.0 + 10.0 * np.arange(N), np.full(N, 188, np.uint8)


def reply(data: bytes) -> tuple[Descriptor, bytes]:
    return Descriptor.decode(data[:7]), data[7:]


def run_scan(dev: EmulatedDevice, mode: str, seconds: float, step_s: float = 0.01):
    cmd = express_scan_request() if mode == "express" else build_request(Cmd.SCAN)
    data = dev.receive(cmd, 0.0)
    dec, asm, revs = ScanStreamDecoder(mode), RevolutionAssembler(), []
    t = 0.0
    while t < seconds:
        t += step_s
        revs += asm.push(dec.feed(data + dev.poll(t)), t)
        data = b""
    return revs, dec


def test_info_health_samplerate_replies():
    dev = EmulatedDevice(source)
    d, body = reply(dev.receive(build_request(Cmd.GET_INFO), 0.0))
    info = DeviceInfo.decode(body)
    assert (d.size, d.data_type) == (20, 0x04)
    assert info.model == 0x18 and info.firmware == "1.29" and info.hardware == 7
    d, body = reply(dev.receive(build_request(Cmd.GET_HEALTH), 0.0))
    assert DeviceHealth.decode(body) == DeviceHealth(0, 0)
    d, body = reply(dev.receive(build_request(Cmd.GET_SAMPLERATE), 0.0))
    rate = SampleRate.decode(body)
    assert 3000 < rate.express_hz < 5000 and 1500 < rate.standard_hz < 2500


def test_motor_pwm_and_unknown_commands_are_ignored():
    dev = EmulatedDevice(source)
    assert dev.receive(motor_pwm_request(660) + build_request(0x33), 0.0) == b""


def test_health_error_until_reset_then_banner_after_boot():
    dev = EmulatedDevice(source, EmulatorOptions(health="error", boot_time_s=0.2))
    _, body = reply(dev.receive(build_request(Cmd.GET_HEALTH), 0.0))
    assert DeviceHealth.decode(body).status == 2
    assert dev.receive(build_request(Cmd.SCAN), 0.0) == b""  # protection stop: no scan
    assert dev.receive(build_request(Cmd.RESET), 0.0) == b""
    assert dev.receive(build_request(Cmd.GET_INFO), 0.1) == b""  # deaf while booting
    assert dev.poll(0.1) == b""
    assert dev.poll(0.25).startswith(b"RP LIDAR System.")
    _, body = reply(dev.receive(build_request(Cmd.GET_HEALTH), 0.3))
    assert DeviceHealth.decode(body).status == 0


def test_sticky_health_error_survives_reset():
    dev = EmulatedDevice(source, EmulatorOptions(health="error", health_sticky=True, boot_time_s=0.0))
    dev.receive(build_request(Cmd.RESET), 0.0)
    dev.poll(0.01)
    _, body = reply(dev.receive(build_request(Cmd.GET_HEALTH), 0.02))
    assert DeviceHealth.decode(body).status == 2


def test_express_scan_streams_full_revolutions_in_real_time():
    revs, dec = run_scan(EmulatedDevice(source), "express", 1.0)
    assert 5 <= len(revs) <= 7  # 7 Hz; the partial first turn is dropped
    for rev in revs:
        assert abs(len(rev.nodes) - N) <= 1
        deg = rev.nodes.angles_deg()
        assert np.all(np.diff(deg) > 0) and deg[0] < 1.0 and deg[-1] > 359.0
        assert np.abs(rev.nodes.dist_mm() - (1000.0 + 10.0 * np.arange(N))[:len(rev.nodes)]).max() <= 10.0
    assert dec.bad_bytes == 0


def test_standard_scan_sends_every_other_sample():
    revs, dec = run_scan(EmulatedDevice(source), "standard", 1.0)
    assert revs and all(len(r.nodes) == N // 2 for r in revs)
    assert all(r.nodes.quality[0] == 188 for r in revs)
    assert dec.bad_bytes == 0


def test_stop_ends_the_stream():
    dev = EmulatedDevice(source)
    dev.receive(build_request(Cmd.SCAN), 0.0)
    assert dev.poll(0.1)
    dev.receive(build_request(Cmd.STOP), 0.1)
    assert dev.poll(0.5) == b""


def test_faults_are_survived_and_reproducible():
    opts = EmulatorOptions(garbage_rate=0.05, drop_rate=0.05, seed=3)
    revs_a, dec_a = run_scan(EmulatedDevice(source, opts), "express", 1.0)
    revs_b, dec_b = run_scan(EmulatedDevice(source, opts), "express", 1.0)
    assert dec_a.bad_bytes == dec_b.bad_bytes > 0
    assert [len(r.nodes) for r in revs_a] == [len(r.nodes) for r in revs_b]
    assert len(revs_a) >= 4
    assert all(len(r.nodes) > N * 0.7 for r in revs_a)
    assert isinstance(Nodes.concat([r.nodes for r in revs_a]), Nodes)
