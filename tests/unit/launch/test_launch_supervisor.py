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


def test_stack_gives_up_at_once_on_a_usage_error_and_restarts_a_crash(tmp_path):
    """Stack.supervise with real (tiny) child processes: exit 2 = bad option, not restarted."""
    import sys
    import time

    from services.launch.up import Stack

    stack = Stack(str(tmp_path), env={})
    crash = stack.start("crasher", [])  # `python -m services.cli` with no command: usage, exit 2
    crash.popen.wait(30)
    assert crash.popen.returncode == 2
    policy = RestartPolicy(RestartOptions(max_restarts=5))
    assert stack.supervise(policy, time.monotonic()) is crash  # given up on at once
    stack.children.clear()
    other = stack.start("flaky", [])
    other.popen.wait(30)  # its usage text must be in the log before the restart marker is appended
    other.cmd = (sys.executable, "-c", "raise SystemExit(3)")  # a crash (exit 3): restarted after the backoff
    other.popen = __import__("subprocess").Popen(other.cmd)
    other.popen.wait(30)
    policy = RestartPolicy(RestartOptions(max_restarts=5, backoff_initial_s=0.0))
    now = time.monotonic()
    assert stack.supervise(policy, now) is None and other.restart_at_s is not None
    assert stack.supervise(policy, now + 0.01) is None
    assert policy.restarts() == {"flaky": 1}
    other.popen.wait(30)
    assert "restarted by lasernav up" in open(tmp_path / "flaky.log").read()
