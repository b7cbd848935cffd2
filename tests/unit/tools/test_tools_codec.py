"""The zenoh-cli msgpack codec (services.tools.zenoh_cli_codec): every message type prints as
JSON (arrays as lists), JSON text encodes to validated lasernav messages, bad input says why."""

from __future__ import annotations

import importlib.metadata as md
import json
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from schemas import (ALL_MESSAGES, CellGrid, DeviceStatus, ExploreStatus, Goal, MESSAGE_FOR_KEY, NavStatus, Odometry,
                     OccupancyGrid, Path as PathMsg, Pose, SafetyStatus, Scan, SlamStatus, Truth, Twist, keys,
                     to_jsonable)
from services.tools.zenoh_cli_codec import (CodecError, decode_msgpack, encode_msgpack, encode_value,
                                            message_class_for_key, payload_to_jsonable)


def samples() -> list:
    rng = np.random.default_rng(7)
    n = 577
    angles = np.linspace(np.pi, -np.pi, n, endpoint=False)
    return [
        Scan.from_polar(angles, rng.uniform(0.2, 7.9, n), stamp=10.0, seq=4, scan_time=0.14),
        OccupancyGrid(1.0, 2, 0.05, 300, 200, -5.0, -4.0, rng.choice(np.array([-1, 0, 100], np.int8), (200, 300))),
        CellGrid(1.0, 0.3, 20, 10, -3.0, -1.5, rng.integers(0, 3, (10, 20), dtype=np.uint8)),
        Twist(1.0, 0.3, -0.1, 0.5, "planner"),
        Pose(2.0, 5, 1.0, -2.0, 3.1, 0.9, 3.2),
        Goal(2.0, 1.5, theta=0.5, stamp=9.0),
        NavStatus(3.0, "navigating", {"x": 1.0, "y": 2.0}, 4.5, 12, "ok"),
        Truth(4.0, 1.0, 2.0, 0.1, 0.2, 0.0, 0.3, 4),
        DeviceStatus(5.0, "connected", "/dev/rplidar", "A1M8", "1.29", "7", "ABC", 0, 0, "standard", 10, 3, ""),
        PathMsg(6.0, rng.normal(size=(9, 2)).astype(np.float32), 4.2, 9, 0.4, "octile"),
        Odometry(7.0, 1.0, 2.0, 0.3, vx=0.2),  # the second round's messages
        SlamStatus(8.0, "mapping", "tracking", nodes=12),
        SafetyStatus(9.0, "slowed", nearest_m=0.6, source="teleop"),
        ExploreStatus(10.0, "exploring", frontiers=3, explored_m2=12.5),
    ]


KEY_FOR_CLASS = {cls: name for name, cls in MESSAGE_FOR_KEY.items()}


def test_samples_cover_every_message():
    assert {type(m) for m in samples()} == set(ALL_MESSAGES)


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_decoder_prints_every_message_as_one_json_line(msg):
    key = f"robot/{KEY_FOR_CLASS[type(msg)]}"
    line = decode_msgpack(key, msg.encode())
    assert "\n" not in line
    assert json.loads(line) == json.loads(json.dumps(to_jsonable(type(msg).decode(msg.encode()))))
    # the type tag alone is enough: the same payload on an unrelated key decodes the same
    assert json.loads(decode_msgpack("elsewhere/topic", msg.encode())) == json.loads(line)


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_encoder_round_trips_the_decoders_json(msg):
    key = f"lab/robot2/{KEY_FOR_CLASS[type(msg)]}"
    line = decode_msgpack(key, msg.encode())
    payload = encode_msgpack(key, line)
    back = type(msg).decode(payload, key)
    assert json.loads(decode_msgpack(key, payload)) == json.loads(line)
    assert isinstance(back, type(msg))


def test_json_goal_encodes_to_a_msgpack_goal_the_planner_decodes():
    payload = encode_msgpack("robot/goal", '{"x": 2.0, "y": 1.5}')
    assert not payload.lstrip().startswith(b"{")
    goal = Goal.decode(payload, "robot/goal")
    assert (goal.x, goal.y, goal.theta) == (2.0, 1.5, None)
    body = msgpack.unpackb(payload)
    assert body["t"] == "Goal" and body["v"] == 1


def test_key_lookup_uses_the_longest_known_suffix():
    assert message_class_for_key("robot/goal") is Goal
    assert message_class_for_key("robot/nav/status") is NavStatus
    assert message_class_for_key("lab/r1/sim/truth") is Truth
    assert message_class_for_key("robot/goal/cancel") is None
    assert message_class_for_key("robot/unknown") is None


@pytest.mark.parametrize("value, fragment", [
    ('{"x": 2.0}', "missing field(s) y"),
    ('{"x": 2.0, "y": 1.0, "z": 3}', "no field(s) z"),
    ('{"x": "a", "y": 1.0}', "invalid Goal"),
    ('{"x": NaN, "y": 1.0}', "invalid Goal"),
    ("[1, 2]", "JSON object"),
    ("not json", "JSON object"),
])
def test_bad_goal_text_raises_one_clear_error(value, fragment):
    with pytest.raises(CodecError) as err:
        encode_value("robot/goal", value)
    assert fragment in str(err.value) and "robot/goal" in str(err.value)


def test_zenoh_cli_encoder_turns_a_bad_value_into_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as exited:
        encode_msgpack("robot/goal", '{"y": 1.0}')
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robot/goal" in err and "missing field(s) x" in err


def test_keys_without_a_message_pack_json_or_text():
    assert msgpack.unpackb(encode_msgpack(f"robot/{keys.GOAL_CANCEL}", "{}")) == {}
    assert msgpack.unpackb(encode_msgpack("robot/x", "hello")) == "hello"
    assert msgpack.unpackb(encode_msgpack("robot/x", "[1, 2.5]")) == [1, 2.5]


def test_decoder_falls_back_for_foreign_payloads():
    value, kind = payload_to_jsonable("robot/x", msgpack.packb({"a": b"\x01\x02", "n": [1, 2]}))
    assert kind == "msgpack" and value == {"a": "0102", "n": [1, 2]}
    value, kind = payload_to_jsonable("robot/x", b'{"x": 1}')
    assert kind == "json" and value == {"x": 1}
    value, kind = payload_to_jsonable("robot/pose", b"\x00\xff\xfe" * 200)
    assert kind == "raw" and value["len"] == 600 and value["truncated"] and len(value["hex"]) == 512
    # a truncated Pose on the pose key is not a Pose: shown raw, never raises
    value, kind = payload_to_jsonable("robot/pose", Pose(1.0, 1, 0, 0, 0).encode()[:-3])
    assert kind in ("raw", "msgpack")
    assert json.loads(decode_msgpack("robot/pose", b"\xc1")) == {"len": 1, "hex": "c1"}


def test_deeply_nested_foreign_payloads_print_raw_instead_of_raising():
    from services.tools.echo import format_line

    nested: list = []
    for _ in range(900):
        nested = [nested]
    for payload in (b"[" * 100000, msgpack.packb(nested)):
        value, kind = payload_to_jsonable("robot/x", payload)
        assert kind == "raw" and value["len"] == len(payload)
        assert json.loads(format_line("robot/x", payload))["len"] == len(payload)
        assert json.loads(decode_msgpack("robot/x", payload))["len"] == len(payload)


def test_entry_points_are_registered_for_zenoh_cli():
    for group, func in (("zenoh_cli.codecs.encoders", encode_msgpack), ("zenoh_cli.codecs.decoders", decode_msgpack)):
        found = {ep.name: ep for ep in md.entry_points(group=group)}
        if "msgpack" not in found:
            pytest.fail(f"entry point '{group}: msgpack' missing - run `pip install -e .` after editing pyproject.toml")
        assert found["msgpack"].load() is func


def test_zenoh_cli_offers_the_msgpack_codec():
    zenoh_cli = Path(sys.executable).with_name("zenoh")
    if not zenoh_cli.exists():
        pytest.skip("zenoh-cli is not installed (pip install -r requirements-dev.txt)")
    out = subprocess.run([str(zenoh_cli), "put", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "msgpack" in out.stdout


def test_json_line_of_non_finite_numbers_stays_valid_json():
    line = decode_msgpack("robot/x", msgpack.packb({"a": float("nan"), "b": [1.0, float("inf")]}))
    assert json.loads(line) == {"a": "nan", "b": [1.0, "inf"]}
