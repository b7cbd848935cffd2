"""The safety layer's limits: flags -> options, read-only over the bus unless allowed."""

from __future__ import annotations

import argparse

import pytest

from services.config import ConfigError
from services.safety.service import add_arguments, build_config, options_from_values, parse_timeouts


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_limits_are_read_only_by_default():
    config = build_config(parse())
    with pytest.raises(ConfigError, match="max_vx_mps read-only over the bus"):
        config.apply({"max_vx_mps": 20.0})
    assert config["max_vx_mps"] == 0.5
    assert config.describe()["stop_distance_m"]["read_only"] is True
    # the service's own --config file at start-up may set them (within their ranges)
    assert config.apply({"max_vx_mps": 0.3}, allow_read_only=True)["max_vx_mps"] == 0.3
    with pytest.raises(ConfigError, match="<="):
        config.apply({"max_vx_mps": 20.0}, allow_read_only=True)


def test_allow_limit_changes_makes_them_writable_within_ranges():
    config = build_config(parse("--allow-limit-changes"))
    assert config.apply({"deadband_vx_mps": 0.02})["deadband_vx_mps"] == 0.02
    assert config.describe()["max_vx_mps"]["read_only"] is False
    with pytest.raises(ConfigError):
        config.apply({"max_vx_mps": -1.0})


def test_flags_become_options():
    args = parse("--max-vx-mps", "0.3", "--footprint", "0.3,0.2;-0.3,0.2;-0.3,-0.2;0.3,-0.2",
                 "--timeout", "teleop=0.8", "--priorities", "teleop,explore,planner", "--stop-distance-m", "0.4")
    o = options_from_values(build_config(args).get(), args)
    assert o.smoother.max_vx_mps == 0.3 and o.monitor.stop_distance_m == 0.4
    assert len(o.monitor.polygon) == 4
    assert o.mux.timeout_of("teleop") == 0.8 and o.mux.timeout_of("planner") == 0.5
    assert o.mux.priorities == ("teleop", "explore", "planner")


@pytest.mark.parametrize("bad", ["teleop", "=0.5", "teleop=x", "teleop=0", "teleop=nan", "teleop=100"])
def test_bad_timeouts_say_what_is_wrong(bad):
    with pytest.raises(ValueError, match="SOURCE=SECONDS"):
        parse_timeouts([bad])


def test_bad_footprint_is_refused():
    args = parse("--footprint", "1,2;3")
    with pytest.raises(ValueError, match="footprint"):
        options_from_values(build_config(args).get(), args)


def test_systemd_unit_runs_a_valid_safety_command():
    import configparser
    import shlex
    from pathlib import Path

    from services.cli import build_parser

    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(Path(__file__).resolve().parents[3] / "deploy" / "lasernav-safety.service")
    argv = shlex.split(unit["Service"]["ExecStart"])
    assert argv[0].endswith("/lasernav") and argv[1] == "safety"
    parser, _module = build_parser("safety")
    args = parser.parse_args(argv[2:])
    assert args.connect_wait_s == 0
    assert unit["Service"]["Restart"] == "always"
