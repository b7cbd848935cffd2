"""`lasernav --version`, `bench --help`, and help texts with one default each, shown short."""

from __future__ import annotations

import re

import pytest

from services.cli import COMMANDS, build_parser, main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert re.fullmatch(r"lasernav \d+\.\d+\.\d+\S*\n", capsys.readouterr().out)


def test_bench_help_lists_every_benchmark(capsys):
    from services.cli import BENCHES

    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(re.search(rf"^\s+{name}\s+\S", out, re.M) for name in BENCHES), out
    assert main(["bench", "nope"]) == 2
    assert "unknown benchmark 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in ("tui",)])
def test_help_gives_each_default_once_and_short(command):
    try:
        parser, _module = build_parser(command)
    except SystemExit:
        pytest.skip(f"{command} is not available in this installation")
    text = " ".join(parser.format_help().split())  # argparse wraps lines
    assert not re.search(r"\(default:? [^)]*\) \(default", text), text
    assert not re.search(r"\d\.\d{9,}", text), "a float default printed with its binary noise"
    assert "(default: False)" not in text


def test_hz_window_is_named_in_messages():
    parser, _ = build_parser("hz")
    assert parser.parse_args(["scan", "--window-msgs", "5"]).window == 5
    assert parser.parse_args(["scan", "--window", "7"]).window == 7  # the old name still works
    assert "messages" in parser.format_help()
