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


def test_standard_garbage_and_truncation_together_leave_at_most_one_in_ten_thousand():
    # a truncated node's head joined to garbage, with the next node aligned after it, decodes as a
    # node with the right angle and checks: 3 check bits cannot tell (before: 177 of 38 k samples)
    r = fault_accuracy("standard", 0.05, 0.05, seconds=20.0, seed=1)
    assert r["off"] <= r["samples"] * 1e-4 and r["disordered_scans"] == 0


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
