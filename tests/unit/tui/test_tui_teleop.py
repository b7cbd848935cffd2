"""Pure teleop state machine tests (clock passed in, no sleeping)."""

import pytest

from tui.teleop import STOP, Teleop, TeleopOptions, Velocity


def test_up_drives_forward_then_one_stop_after_window():
    t = Teleop(TeleopOptions(hold_s=0.25, first_hold_s=0.5))
    v = t.press("up", 0.0)
    assert v == Velocity(0.3, 0.0, 0.0)
    assert t.tick(0.1) == v and t.tick(0.45) == v
    assert t.tick(0.51) == STOP  # window ran out: exactly one stop
    assert t.tick(0.6) is None and t.tick(1.0) is None


def test_key_repeat_renews_and_release_stops_within_hold():
    t = Teleop(TeleopOptions(hold_s=0.25, first_hold_s=0.5))
    t.press("up", 0.0)
    now = 0.5
    while now < 3.0:  # terminal repeat at 30 Hz after 0.5 s delay
        t.press("up", now)
        assert t.tick(now + 0.01).vx > 0
        now += 1 / 30
    last = now - 1 / 30
    assert t.tick(last + 0.24).vx > 0
    assert t.tick(last + 0.26) == STOP


def test_omni_left_strafes_diff_left_turns():
    omni = Teleop(TeleopOptions(kinematics="omni"))
    assert omni.press("left", 0.0) == Velocity(0.0, 0.3, 0.0)
    assert omni.press("right", 0.1) == Velocity(0.0, -0.3, 0.0)  # newest wins on the axis
    diff = Teleop(TeleopOptions(kinematics="diff"))
    assert diff.press("left", 0.0) == Velocity(0.0, 0.0, 1.0)
    assert diff.press("right", 0.0) == Velocity(0.0, 0.0, -1.0)


def test_rotation_keys_and_combination():
    t = Teleop()
    assert t.press("a", 0.0) == Velocity(0.0, 0.0, 1.0)
    assert t.press("up", 0.1) == Velocity(0.3, 0.0, 1.0)
    assert t.press("d", 0.2) == Velocity(0.3, 0.0, -1.0)


def test_space_stops_immediately_and_no_extra_stop():
    t = Teleop()
    t.press("up", 0.0)
    assert t.press("space", 0.1) == STOP
    assert t.tick(0.2) is None
    assert not t.active(0.2)


def test_speed_keys_scale_and_clamp():
    t = Teleop(TeleopOptions(linear_mps=0.3, angular_radps=1.0, max_linear_mps=0.5))
    assert t.press("w", 0.0) is None  # idle: nothing to publish
    assert t.linear_mps == pytest.approx(0.33) and t.angular_radps == 1.0
    t.press("e", 0.0)
    assert t.angular_radps == pytest.approx(1.1)
    t.press("c", 0.0)
    t.press("x", 0.0)
    assert t.linear_mps == pytest.approx(0.3) and t.angular_radps == pytest.approx(1.0)
    for _ in range(50):
        t.press("q", 0.0)
    assert t.linear_mps == 0.5
    for _ in range(200):
        t.press("z", 0.0)
    assert t.linear_mps == t.options.min_linear_mps
    t.press("up", 1.0)
    v = t.press("q", 1.1)  # while driving: new speed goes out at once
    assert v is not None and v.vx == pytest.approx(t.options.min_linear_mps * 1.1)


def test_handles_and_unknown_keys():
    t = Teleop()
    for k in ("up", "down", "left", "right", "a", "d", "space", "q", "z", "w", "x", "e", "c"):
        assert t.handles(k)
    assert not t.handles("m") and t.press("m", 0.0) is None


def test_set_kinematics():
    t = Teleop()
    t.set_kinematics("diff")
    assert t.press("left", 0.0) == Velocity(0.0, 0.0, 1.0)


def test_bad_options():
    with pytest.raises(ValueError):
        TeleopOptions(kinematics="tank")
    with pytest.raises(ValueError):
        TeleopOptions(hold_s=0.6, first_hold_s=0.5)
