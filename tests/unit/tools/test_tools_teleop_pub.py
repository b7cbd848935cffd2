"""`lasernav teleop`'s key bindings (teleop_twist_keyboard's) and `lasernav pub`'s payloads (pure)."""

from __future__ import annotations

import msgpack
import pytest

from schemas import Goal, Twist
from services.tools.pub import payload_for
from services.tools.teleop import KeyboardTeleop
from services.tools.zenoh_cli_codec import CodecError


def test_i_drives_forward_until_the_key_timeout_then_one_stop():
    t = KeyboardTeleop(speed_mps=0.5, turn_radps=1.0, key_timeout_s=0.5)
    assert t.tick(0.0) is None
    t.press("i", 0.0)
    assert t.tick(0.1) == (0.5, 0.0, 0.0)
    t.press("i", 0.4)  # key repeat renews
    assert t.tick(0.8) == (0.5, 0.0, 0.0)
    assert t.tick(1.0) == (0.0, 0.0, 0.0)  # released: one stop
    assert t.tick(1.1) is None


@pytest.mark.parametrize("key, expect", [("j", (0.0, 0.0, 1.0)), ("l", (0.0, 0.0, -1.0)), ("u", (0.5, 0.0, 1.0)),
                                         (",", (-0.5, 0.0, 0.0)), ("J", (0.0, 0.5, 0.0)), ("L", (0.0, -0.5, 0.0)),
                                         ("O", (0.5, -0.5, 0.0)), ("M", (-0.5, 0.5, 0.0))])
def test_teleop_twist_keyboard_bindings(key, expect):
    t = KeyboardTeleop(speed_mps=0.5, turn_radps=1.0)
    t.press(key, 0.0)
    assert t.command(0.1) == pytest.approx(expect)


def test_k_or_any_other_key_stops_and_speed_keys_scale():
    t = KeyboardTeleop(speed_mps=0.5, turn_radps=1.0)
    t.press("i", 0.0)
    t.press("k", 0.1)
    assert t.command(0.2) == (0.0, 0.0, 0.0)
    t.press("q", 0.3)
    assert (t.speed_mps, t.turn_radps) == pytest.approx((0.55, 1.1))
    t.press("x", 0.3)
    t.press("e", 0.3)
    assert (t.speed_mps, t.turn_radps) == pytest.approx((0.495, 1.21))


def test_pub_payloads_are_validated_messages_with_a_stamp():
    goal = Goal.decode(payload_for("robot/goal", '{"x": 2.0, "y": 1.5}', raw=False), "robot/goal")
    assert (goal.x, goal.y) == (2.0, 1.5) and goal.stamp and goal.stamp > 1e9
    twist = Twist.decode(payload_for("robot/cmd_vel", '{"vx": 0.2}', raw=False), "robot/cmd_vel")
    assert twist.vx == 0.2 and twist.stamp > 1e9
    assert msgpack.unpackb(payload_for("robot/goal/cancel", "{}", raw=False)) == {}
    assert payload_for("robot/anything", '{"a": 1}', raw=True) == b'{"a": 1}'
    with pytest.raises(CodecError):
        payload_for("robot/goal", '{"x": "north"}', raw=False)
