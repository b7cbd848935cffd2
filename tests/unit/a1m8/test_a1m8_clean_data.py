"""The driver publishes no corrupt sample under emulated faults (issue: clean lidar data).

Every published sample of a faulty emulated stream is compared with the emulated truth at its
angle (services.a1m8.bench.fault_accuracy). Two scenes: "room" - a robot moving at 0.5 m/s and
turning at up to 1.7 rad/s on the bundled complex map (thin posts included); "random" - a still
lidar facing an independent random distance at every angle, a scene no room has, where a
misplaced sample always shows and no neighbour vouches for another."""

from __future__ import annotations

import numpy as np
import pytest

from services.a1m8 import nodes as nd
from services.a1m8.bench import fault_accuracy
from services.a1m8.driver import DriverOptions, clean_revolution
from services.a1m8.nodes import Nodes
from services.a1m8.stream import RevolutionAssembler, drop_intruders, drop_unexplained, rotation_between


@pytest.mark.parametrize("scene", ["room", "random"])
@pytest.mark.parametrize("garbage,drop", [(0.02, 0.0), (0.05, 0.0), (0.0, 0.02), (0.0, 0.05), (0.05, 0.05)])
def test_express_publishes_no_sample_off_under_faults(garbage, drop, scene):
    r = fault_accuracy("express", garbage, drop, seconds=6.0, seed=3, scene=scene)
    assert r["scans"] >= 38 and r["samples"] > 20000
    assert r["off"] == 0 and r["disordered_scans"] == 0
    if drop:
        assert r["dropped"] > 0  # capsules before a lost one are dropped and counted


@pytest.mark.parametrize("garbage,drop", [(0.02, 0.0), (0.05, 0.0), (0.0, 0.02), (0.0, 0.05)])
def test_standard_publishes_no_sample_off_under_garbage_or_lost_packets(garbage, drop):
    # before the packet checks: 10-69 samples of 40 k up to 14 m off, scans out of angle order
    r = fault_accuracy("standard", garbage, drop, seconds=20.0, seed=1)
    assert r["scans"] >= 130 and r["off"] == 0 and r["disordered_scans"] == 0
    assert r["dropped"] < 0.07 * r["samples"]  # the price: samples next to a fault are not published


@pytest.mark.parametrize("rate", [0.02, 0.05])
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_standard_garbage_and_truncation_together_publish_no_sample_off(seed, rate):
    # without the scene check (--no-scene-check) at 5 %: 3 of 34 k in seed 4, 9 in seeds 1-10; the
    # truncated node completed by garbage that keeps the next node aligned has real angle, quality
    # and check bits: only its scene shows it
    r = fault_accuracy("standard", rate, rate, seconds=20.0, seed=seed)
    assert r["scans"] >= 130 and r["off"] == 0 and r["disordered_scans"] == 0
    assert r["dropped"] < 2.0 * rate * r["samples"]


def test_standard_in_a_random_distance_scene_publishes_no_sample_off_at_5_percent():
    # No neighbour vouches for anything in this scene, so every return needs the previous turn: the
    # truncated node completed by aligned garbage is caught unless a sample of the previous turn
    # within the lidar's possible motion happens to lie near its random distance (seeds 1-10: 1 left,
    # in seed 7; before the scene check 8, in 7 of 10), and a return whose slot was lost in the
    # previous turn is held back too (the price here: 7-8 % more dropped)
    for seed in (1, 2):
        r = fault_accuracy("standard", 0.05, 0.05, seconds=20.0, seed=seed, scene="random")
        assert r["off"] == 0 and r["disordered_scans"] == 0 and r["dropped"] < 0.2 * r["samples"]


def test_standard_clean_stream_drops_almost_nothing():
    r = fault_accuracy("standard", 0.0, 0.0, seconds=10.0, seed=1)
    assert r["off"] == 0 and r["samples"] > 19000
    assert r["dropped"] < 0.005 * r["samples"]  # 0.2 %: edge samples the previous turn did not see
    r = fault_accuracy("standard", 0.0, 0.0, seconds=10.0, seed=1, scene="random")
    assert r["off"] == 0 and r["samples"] > 19000
    assert r["dropped"] == r["dropped_scene"] < 290  # the first turn has no earlier one to vouch for it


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


def _wall(deg, mm):
    return _nodes(deg, mm, flag0=True)


def test_drop_unexplained_removes_a_random_distance_on_a_wall_and_keeps_a_thin_post_seen_before():
    deg = np.arange(0.5, 360, 1.25)
    mm = np.full(deg.size, 2000.0) + 200 * np.sin(np.radians(deg))  # a smooth surface
    now = mm.copy()
    now[40] = 6500.0  # a truncated node's garbage distance
    now[100] = 900.0  # a thin post, one sample wide
    before = mm.copy()
    before[100 + 4] = 905.0  # seen in the previous turn 5 deg away: the lidar turned
    kept, dropped = drop_unexplained(_wall(deg, now), _wall(deg, before), 1 / 7, 1.0, 3.0)
    assert dropped == 1 and 6500.0 not in set(kept.dist_mm()) and 900.0 in set(kept.dist_mm())
    # the post not seen before (or no previous turn at all): not vouched for, held back
    kept, dropped = drop_unexplained(_wall(deg, now), _wall(deg, mm), 1 / 7, 1.0, 3.0)
    assert dropped == 2
    kept, dropped = drop_unexplained(_wall(deg, now), None, 1 / 7, 1.0, 3.0)
    assert dropped == 2


def test_drop_unexplained_keeps_edges_grazing_surfaces_and_no_returns():
    deg = np.arange(0.5, 360, 1.25)
    mm = np.where(deg < 90, 1500.0, 4000.0)  # a depth edge at 90 deg
    mm[(deg > 200) & (deg < 220)] = np.linspace(3000, 7500, ((deg > 200) & (deg < 220)).sum())  # grazing wall
    mm[(deg > 300) & (deg < 310)] = 0.0  # nothing within range
    kept, dropped = drop_unexplained(_wall(deg, mm), _wall(deg, mm), 1 / 7, 1.0, 3.0)
    assert dropped == 0 and len(kept) == deg.size


def test_rotation_between_finds_the_turn_of_the_lidar():
    deg = np.arange(0.5, 360, 1.25)
    rng = np.random.default_rng(0)
    mm = np.repeat(rng.uniform(500, 6000, deg.size // 8 + 1), 8)[:deg.size]  # flat patches
    turned = np.roll(mm, -6)  # the scene moved 6 steps (7.5 deg) towards lower angles
    assert rotation_between(deg, turned, deg, mm, 20.0) == pytest.approx(7.5, abs=0.63)  # to half a step


def test_emulated_turns_continue_at_a_constant_sample_rate():
    from services.a1m8.emulator import ConstantRateAngles

    angles = ConstantRateAngles(seed=0)
    turns = [angles() for _ in range(50)]
    counts = [t.size for t in turns]
    assert 559 <= min(counts) and max(counts) <= 601 and max(np.abs(np.diff(counts))) <= 5  # a motor drifts (< 1 %)
    for prev, nxt in zip(turns, turns[1:]):
        assert np.all(np.diff(nxt) > 0) and 0.0 < nxt[0] and nxt[-1] < 360.0
        step = 360.0 / prev.size
        assert 0.5 * step < (360.0 - prev[-1]) + nxt[0] < 1.5 * step  # the next turn goes on where this one ended


def test_cleaner_holds_back_unexplained_returns_without_a_recent_reference():
    from services.a1m8.driver import RevolutionCleaner
    from services.a1m8.stream import Revolution

    deg = np.arange(0.5, 360, 1.25)
    mm = np.full(deg.size, 2000.0)
    mm[60] = 900.0  # a thin post, in both turns
    cleaner = RevolutionCleaner("standard", DriverOptions(scan_mode="standard"))
    assert cleaner.clean(Revolution(_nodes(deg, mm), 10.0, 0.14))[1] == 1  # first turn: nothing vouches
    assert cleaner.clean(Revolution(_nodes(deg, mm), 10.14, 0.14))[1] == 0  # the turn before shows it
    assert cleaner.clean(Revolution(_nodes(deg, mm), 12.0, 0.14))[1] == 1  # 1.9 s later: too old to vouch
    assert RevolutionCleaner("express", DriverOptions()).clean(Revolution(_nodes(deg, mm), 0.0, 0.14))[1] == 0
