"""Declared parameter ranges: every numeric option of every service has a range and a unit,
validated the same way for flags, config files, environment and bus patches; safety limits
are read-only over the bus unless --allow-limit-changes."""

from __future__ import annotations

import argparse
import dataclasses
import json

import pytest

from services import cli
from services.config import ConfigError, Param, ServiceConfig, check_options

SERVICES = ("sim", "slam", "planner", "a1m8", "tui")
NO_RANGE = {"seed"}  # numeric options whose range is all valid values of their type (still bounded, no unit)


def _bus_dests():
    from services.bus import add_bus_arguments

    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return {a.dest for a in parser._actions}


def _parser(command):
    parser, module = cli.build_parser(command)
    return parser, module.OPTIONS


@pytest.mark.parametrize("command", SERVICES)
def test_every_numeric_option_declares_range_and_unit(command):
    parser, options = _parser(command)
    missing = []
    for action in parser._actions:
        if action.dest in _bus_dests() or not action.option_strings:
            continue
        numeric = action.type in (int, float) and not action.choices
        if not numeric and not action.choices:
            continue
        spec = options.get(action.dest)
        if spec is None:
            missing.append(f"{action.dest}: no spec")
            continue
        if numeric and (spec.min is None or spec.max is None):
            missing.append(f"{action.dest}: no min/max")
        if numeric and spec.type is float and not spec.unit:
            missing.append(f"{action.dest}: no unit")
        if action.default is not None:
            assert spec.validate(action.dest, action.default) == pytest.approx(action.default), action.dest
            assert spec.default == pytest.approx(action.default), f"{action.dest}: spec default differs from flag"
    assert not missing, f"lasernav {command}: declare these in its params.py OPTIONS: {missing}"


def test_every_slam_options_field_declares_range_and_unit():
    from services.slam.options import SlamOptions
    from services.slam.params import FIELDS

    d = SlamOptions()
    missing = [f.name for f in dataclasses.fields(SlamOptions) if f.name not in FIELDS]
    assert not missing, f"declare these SlamOptions fields in services/slam/params.py FIELDS: {missing}"
    for name, spec in FIELDS.items():
        assert spec.validate(name, getattr(d, name)) == pytest.approx(getattr(d, name)), name
        if spec.type in (int, float):
            assert spec.min is not None and spec.max is not None, name


@pytest.mark.parametrize("command,flag,bad", [("sim", "--max-vx-mps", "30"), ("sim", "--deadman-s", "60"),
                                              ("sim", "--speed", "1e6"), ("slam", "--search-linear-m", "100"),
                                              ("slam", "--range-max-m", "1e308"), ("slam", "--range-max-m", "inf"),
                                              ("planner", "--robot-radius-m", "0"),
                                              ("planner", "--stop-distance-m", "-0.1"), ("a1m8", "--range-max", "1e9")])
def test_out_of_range_flag_env_and_config_file_exit_2_with_one_line(command, flag, bad, tmp_path, monkeypatch,
                                                                      capsys):
    dest = flag[2:].replace("-", "_")
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({dest: float(bad)}))
    for argv, env in (([command, flag, bad], None), ([command], bad), ([command, "--config", str(cfg)], None)):
        if env is None:
            monkeypatch.delenv(f"LASERNAV_{dest.upper()}", raising=False)
        else:
            monkeypatch.setenv(f"LASERNAV_{dest.upper()}", env)
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "ERROR" in err[0] and flag in err[0] and "must be" in err[0], err


def test_help_shows_ranges_and_units(capsys):
    parser, _ = _parser("sim")
    text = parser.format_help()
    assert "range 0 .. 2 m/s, read-only over the bus" in " ".join(text.split())


def test_bus_patch_of_a_safety_limit_needs_allow_limit_changes():
    spec = {"max_vx_mps": Param(0.5, float, min=0.0, max=2.0, unit="m/s", read_only=True),
            "noise": Param(0.1, float, min=0.0, max=1.0, unit="m")}
    config = ServiceConfig(dict(spec))
    assert config.apply({"noise": 0.2})["noise"] == 0.2
    with pytest.raises(ConfigError, match="max_vx_mps read-only over the bus .a safety limit.*--allow-limit-changes"):
        config.apply({"max_vx_mps": 1.0, "noise": 0.3})
    with pytest.raises(ConfigError, match="read-only"):  # refused before its range is even looked at
        config.apply({"max_vx_mps": 20.0})
    assert config.get() == {"max_vx_mps": 0.5, "noise": 0.2}  # all or nothing
    assert config.apply({"max_vx_mps": 0.5})["max_vx_mps"] == 0.5  # unchanged value: fine
    assert config.apply({"max_vx_mps": 1.0}, allow_read_only=True)["max_vx_mps"] == 1.0  # start-up config file
    with pytest.raises(ConfigError, match="<="):
        config.apply({"max_vx_mps": 20.0}, allow_read_only=True)
    assert config.describe()["max_vx_mps"]["read_only"] is True
    assert config.describe()["max_vx_mps"]["unit"] == "m/s"
    allowed = ServiceConfig(dict(spec), allow_limit_changes=True)
    assert allowed.apply({"max_vx_mps": 2.0})["max_vx_mps"] == 2.0
    assert allowed.describe()["max_vx_mps"]["read_only"] is False
    with pytest.raises(ConfigError, match="out of range"):
        allowed.apply({"max_vx_mps": 20.0})


@pytest.mark.parametrize("module_name,limits", [
    ("services.sim.params", {"max_vx_mps", "max_vy_mps", "max_wz_radps", "deadman_s", "robot_radius_m"}),
    ("services.planner.params", {"max_speed_mps", "max_wz_radps", "robot_radius_m", "stop_distance_m", "pose_timeout_s"})])
def test_safety_limits_are_read_only(module_name, limits):
    import importlib

    options = importlib.import_module(module_name).OPTIONS
    assert {name for name, p in options.items() if p.read_only} == limits


def test_check_options_same_rule_as_bus():
    spec = {"speed": Param(1.0, float, min=0.01, max=50.0, unit="x")}
    args = argparse.Namespace(speed=60.0)
    with pytest.raises(ConfigError, match=r"--speed .*LASERNAV_SPEED.*60 is out of range, must be 0.01 <= speed <= 50 x"):
        check_options(spec, args)
    with pytest.raises(ConfigError, match="60 is out of range, must be 0.01 <= speed <= 50 x"):
        ServiceConfig(dict(spec)).apply({"speed": 60.0})
