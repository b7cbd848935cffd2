"""The restart policy of `lasernav up` (pure: the clock is passed in)."""

from __future__ import annotations

import pytest

from services.launch.supervisor import RestartOptions, RestartPolicy


def test_backoff_doubles_per_crash_and_is_capped():
    policy = RestartPolicy(RestartOptions(max_restarts=10, window_s=1000.0, backoff_initial_s=0.5, backoff_max_s=3.0))
    delays = [policy.on_crash("sim", float(t)) for t in range(6)]
    assert delays == [0.5, 1.0, 2.0, 3.0, 3.0, 3.0]


def test_gives_up_after_max_restarts_within_the_window():
    policy = RestartPolicy(RestartOptions(max_restarts=2, window_s=60.0))
    assert policy.on_crash("slam", 0.0) is not None
    policy.restarted("slam")
    assert policy.on_crash("slam", 10.0) is not None
    policy.restarted("slam")
    assert policy.on_crash("slam", 20.0) is None
    assert policy.crashes_in_window("slam") == 3
    assert policy.restarts() == {"slam": 2}


def test_old_crashes_leave_the_window_and_reset_the_backoff():
    policy = RestartPolicy(RestartOptions(max_restarts=1, window_s=60.0, backoff_initial_s=1.0))
    assert policy.on_crash("planner", 0.0) == 1.0
    assert policy.on_crash("planner", 61.0) == 1.0  # the first crash is out of the window
    assert policy.on_crash("planner", 62.0) is None


def test_children_are_counted_separately():
    policy = RestartPolicy(RestartOptions(max_restarts=1))
    assert policy.on_crash("sim", 0.0) is not None
    assert policy.on_crash("slam", 0.0) is not None
    policy.restarted("sim")
    assert policy.restarts() == {"sim": 1}


def test_zero_restarts_gives_up_at_once():
    assert RestartPolicy(RestartOptions(max_restarts=0)).on_crash("sim", 0.0) is None


@pytest.mark.parametrize("kwargs", [{"max_restarts": -1}, {"window_s": 0.0}, {"backoff_initial_s": -1.0},
                                    {"backoff_initial_s": 5.0, "backoff_max_s": 1.0}])
def test_bad_options_are_refused(kwargs):
    with pytest.raises(ValueError):
        RestartOptions(**kwargs)
