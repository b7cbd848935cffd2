"""Request/descriptor/reply byte vectors written from the RPLIDAR interface protocol document."""

from __future__ import annotations

import pytest

from services.a1m8.protocol import (EXPRESS_DESCRIPTOR, HEALTH_DESCRIPTOR, INFO_DESCRIPTOR, SAMPLERATE_DESCRIPTOR,
                                    SCAN_DESCRIPTOR, Cmd, Descriptor, DeviceHealth, DeviceInfo, ProtocolError,
                                    SampleRate, build_request, checksum, express_scan_request, model_name,
                                    motor_pwm_request, parse_requests)


def test_requests_without_payload_are_two_bytes():
    assert build_request(Cmd.STOP) == bytes.fromhex("A525")
    assert build_request(Cmd.RESET) == bytes.fromhex("A540")
    assert build_request(Cmd.SCAN) == bytes.fromhex("A520")
    assert build_request(Cmd.GET_INFO) == bytes.fromhex("A550")
    assert build_request(Cmd.GET_HEALTH) == bytes.fromhex("A552")
    assert build_request(Cmd.GET_SAMPLERATE) == bytes.fromhex("A559")


def test_express_scan_request_carries_size_payload_and_xor_checksum():
    # A5 82 05 | mode 0, flags 0, param 0 | checksum = A5 ^ 82 ^ 05 = 22
    assert express_scan_request() == bytes.fromhex("A58205" "0000000000" "22")


def test_motor_pwm_request_little_endian_with_checksum():
    # 660 = 0x0294 -> 94 02; checksum A5^F0^02^94^02 = C1
    assert motor_pwm_request(660) == bytes.fromhex("A5F0029402C1")
    assert motor_pwm_request(0) == bytes.fromhex("A5F002000057")
    with pytest.raises(ValueError):
        motor_pwm_request(1024)


def test_checksum_is_xor_of_all_bytes():
    assert checksum(b"") == 0
    assert checksum(bytes([0xA5, 0x82, 0x05, 0, 0, 0, 0, 0])) == 0x22


@pytest.mark.parametrize("descriptor, wire", [
    (INFO_DESCRIPTOR, "A55A1400000004"),
    (HEALTH_DESCRIPTOR, "A55A0300000006"),
    (SAMPLERATE_DESCRIPTOR, "A55A0400000015"),
    (SCAN_DESCRIPTOR, "A55A0500004081"),  # 5 bytes, send mode 1 (multiple) in bits 31:30
    (EXPRESS_DESCRIPTOR, "A55A5400004082"),  # 84 bytes, multiple, capsuled
])
def test_descriptors_encode_and_decode(descriptor, wire):
    assert descriptor.encode() == bytes.fromhex(wire)
    assert Descriptor.decode(bytes.fromhex(wire)) == descriptor


def test_descriptor_size_is_30_bits_and_mode_2_bits():
    d = Descriptor.decode(bytes.fromhex("A55AFFFFFFFF81"))
    assert d.size == (1 << 30) - 1 and d.mode == 3 and d.data_type == 0x81
    with pytest.raises(ProtocolError):
        Descriptor.decode(bytes.fromhex("A55B0500004081"))
    with pytest.raises(ProtocolError):
        Descriptor.decode(bytes.fromhex("A55A05"))


def test_device_info_layout():
    raw = bytes.fromhex("181D0107") + bytes(range(16))
    info = DeviceInfo.decode(raw)
    assert info.model == 0x18 and info.model_name == "A1M8"
    assert (info.firmware_major, info.firmware_minor, info.firmware) == (1, 29, "1.29")
    assert info.hardware == 7
    assert info.serial_hex == "000102030405060708090A0B0C0D0E0F"
    assert info.encode() == raw
    with pytest.raises(ProtocolError):
        DeviceInfo.decode(raw[:19])


def test_health_layout_little_endian_error_code():
    health = DeviceHealth.decode(bytes.fromhex("020280"))
    assert health == DeviceHealth(2, 0x8002)
    assert DeviceHealth(0, 0).encode() == b"\x00\x00\x00"
    with pytest.raises(ProtocolError):
        DeviceHealth.decode(bytes.fromhex("070000"))


def test_samplerate_layout():
    rate = SampleRate.decode(bytes.fromhex("F401FA00"))
    assert (rate.standard_us, rate.express_us) == (500, 250)
    assert rate.standard_hz == pytest.approx(2000.0) and rate.express_hz == pytest.approx(4000.0)


def test_model_names():
    assert model_name(0x18) == "A1M8"
    assert model_name(0x28) == "A2M8"
    assert model_name(0x1F) == "A1M15"


def test_parse_requests_skips_garbage_and_bad_checksums_and_keeps_partial():
    buf = bytearray(b"\x00\x11" + build_request(Cmd.GET_INFO) + bytes.fromhex("A5820500000000007F")
                    + express_scan_request() + b"\xA5\x82\x05\x00")
    reqs, bad = parse_requests(buf)
    assert [r.cmd for r in reqs] == [Cmd.GET_INFO, Cmd.EXPRESS_SCAN]
    assert reqs[1].payload == b"\x00" * 5
    assert bad == 2 + 9  # two garbage bytes + the whole request with a wrong checksum
    assert bytes(buf) == b"\xA5\x82\x05\x00"  # an incomplete request waits for more bytes
