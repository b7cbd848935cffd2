"""The driver publishes no corrupt sample under emulated faults (issue: clean lidar data).

Every published sample of a faulty emulated stream is compared with the emulated truth at its
angle (services.a1m8.bench.fault_accuracy; the scene has an independent random distance at every
angle, so a misplaced sample always shows)."""

from __future__ import annotations

import numpy as np
import pytest

from services.a1m8 import nodes as nd
from services.a1m8.bench import fault_accuracy
from services.a1m8.driver import DriverOptions, clean_revolution
from services.a1m8.nodes import Nodes
from services.a1m8.stream import RevolutionAssembler, drop_intruders


@pytest.mark.parametrize("garbage,drop", [(0.02, 0.0), (0.05, 0.0), (0.0, 0.02), (0.0, 0.05), (0.05, 0.05)])
def test_express_publishes_no_sample_off_under_faults(garbage, drop):
    r = fault_accuracy("express", garbage, drop, seconds=6.0, seed=3)
    assert r["scans"] >= 38 and r["samples"] > 20000
    assert r["off"] == 0 and r["disordered_scans"] == 0
    if drop:
        assert r["dropped"] > 0  # capsules before a lost one are dropped and counted


@pytest.mark.parametrize("garbage,drop", [(0.02, 0.0), (0.05, 0.0), (0.0, 0.02), (0.0, 0.05)])
def test_standard_publishes_no_sample_off_under_garbage_or_lost_packets(garbage, drop):
    # before: 10-69 samples of 40 k up to 14 m off, scans out of angle order
    r = fault_accuracy("standard", garbage, drop, seconds=20.0, seed=1)
    assert r["scans"] >= 130 and r["off"] == 0 and r["disordered_scans"] == 0
    assert r["dropped"] < 0.08 * r["samples"]  # the price: samples next to a fault are not published


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_standard_garbage_and_truncation_together_at_2_percent_publish_no_sample_off(seed):
    # before the lost-slot grid check and the first-byte rule: 1 of 38 k in seeds 1 and 4
    r = fault_accuracy("standard", 0.02, 0.02, seconds=20.0, seed=seed)
    assert r["scans"] >= 130 and r["off"] == 0 and r["disordered_scans"] == 0
    assert r["dropped"] < 0.04 * r["samples"]


def test_standard_garbage_and_truncation_together_at_5_percent_leave_at_most_one_per_stream():
    # What is left: a truncated node's first 3-4 bytes completed by exactly enough garbage that the
    # next node is aligned (nothing is lost, no byte is skipped), or garbage landing exactly on a lost
    # node's grid slot: the right angle, valid check bits, neighbours one step away on each side.
    # (before: 1-2 per 20 s stream, up to 7.3 m off; before the packet checks: 177 of 38 k)
    offs = [fault_accuracy("standard", 0.05, 0.05, seconds=20.0, seed=seed) for seed in (1, 2)]
    for r in offs:
        assert r["off"] <= 1 and r["disordered_scans"] == 0 and r["dropped"] < 0.09 * r["samples"]


def test_standard_clean_stream_drops_nothing():
    r = fault_accuracy("standard", 0.0, 0.0, seconds=10.0, seed=1)
    assert r["off"] == 0 and r["dropped"] == 0 and r["samples"] > 19000


def _nodes(deg, mm, flag0=True):
    deg = np.asarray(deg, float)
    flag = np.zeros(deg.size, np.uint8)
    flag[0] = int(flag0)
    return Nodes((deg * 16384 / 90).astype(np.uint16), (np.asarray(mm, float) * 4).astype(np.uint32),
                 np.full(deg.size, 188, np.uint8), flag)


def test_drop_intruders_removes_an_inserted_sample_and_one_out_of_order():
    deg = list(np.arange(0, 30, 1.25))
    mm = [1000.0] * len(deg)
    deg.insert(5, 5.7)          # between 5.0 and 6.25: its neighbours are one step apart
    mm.insert(5, 7000.0)
    deg.insert(12, 9.0)         # a step back
    mm.insert(12, 6000.0)
    kept, dropped = drop_intruders(_nodes(deg, mm))
    assert dropped == 2
    assert np.allclose(kept.dist_mm(), 1000.0, atol=0.5)
    assert kept.flag[0] == 1


def test_drop_intruders_keeps_a_clean_revolution_with_gaps():
    deg = np.delete(np.arange(0, 360, 1.25), [10, 11, 50])  # lost nodes leave gaps, not intruders
    kept, dropped = drop_intruders(_nodes(deg, np.linspace(300, 8000, deg.size)))
    assert dropped == 0 and len(kept) == deg.size


def test_clean_revolution_applies_the_a1m8_range_by_default():
    o = DriverOptions()
    assert (o.range_min_m, o.range_max_m) == (0.15, 12.0)
    nodes, _ = clean_revolution(_nodes(np.arange(0, 20, 1.0), [100.0] + [1000.0] * 18 + [12500.0]), "express", o)
    mm = nodes.dist_mm()
    assert mm[0] == 0 and mm[-1] == 0 and np.all(mm[1:-1] == 1000.0)


def test_assembler_restores_a_start_flag_lost_with_a_packet():
    asm = RevolutionAssembler(min_samples=10)
    deg = np.concatenate([np.arange(0, 360, 1.0), np.arange(0.5, 360, 1.0), np.arange(0.2, 90, 1.0)])
    nodes = _nodes(deg, np.full(deg.size, 1000.0))
    flag = nodes.flag.copy()
    flag[720] = 1  # the third revolution's flag arrived; the second one's was in a lost packet
    revs = asm.push(Nodes(nodes.angle_z_q14, nodes.dist_mm_q2, nodes.quality, flag), 1.0)
    assert [len(r.nodes) for r in revs] == [360, 360]
    assert asm.restored_flags == 1
    assert nd.ANGLE_360_Q6 > 0


def test_drop_intruders_removes_garbage_in_a_lost_nodes_slot_off_the_grid():
    # a lost node (slot 20) and a garbage node inside its gap: neighbours two steps apart, as around
    # any lost node, but it splits the gap into odd steps (1.35 + 0.65) and sits off the grid
    deg = list(np.arange(0, 60, 1.25))
    mm = [1000.0 + 10 * i for i in range(len(deg))]
    del deg[20], mm[20]
    deg.insert(20, 20 * 1.25 + 0.35 * 1.25)
    mm.insert(20, 9000.0)
    kept, dropped = drop_intruders(_nodes(deg, mm))
    assert dropped == 1 and 9000.0 not in set(np.round(kept.dist_mm()))
    # on the grid it is indistinguishable from the real node: kept (what 3 check bits allow)
    deg[20] = 20 * 1.25
    kept, dropped = drop_intruders(_nodes(deg, mm))
    assert dropped == 0


def test_drop_intruders_removes_a_truncated_head_completed_by_the_next_nodes_first_byte():
    # node 9's first 3 bytes, then node 10 lost after its first byte (quality 47, !S set: 0xBE), then
    # one garbage byte: node 9 decodes with its own angle and distance 0x37BE (q2)
    deg = list(np.arange(0, 60, 1.25))
    mm = [1000.0 + 10 * i for i in range(len(deg))]
    mm[9] = 0x37BE / 4
    del deg[10], mm[10]
    kept, dropped = drop_intruders(_nodes(deg, mm))
    assert dropped == 1 and len(kept) == len(deg) - 1 and 0x37BE / 4 not in set(kept.dist_mm())
    # a real distance before the same gap whose low byte is no first byte of a node is kept
    mm[9] = 0x3740 / 4
    kept, dropped = drop_intruders(_nodes(deg, mm))
    assert dropped == 0
