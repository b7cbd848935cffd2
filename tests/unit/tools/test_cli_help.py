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


BLOCK_CV2 = r"""
import sys
class NoOpenCV:  # as on a Raspberry Pi installed from requirements-pi.txt: no cv2 importable
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "cv2":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, NoOpenCV())
sys.modules.pop("cv2", None)
from services.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("argv", [["sim", "--map", "generic", "--mode", "client", "--connect", "tcp/127.0.0.1:9",
                                   "--connect-wait-s", "0.1"],
                                  ["a1m8-emulator", "--map", "maps/generic.yaml"]])
def test_without_opencv_sim_and_emulator_say_what_to_install(argv):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    out = subprocess.run([sys.executable, "-c", BLOCK_CV2, *argv], capture_output=True, text=True, timeout=60,
                         cwd=root, stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    lines = [line for line in out.stderr.splitlines() if "cv2" in line]
    assert len(lines) == 1 and "pip install opencv-python-headless==" in lines[0], out.stderr
