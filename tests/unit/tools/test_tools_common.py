"""Pure parts of the bus tools: key names, rate statistics, echo formatting, status table."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from schemas import NavStatus, Pose
from services.tools.common import (KeyArgumentError, RateStats, finite_float, full_key, positive_int,
                                   relative_name)
from services.tools.echo import format_line, shorten_arrays
from services.tools.goal import StatusWatch
from services.tools.status import KeyMonitor, format_table


@pytest.mark.parametrize("key, expected", [
    ("pose", "robot/pose"), ("nav/status", "robot/nav/status"), ("robot/pose", "robot/pose"),
    ("/lab/r2/pose", "lab/r2/pose"), ("**", "robot/**"), ("*/status", "robot/*/status"),
])
def test_full_key(key, expected):
    assert full_key("robot", key) == expected


@pytest.mark.parametrize("key", ["", "/", "a//b", "pose/", "a b", "what?"])
def test_bad_keys_are_rejected(key):
    with pytest.raises(KeyArgumentError):
        full_key("robot", key)


def test_relative_name():
    assert relative_name("robot", "robot/sim/truth") == "sim/truth"
    assert relative_name("robot", "lab/x") == "lab/x"


def test_argument_types():
    assert finite_float("1.5") == 1.5
    for bad in ("nan", "inf", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            finite_float(bad)
    with pytest.raises(argparse.ArgumentTypeError):
        positive_int("0")


def test_rate_stats_of_a_jittered_7hz_stream():
    rng = np.random.default_rng(3)
    periods = 1 / 7.0 + rng.normal(0, 0.002, 200)
    stats = RateStats.from_times(np.cumsum(periods))
    assert stats.count == 200
    assert abs(stats.rate_hz - 1 / periods[1:].mean()) < 1e-9
    assert stats.min_s == pytest.approx(periods[1:].min()) and stats.max_s == pytest.approx(periods[1:].max())
    assert stats.std_s == pytest.approx(periods[1:].std())
    text = stats.ros_text()
    assert text.startswith(f"average rate: {stats.rate_hz:.3f}") and "std dev:" in text and "window: 200" in text


def test_rate_stats_need_two_arrivals():
    assert RateStats.from_times([]).rate_hz == 0 and RateStats.from_times([1.0]).count == 1


def test_echo_line_and_no_arrays():
    line = format_line("robot/pose", Pose(1.0, 2, 3.0, 4.0, 0.5).encode(), show_key=True)
    assert json.loads(line) == {"key": "robot/pose", "type": "Pose",
                                "value": {"stamp": 1.0, "seq": 2, "x": 3.0, "y": 4.0, "theta": 0.5, "score": 1.0,
                                          "update_ms": 0.0, "status": "matched"}}
    assert shorten_arrays({"a": list(range(20)), "b": [1, 2]}) == {"a": "<20 items>", "b": [1, 2]}
    assert json.loads(format_line("robot/x", b"\x00\x01")) == {"len": 2, "hex": "0001"}


def test_status_summary_and_table():
    monitor = KeyMonitor()
    for i in range(11):
        monitor.on_sample("robot/pose", Pose(1.0, i, 0, 0, 0).encode(), t_s=100.0 + 0.1 * i)
    monitor.add_latched("robot/nav/status", NavStatus(1000.0, "idle").encode())
    summary = monitor.summary(window_s=2.0, end_s=101.5, wall_now_s=1010.0)
    assert summary["robot/pose"]["msgs"] == 11 and summary["robot/pose"]["rate_hz"] == pytest.approx(10.0)
    assert summary["robot/pose"]["age_s"] == pytest.approx(0.5) and summary["robot/pose"]["type"] == "Pose"
    assert summary["robot/nav/status"] == {"msgs": 0, "rate_hz": 0.0, "kB_s": 0.0, "age_s": 10.0,
                                           "type": "NavStatus", "latched": True}
    table = format_table("robot", {"sim", "router"}, summary, 2.0)
    assert "services (2 alive): router, sim" in table and "latched" in table and "pose" in table


def test_goal_watch_matches_status_of_this_goal_only():
    watch = StatusWatch(2.0, 1.5)
    watch.on_status(NavStatus(1.0, "navigating", {"x": 9.0, "y": 9.0}))
    assert watch.latest is None
    watch.on_status(NavStatus(1.0, "navigating", {"x": 2.1, "y": 1.5}))
    assert watch.latest is not None and watch.latest.state == "navigating"


def test_echo_only_queries_latched_keys():
    from services.tools.echo import latched_keys_matching

    assert latched_keys_matching("robot", "robot/map") == ["robot/map"]
    everything = latched_keys_matching("robot", "robot/**")
    assert "robot/map" in everything and "robot/nav/status" in everything
    assert not any(k.endswith(("/config", "/save")) for k in everything)  # never trigger other queryables
    assert latched_keys_matching("robot", "robot/pose") == []


def test_rate_meter_window_keeps_the_latest_arrivals():
    from services.tools.hz import RateMeter

    meter = RateMeter(window=5)
    for i in range(20):
        meter.tick(t_s=i * (0.1 if i < 10 else 0.2))
    stats = meter.stats()
    assert meter.total == 20 and stats.count == 5 and stats.rate_hz == pytest.approx(5.0)


def test_goal_watch_wait_follows_state_changes_and_cancel():
    import threading

    watch = StatusWatch(1.0, 2.0)
    stop = threading.Event()
    assert watch.wait(lambda s: True, 0.05, stop) is None  # nothing yet: times out
    timer = threading.Timer(0.05, watch.on_status, args=(NavStatus(1.0, "reached", {"x": 1.0, "y": 2.0}),))
    timer.start()
    status = watch.wait(lambda s: s.state == "reached", 5.0, stop)
    timer.join()
    assert status is not None and status.state == "reached"
    watch.on_status(NavStatus(2.0, "canceled", None))  # a cancel clears the goal but still answers ours
    assert watch.latest.state == "canceled"
    stop.set()
    assert watch.wait(lambda s: s.state == "navigating", 5.0, stop) is None  # Ctrl-C ends the wait
