"""Stream resynchronisation (garbage, truncation, boot banner) and revolution assembly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.a1m8 import nodes as nd
from services.a1m8.nodes import Nodes
from services.a1m8.protocol import EXPRESS_DESCRIPTOR, HEALTH_DESCRIPTOR, SCAN_DESCRIPTOR, DeviceHealth
from services.a1m8.stream import ResponseReader, RevolutionAssembler, ScanStreamDecoder

BANNER = b"RP LIDAR System.\r\nFirmware Ver 1.29 - rc9, HW Ver 7\r\nModel: 18\r\n"
STEP_DEG = 360.0 / 290  # standard scan: ~290 nodes per revolution


def standard_packets(n: int, first_deg: float = 3.0, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    unwrapped = first_deg + np.arange(n) * STEP_DEG
    start = np.r_[False, np.diff(np.floor(unwrapped / 360.0)) > 0]
    data = nd.encode_standard(unwrapped, rng.uniform(150, 8000, n), rng.integers(10, 64, n), start)
    return [data[i * 5:(i + 1) * 5] for i in range(n)]


def express_packets(m: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    angle = 1.0 + np.arange(32 * m) * (360.0 / 580)
    data, _ = nd.encode_capsules(angle, rng.uniform(0, 8000, 32 * m), first=True)
    return [data[i * 84:(i + 1) * 84] for i in range(m)]


def decode_all(mode: str, stream: bytes, chunk: int = 97) -> tuple[Nodes, ScanStreamDecoder]:
    dec = ScanStreamDecoder(mode)
    parts = [dec.feed(stream[i:i + chunk]) for i in range(0, len(stream), chunk)]
    parts.append(dec.flush())
    return Nodes.concat(parts), dec


def rows(n: Nodes) -> list[tuple[int, int, int, int]]:
    return list(zip(n.angle_z_q14.tolist(), n.dist_mm_q2.tolist(), n.quality.tolist(), n.flag.tolist()))


def is_subsequence(small: list, big: list) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def test_descriptor_after_banner_is_found_and_banner_counted():
    packets = standard_packets(20)
    stream = BANNER + SCAN_DESCRIPTOR.encode() + b"".join(packets)
    out, dec = decode_all("standard", stream, chunk=7)
    assert len(out) == 20
    assert dec.bad_bytes == len(BANNER)
    assert dec.resyncs == 0


def test_truncated_standard_node_is_skipped_and_counted():
    packets = standard_packets(30)
    stream = SCAN_DESCRIPTOR.encode() + b"".join(packets[:10]) + packets[10][:3] + b"".join(packets[11:])
    out, dec = decode_all("standard", stream)
    clean = nd.decode_standard(np.frombuffer(b"".join(packets[:10] + packets[11:]), np.uint8).reshape(-1, 5))
    assert rows(out) == rows(clean)
    assert dec.bad_bytes == 3


def test_truncated_capsule_is_skipped_and_its_neighbours_decode_exactly():
    packets = express_packets(12)
    clean, _ = decode_all("express", EXPRESS_DESCRIPTOR.encode() + b"".join(packets[:5] + packets[6:]))
    stream = EXPRESS_DESCRIPTOR.encode() + b"".join(packets[:5]) + packets[5][:40] + b"".join(packets[6:])
    out, dec = decode_all("express", stream)
    assert rows(out) == rows(clean)
    assert dec.bad_bytes == 40


GARBAGE = st.binary(min_size=1, max_size=60)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(GARBAGE, st.integers(3, 12)), min_size=1, max_size=8), st.integers(1, 200))
def test_standard_garbage_never_raises_and_every_packet_after_it_is_recovered(events, chunk):
    total = sum(n for _, n in events)
    packets = standard_packets(total, seed=total)
    stream = bytearray(SCAN_DESCRIPTOR.encode())
    pos = 0
    before_garbage = set()  # a node right before garbage may be a truncated head: not trusted
    for garbage, n in events:
        if pos:
            before_garbage.add(pos - 1)
        stream += garbage + b"".join(packets[pos:pos + n])
        pos += n
    out, dec = decode_all("standard", bytes(stream), chunk)
    kept = [p for i, p in enumerate(packets) if i not in before_garbage]
    clean = nd.decode_standard(np.frombuffer(b"".join(kept), np.uint8).reshape(-1, 5))
    assert is_subsequence(rows(clean), rows(out))
    assert dec.untrusted_nodes <= len(before_garbage)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(GARBAGE, st.integers(1, 4)), min_size=1, max_size=6), st.integers(1, 300))
def test_express_garbage_never_raises_and_every_capsule_after_it_is_recovered(events, chunk):
    total = sum(n for _, n in events)
    packets = express_packets(total + 1, seed=total)
    clean, _ = decode_all("express", EXPRESS_DESCRIPTOR.encode() + b"".join(packets))
    stream = bytearray(EXPRESS_DESCRIPTOR.encode())
    pos = 0
    for garbage, n in events:
        stream += garbage + b"".join(packets[pos:pos + n])
        pos += n
    stream += packets[pos]
    out, dec = decode_all("express", bytes(stream), chunk)
    assert rows(out) == rows(clean)  # garbage between capsules does not change the interpolation
    assert dec.bad_bytes == sum(len(g) for g, _ in events)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.binary(max_size=2000), st.sampled_from(["standard", "express"]))
def test_pure_garbage_never_raises(data, mode):
    out, dec = decode_all(mode, data, 64)
    assert dec.bad_bytes <= len(data)
    assert len(out) >= 0


def test_response_reader_skips_banner_and_other_replies():
    reply = HEALTH_DESCRIPTOR.encode() + DeviceHealth(0, 0).encode()
    reader = ResponseReader(HEALTH_DESCRIPTOR)
    stream = BANNER + b"\xA5\x5A\x14" + reply
    got = None
    for i in range(0, len(stream), 5):
        got = got or reader.feed(stream[i:i + 5])
    assert got == b"\x00\x00\x00"
    assert reader.bad_bytes == len(BANNER) + 3


def test_revolution_assembler_cuts_at_start_flags_and_stamps_first_sample():
    flags = np.zeros(1000, np.uint8)
    flags[[100, 400, 700]] = 1
    batch = Nodes(np.arange(1000, dtype=np.uint16), np.full(1000, 4000, np.uint32), np.full(1000, 188, np.uint8), flags)
    asm = RevolutionAssembler(sample_period_s=0.001, min_samples=50)
    revs = asm.push(batch.slice(0, 500), 10.0) + asm.push(batch.slice(500, 1000), 10.5)
    assert [len(r.nodes) for r in revs] == [300, 300]  # the partial first turn (100 samples) is dropped
    assert revs[0].nodes.angle_z_q14[0] == 100 and revs[0].nodes.flag[0] == 1 and revs[0].nodes.flag[1:].sum() == 0
    assert revs[0].stamp == pytest.approx(10.0 - 399 * 0.001)
    assert revs[0].scan_time == pytest.approx(0.3)
    assert asm.dropped == 0


def test_revolution_assembler_drops_short_turns():
    flags = np.zeros(300, np.uint8)
    flags[[0, 100, 110, 250]] = 1
    batch = Nodes(np.zeros(300, np.uint16), np.zeros(300, np.uint32), np.zeros(300, np.uint8), flags)
    asm = RevolutionAssembler(min_samples=50)
    revs = asm.push(batch, 1.0)
    assert [len(r.nodes) for r in revs] == [100, 140]
    assert asm.dropped == 1
