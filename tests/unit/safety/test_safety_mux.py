"""Twist mux: priorities, per-source timeouts, floods, lock payloads (clock passed in)."""

from __future__ import annotations

import json

import msgpack
import pytest

from services.safety.mux import MuxOptions, TwistMux, parse_lock


def test_priority_order_and_unknown_sources_rank_last():
    mux = TwistMux(MuxOptions())
    mux.command("joystick", 0.1, 0.0, 0.0, 0.0)
    assert mux.select(0.0).source == "joystick"
    mux.command("explore", 0.2, 0.0, 0.0, 0.0)
    assert mux.select(0.0).source == "explore"
    mux.command("planner", 0.3, 0.0, 0.0, 0.0)
    assert mux.select(0.0).source == "planner"
    mux.command("teleop", 0.0, 0.0, 0.0, 0.0)  # a zero from teleop still holds the mux
    sel = mux.select(0.0)
    assert sel.source == "teleop" and sel.is_zero


def test_teleop_overrides_planner_and_planner_resumes_after_teleop_timeout():
    mux = TwistMux(MuxOptions(default_timeout_s=0.5, timeouts_s=(("teleop", 0.3),)))
    by_t = {}
    for i in range(60):  # 20 ms ticks of 0.05 s: the planner at 10 Hz all along, teleop for 0.5 s
        t = i * 0.05
        if i % 2 == 0:
            mux.command("planner", 0.4, 0.0, 0.0, t)
            if 20 <= i < 30:
                mux.command("teleop", -0.2, 0.0, 0.0, t)  # last at t = 1.4
        by_t[i] = mux.select(t + 0.01).source
    assert by_t[10] == "planner"
    assert by_t[20] == by_t[28] == "teleop"
    assert by_t[33] == "teleop"  # 1.66 s: within teleop's 0.3 s timeout of its last command (1.4)
    assert by_t[35] == by_t[40] == by_t[59] == "planner"  # 1.76 s on: resumed


def test_timeout_per_source_and_deadman():
    mux = TwistMux(MuxOptions(default_timeout_s=0.5, timeouts_s=(("teleop", 0.2),)))
    mux.command("teleop", 0.3, 0.0, 0.0, 10.0)
    mux.command("planner", 0.1, 0.0, 0.0, 10.0)
    assert mux.select(10.2).source == "teleop"
    assert mux.select(10.21).source == "planner"
    assert mux.select(10.51) is None  # every source timed out: the deadman
    assert mux.select(9.0) is None  # a clock going backwards does not resurrect anything


def test_flood_from_lower_source_cannot_starve_a_higher_one():
    mux = TwistMux(MuxOptions(default_timeout_s=0.5))
    choices = []
    for i in range(20000):  # explore floods at 10 kHz for 2 s; teleop at 10 Hz
        t = i * 1e-4
        mux.command("explore", 0.5, 0.0, 0.0, t)
        if i % 1000 == 0:
            mux.command("teleop", 0.1, 0.0, 0.0, t)
        choices.append(mux.select(t).source)
    assert set(choices) == {"teleop"}
    assert mux.received["explore"] == 20000 and mux.received["teleop"] == 20


def test_non_finite_commands_are_ignored():
    mux = TwistMux()
    assert not mux.command("teleop", float("nan"), 0.0, 0.0, 0.0)
    assert not mux.command("teleop", 0.0, float("inf"), 0.0, 0.0)
    assert mux.select(0.0) is None


def test_lock_stops_every_source_until_unlocked():
    mux = TwistMux()
    mux.command("teleop", 0.3, 0.0, 0.0, 0.0)
    assert mux.set_lock(True, "e-stop", 0.0)
    assert mux.select(0.0) is None
    assert not mux.set_lock(True, "again", 0.1)  # no change
    mux.command("teleop", 0.3, 0.0, 0.0, 0.2)
    assert mux.select(0.2) is None
    assert mux.set_lock(False, "", 0.3)
    assert mux.select(0.3).source == "teleop"


@pytest.mark.parametrize("payload, locked", [
    (b"", True),
    (b"\x00\xffgarbage", True),
    (b"true", True),
    (b"false", True),  # a bare false does NOT unlock (fail safe)
    (b"null", True),
    (b"[1, 2]", True),
    (json.dumps({"locked": True, "reason": "bumper"}).encode(), True),
    (json.dumps({"reason": "no locked field"}).encode(), True),
    (json.dumps({"locked": 0}).encode(), True),  # only the boolean false unlocks
    (json.dumps({"locked": "false"}).encode(), True),
    (json.dumps({"locked": False}).encode(), False),
    (msgpack.packb({"locked": False}), False),
    (msgpack.packb({"locked": True, "reason": "x"}), True),
    (msgpack.packb(1), True),
])
def test_lock_payload_semantics(payload, locked):
    assert parse_lock(payload)[0] is locked


def test_lock_reason_is_kept_and_bounded():
    assert parse_lock(json.dumps({"locked": True, "reason": "bumper"}).encode()) == (True, "bumper")
    assert parse_lock(b"") == (True, "lock requested")
    assert len(parse_lock(json.dumps({"locked": True, "reason": "r" * 5000}).encode())[1]) == 200
    assert parse_lock(json.dumps({"locked": True, "reason": 5}).encode()) == (True, "lock requested")


def test_options_are_validated():
    with pytest.raises(ValueError):
        MuxOptions(priorities=("teleop", "teleop"))
    with pytest.raises(ValueError):
        MuxOptions(default_timeout_s=0.0)
    with pytest.raises(ValueError):
        MuxOptions(timeouts_s=(("teleop", float("nan")),))
    assert MuxOptions(timeouts_s=(("teleop", 0.2),)).timeout_of("teleop") == 0.2
    assert MuxOptions().rank_of("anything") == 3
