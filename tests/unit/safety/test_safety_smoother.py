"""Velocity smoother: speed, acceleration and deadband limits, the deadman ramp (clock passed in)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.safety.smoother import SmootherOptions, VelocitySmoother, limit_target


def run(smoother, target, t0, t1, dt=0.01):
    if smoother._last_s is None:
        smoother.step(smoother.current, t0 - dt)  # prime the clock (the first step counts as a long gap)
    out = []
    t = t0
    while t <= t1 + 1e-9:
        out.append((t, smoother.step(target, t)))
        t += dt
    return out


def test_speed_limits_and_deadband():
    o = SmootherOptions(max_vx_mps=0.5, max_vy_mps=0.3, max_wz_radps=1.0, deadband_vx_mps=0.02)
    assert limit_target((2.0, -2.0, 5.0), o) == (0.5, -0.3, 1.0)
    assert limit_target((0.015, 0.0, 0.0), o) == (0.0, 0.0, 0.0)
    assert limit_target((-0.015, 0.0, 0.0), o) == (0.0, 0.0, 0.0)
    assert limit_target(None, o) == (0.0, 0.0, 0.0)


def test_acceleration_is_limited_and_target_reached():
    s = VelocitySmoother(SmootherOptions(accel_vx_mps2=1.0))
    out = run(s, (0.4, 0.0, 0.0), 0.0, 1.0)
    vx = np.array([v[0] for _, v in out])
    assert np.all(np.diff(vx) <= 1.0 * 0.01 + 1e-9)  # never more than accel x dt per step
    t_reach = next(t for t, v in out if v[0] == pytest.approx(0.4))
    assert t_reach == pytest.approx(0.4, abs=0.02)  # 0.4 m/s at 1 m/s^2
    assert vx[-1] == pytest.approx(0.4)


def test_deadman_brakes_to_zero_at_the_decel_limit():
    o = SmootherOptions(decel_vx_mps2=2.0)
    s = VelocitySmoother(o)
    s.set_current((0.4, 0.0, 0.0))
    s.step((0.4, 0.0, 0.0), 0.0)
    out = run(s, None, 0.01, 0.5)
    t_zero = next(t for t, v in out if v == (0.0, 0.0, 0.0))
    assert t_zero == pytest.approx(0.2, abs=0.015)
    assert o.stop_time_s((0.4, 0.0, 0.0)) == pytest.approx(0.2)
    assert all(v[0] >= 0.0 for _, v in out)  # brakes, never reverses


def test_direction_kept_while_ramping():
    s = VelocitySmoother(SmootherOptions(accel_vx_mps2=1.0, accel_vy_mps2=0.25))
    out = run(s, (0.4, 0.2, 0.0), 0.0, 2.0)
    for _, (vx, vy, _wz) in out[1:]:
        if vx:
            assert vy / vx == pytest.approx(0.5)  # omni: the commanded direction, the slow axis sets the pace
    assert out[-1][1][:2] == pytest.approx((0.4, 0.2))


def test_first_step_counts_as_a_long_gap():
    s = VelocitySmoother(SmootherOptions(accel_vx_mps2=1.0, max_dt_s=0.1))
    assert s.step((0.5, 0.0, 0.0), 123.0)[0] == pytest.approx(0.1)


def test_reversal_uses_the_braking_limit_and_dt_is_capped():
    s = VelocitySmoother(SmootherOptions(accel_vx_mps2=1.0, decel_vx_mps2=2.0, max_dt_s=0.1))
    s.set_current((0.3, 0.0, 0.0))
    s.step((0.3, 0.0, 0.0), 0.0)
    v = s.step((-0.3, 0.0, 0.0), 0.05)
    assert v[0] == pytest.approx(0.3 - 2.0 * 0.05)
    v = s.step((-0.3, 0.0, 0.0), 100.0)  # a long pause: only max_dt_s of ramp
    assert v[0] == pytest.approx(0.2 - 2.0 * 0.1)


def test_set_current_restarts_the_ramp_from_what_was_sent():
    s = VelocitySmoother(SmootherOptions(accel_vx_mps2=1.0))
    s.step((0.0, 0.0, 0.0), -0.01)
    for i in range(0, 40):
        s.step((0.5, 0.0, 0.0), i * 0.01)
    s.set_current((0.0, 0.0, 0.0))  # the collision monitor cut it
    v = s.step((0.5, 0.0, 0.0), 0.40)
    assert v[0] == pytest.approx(0.01)


def test_options_validated():
    with pytest.raises(ValueError):
        SmootherOptions(max_vx_mps=-1.0)
    with pytest.raises(ValueError):
        SmootherOptions(accel_vx_mps2=0.0)
    with pytest.raises(ValueError):
        SmootherOptions(decel_wz_radps2=math.inf)
