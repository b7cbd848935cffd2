"""Standard node bit layout and legacy express capsule maths, from hand-written byte vectors."""

from __future__ import annotations

import numpy as np
import pytest

from services.a1m8 import nodes as nd
from services.a1m8.nodes import ExpressDecoder, Nodes


def q14(deg: float) -> int:
    """The SDK's conversion of a q6 angle to q14: (q6 << 8) / 90."""
    return (int(round(deg * 64)) << 8) // 90


# ---------------------------------------------------------------- standard nodes

def test_standard_node_bit_layout():
    # quality 47, S=1 (!S=0), angle 90 deg (q6 5760 -> word 5760<<1|1 = 0x2D01), distance 1000 mm (q2 4000)
    raw = np.frombuffer(bytes.fromhex("BD012DA00F"), np.uint8).reshape(1, 5)
    assert nd.standard_valid(raw).tolist() == [True]
    n = nd.decode_standard(raw)
    assert n.angle_z_q14.tolist() == [16384]  # exactly 90 deg
    assert n.dist_mm_q2.tolist() == [4000]
    assert n.quality.tolist() == [188]  # the SDK's HQ quality keeps the 6-bit value shifted by 2
    assert n.flag.tolist() == [1]
    assert n.angles_deg()[0] == pytest.approx(90.0) and n.dist_mm()[0] == 1000.0


@pytest.mark.parametrize("hexbytes, why", [
    ("BF012DA00F", "S and !S both set"),
    ("BC012DA00F", "S and !S both clear"),
    ("BD002DA00F", "check bit clear"),
    ("BE01B4A00F", "angle 360 deg (q6 23040) is out of range"),
])
def test_standard_node_validation(hexbytes, why):
    raw = np.frombuffer(bytes.fromhex(hexbytes), np.uint8).reshape(1, 5)
    assert nd.standard_valid(raw).tolist() == [False], why


def test_standard_encode_decode_roundtrip_vectorised():
    rng = np.random.default_rng(3)
    angle = np.sort(rng.uniform(0, 360, 400))
    dist = rng.uniform(0, 12000, 400)
    start = np.zeros(400, bool)
    start[0] = True
    raw = np.frombuffer(nd.encode_standard(angle, dist, np.full(400, 15), start), np.uint8).reshape(-1, 5)
    assert nd.standard_valid(raw).all()
    n = nd.decode_standard(raw)
    assert np.abs(n.angles_deg() - angle).max() < 1 / 64 + 90 / 16384
    assert np.abs(n.dist_mm() - dist).max() <= 0.125
    assert n.flag.tolist() == start.astype(int).tolist()
    assert set(n.quality.tolist()) == {15 << 2}


# ---------------------------------------------------------------- express capsules

def capsule(start_q6: int, cabins: dict[int, tuple[int, int, int]] | None = None, start_flag: bool = False) -> bytes:
    """84-byte legacy capsule; cabins: index -> (d1 word, d2 word, offsets byte)."""
    body = bytearray(82)
    word = start_q6 | (0x8000 if start_flag else 0)
    body[0], body[1] = word & 0xFF, word >> 8
    for i, (d1, d2, off) in (cabins or {}).items():
        o = 2 + 5 * i
        body[o:o + 5] = bytes((d1 & 0xFF, d1 >> 8, d2 & 0xFF, d2 >> 8, off))
    cs = 0
    for b in body:
        cs ^= b
    return bytes((0xA0 | (cs & 0xF), 0x50 | (cs >> 4))) + bytes(body)


def as_array(*caps: bytes) -> np.ndarray:
    return np.frombuffer(b"".join(caps), np.uint8).reshape(-1, 84)


def test_capsule_sync_nibbles_and_checksum():
    cap = capsule(640, {0: (4000, 8001, 0x84)}, start_flag=True)
    arr = as_array(cap)
    assert cap[0] >> 4 == 0xA and cap[1] >> 4 == 0x5
    assert nd.capsule_valid(arr).tolist() == [True]
    assert nd.capsule_start_q6(arr).tolist() == [640]  # the start flag (bit 15) is masked off
    bad = bytearray(cap)
    bad[40] ^= 0x01
    assert nd.capsule_valid(as_array(bytes(bad))).tolist() == [False]
    bad = bytearray(cap)
    bad[0] = 0xB0 | (cap[0] & 0xF)
    assert nd.capsule_valid(as_array(bytes(bad))).tolist() == [False]


def test_capsule_angles_interpolate_to_next_start_and_subtract_offsets():
    # capsule A starts at 10 deg, B at 14 deg: 32 samples 0.125 deg apart
    # cabin 0: d1 = 1000 mm << 2, dtheta1 = 4 q3 (0.5 deg); d2 = 2000 mm << 2 | 1, dtheta2 = 8 | 1<<4 = 24 q3 (3 deg)
    a = capsule(640, {0: (4000, 8001, 0x84)}, start_flag=True)
    b = capsule(896)
    dec = ExpressDecoder()
    assert len(dec.push(as_array(a))) == 0  # waits for the next start angle
    n = dec.push(as_array(b))
    assert len(n) == 32
    assert n.angle_z_q14[0] == q14(10.0 - 0.5)
    assert n.angle_z_q14[1] == q14(10.125 - 3.0)
    assert n.angle_z_q14[2:].tolist() == [q14(10.0 + 0.125 * k) for k in range(2, 32)]
    assert n.dist_mm_q2[:2].tolist() == [4000, 8000]  # low two bits (offset bits) are masked
    assert n.quality[:3].tolist() == [188, 188, 0]
    assert not n.flag.any()


def test_capsule_angle_wraps_at_360_and_flags_the_revolution_start():
    a = capsule(358 * 64, {k: (4 * (100 + k), 4 * (200 + k), 0) for k in range(16)})
    b = capsule(2 * 64)  # next start past 0 deg: the step is (2 - 358) mod 360 = 4 deg
    dec = ExpressDecoder()
    dec.push(as_array(a))
    n = dec.push(as_array(b))
    deg = n.angles_deg()
    expect = np.mod(358.0 + 0.125 * np.arange(32), 360.0)
    assert np.abs(deg - expect).max() < 0.01
    assert np.flatnonzero(n.flag).tolist() == [16]  # the sample at 360.0 = 0 deg starts a revolution


def test_express_encode_decode_roundtrip_over_several_revolutions():
    rng = np.random.default_rng(7)
    n_samples = 32 * 80
    step = 360.0 / 577
    angle = 5.0 + np.arange(n_samples) * step + rng.uniform(-0.2, 0.2, n_samples) * step
    dist = rng.uniform(0, 8000, n_samples)
    data, _ = nd.encode_capsules(angle, dist, first=True)
    caps = np.frombuffer(data, np.uint8).reshape(-1, 84)
    assert nd.capsule_valid(caps).all()
    dec = ExpressDecoder()
    out = Nodes.concat([dec.push(caps[:33]), dec.push(caps[33:]), dec.flush()])
    assert len(out) == n_samples
    err = (out.angles_deg() - np.mod(angle, 360.0) + 180.0) % 360.0 - 180.0
    assert np.abs(err[:-32]).max() < 0.1  # offset (1/8 deg) and q6 rounding
    assert np.abs(err[-32:]).max() < 0.5  # the last capsule's step is extrapolated at flush
    assert np.abs(out.dist_mm() - np.round(dist)).max() == 0
    true_wraps = np.flatnonzero(np.diff(np.floor(angle / 360.0)) > 0) + 1
    decoded_wraps = np.flatnonzero(np.diff(out.angles_deg()) < -180.0) + 1  # where the decoded angle passes 0
    assert np.flatnonzero(out.flag).tolist() == decoded_wraps.tolist()
    assert np.abs(decoded_wraps - true_wraps).max() <= 1


def test_express_capsule_before_lost_ones_is_dropped_not_guessed():
    step = 360.0 / 580
    angle = np.arange(32 * 10) * step
    data, _ = nd.encode_capsules(angle, np.full(angle.size, 1000.0))
    caps = np.frombuffer(data, np.uint8).reshape(-1, 84)
    for lost in ([4, 5, 6], [4]):  # three capsules lost, then one (a step of 2: the usual case)
        kept = np.delete(caps, lost, axis=0)
        dec = ExpressDecoder()
        out = Nodes.concat([dec.push(kept), dec.flush()])
        # capsule 3's samples would be spread over the gap: it is dropped and counted, the rest exact
        assert len(out) == 32 * (10 - len(lost) - 1)
        assert dec.dropped_samples == 32
        expect = np.delete(angle.reshape(10, 32), [3] + lost, axis=0).reshape(-1)
        assert np.abs(out.angles_deg() - expect).max() < 0.2
