"""Pure pieces of the TUI: key stats, side-panel text, goal/param parsing, CLI options."""

import argparse
import math

import pytest

from schemas import DeviceStatus, NavStatus, Path, Pose, SafetyStatus, Truth, Twist, keys
from tui.app import add_arguments, options_from_args
from tui.bridge import KeyStats, error_text
from tui.screens.goal_input import parse_goal
from tui.screens.params import parse_value, widget_id
from tui.state import UiState
from tui.widgets.side_panel import format_keys, format_state


def test_key_stats_rate_and_age():
    s = KeyStats()
    assert s.age_s(5.0) is None and s.rate_hz(5.0) == 0.0
    for i in range(11):
        s.add(10.0 + i * 0.1)  # 10 Hz
    assert s.rate_hz(11.0) == pytest.approx(10.0)
    assert s.age_s(11.5) == pytest.approx(0.5)
    assert s.rate_hz(20.0) == 0.0  # nothing in the last window: 0 Hz, not the old rate


def test_error_text():
    assert error_text(b'{"error": "config \'x\': must be > 0"}') == "config 'x': must be > 0"
    assert error_text(b"plain") == "plain"


def test_parse_goal():
    g = parse_goal("2.5 1")
    assert (g.x, g.y, g.theta) == (2.5, 1.0, None)
    g = parse_goal(" -1, 2, 90 ")
    assert g.theta == pytest.approx(math.pi / 2)
    for bad in ("", "1", "1 2 3 4", "a b", "nan 1", "1 inf"):
        with pytest.raises(ValueError):
            parse_goal(bad)


def test_parse_value_and_ids():
    assert parse_value(" 0.3 ", "float") == 0.3
    assert parse_value("8", "int") == 8
    assert parse_value("octile", "str") == "octile"
    with pytest.raises(ValueError):
        parse_value("abc", "float")
    with pytest.raises(ValueError):
        parse_value("1.5", "int")
    assert widget_id("planner", "safety_distance_m") == "p-planner-safety_distance_m"
    assert widget_id("a/b", "c.d") == "p-a_b-c_d"


def test_side_panel_text_shows_everything():
    ui = UiState(
        pose=Pose(stamp=1.0, seq=1, x=1.5, y=-2.25, theta=math.pi / 2, score=0.8, update_ms=12.5),
        truth=Truth(stamp=1.0, x=1.6, y=-2.25, theta=math.pi / 2, collisions=3),
        nav=NavStatus(stamp=1.0, state="navigating", goal={"x": 4.0, "y": 5.0}, remaining_m=3.2, replans=2,
                      message="[not markup]"),
        device=DeviceStatus(stamp=1.0, state="connected", port="/dev/ttyUSB0", model="A1M8", health=0, scans=10),
        path=Path(stamp=1.0, points=[[0, 0], [1, 1]], length_m=1.41, cells=3, plan_ms=2.0, heuristic="octile"),
        cmd=Twist(stamp=1.0, vx=0.2, source="planner"),
        safety=SafetyStatus(stamp=1.0, state="stopped", nearest_m=0.234, source="planner",
                            message="obstacle 0.23 m from the footprint in the stop zone"),
        alive={"sim", "planner"}, gone={"slam"}, measure_m=2.345, m_per_px=0.05,
    )
    text = format_state(ui, {}, 0.0).plain
    for needle in ("1.50", "-2.25", "90°", "score 0.80", "12.5 ms", "collisions 3", "err 0.10 m",
                   "navigating", "3.20 m left", "replans 2", "goal (4.00, 5.00)", "[not markup]",
                   "/dev/ttyUSB0", "path 1.41 m", "pla vx+0.20",
                   "SAFE stopped planner 0.23m", "obstacle 0.23 m from the", "●sim", "✗slam", "distance 2.35 m", "5.0cm/px"):
        assert needle in text, needle
    for line in text.splitlines():
        assert len(line) <= 29 or line.startswith("ALIVE") or line.startswith(" [") or line.startswith("!"), line


def test_key_table_rates_and_ages():
    stats = {k: KeyStats() for k in (keys.SCAN, keys.MAP)}
    for i in range(8):
        stats[keys.SCAN].add(i / 7.0)
    table = format_keys(stats, 1.5)
    from rich.console import Console

    console = Console(width=40, record=True)
    console.print(table)
    out = console.export_text()
    assert "scan" in out and "7.0" in out and "0.5s" in out
    assert "map" in out and "—" in out


def _args(*argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_options_from_args():
    o = options_from_args(_args("--kinematics", "diff", "--linear-mps", "0.5", "--hold-s", "0.2"))
    assert o.teleop.kinematics == "diff" and not o.kinematics_auto
    assert o.teleop.linear_mps == 0.5 and o.teleop.hold_s == 0.2
    assert options_from_args(_args()).kinematics_auto
    args = _args()
    args.config_overrides = {"bogus": 1}
    with pytest.raises(ValueError, match="bogus"):
        options_from_args(args)
    for bad in (("--linear-mps", "0"), ("--max-fps", "nan"), ("--hold-s", "2"), ("--true-map", "/nope.yaml")):
        with pytest.raises(ValueError):
            options_from_args(_args(*bad))


def test_cli_bad_flag_and_no_terminal_exit_2(capsys):
    """The real `lasernav tui` parser and run(): one clear stderr line, exit 2, no bus opened."""
    from services.cli import build_parser
    from tui.app import run

    parser, module = build_parser("tui")
    assert module.run is run
    assert run(parser.parse_args(["--linear-mps", "-1"])) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--linear-mps" in err
    assert run(parser.parse_args(["--mode", "client", "--connect", "tcp/127.0.0.1:9"])) == 2  # stdin: no TTY
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "terminal" in err
