"""deploy/ (udev rule, systemd unit), docker-compose.yml and docs/deploy.md agree with each other
and with the real `lasernav a1m8` command line."""

from __future__ import annotations

import configparser
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
RULES = ROOT / "deploy" / "99-rplidar.rules"
UNIT = ROOT / "deploy" / "lasernav-a1m8.service"


def unit_sections() -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # keep ExecStart's case
    parser.read_string(UNIT.read_text())
    return parser


@pytest.fixture(autouse=True)
def _need_files():
    missing = [p.name for p in (RULES, UNIT) if not p.exists()]
    if missing:
        pytest.skip(f"deploy files not written yet: {', '.join(missing)}")


def test_udev_rule_names_the_device_the_compose_file_and_unit_use():
    rule = [l for l in RULES.read_text().splitlines() if l.strip() and not l.lstrip().startswith("#")]
    assert any('SYMLINK+="rplidar"' in l and 'ATTRS{idVendor}=="10c4"' in l for l in rule)
    compose = (ROOT / "docker-compose.yml").read_text()
    assert '"--port", "${LASERNAV_LIDAR_DEVICE:-/dev/rplidar}"' in compose
    assert "--port /dev/rplidar" in unit_sections()["Service"]["ExecStart"]


def test_systemd_unit_runs_a_valid_a1m8_command_line():
    from services.cli import build_parser

    service = unit_sections()["Service"]
    argv = shlex.split(service["ExecStart"])
    assert argv[0].endswith("/.venv/bin/lasernav") and argv[1] == "a1m8"
    parser, _module = build_parser("a1m8")
    args = parser.parse_args(argv[2:])  # argparse exits (SystemExit) on a flag the driver does not know
    assert args.port == "/dev/rplidar" and args.wait_for_port
    env_lines = UNIT.read_text().splitlines()
    env = dict(re.match(r"Environment=(\w+)=(.*)", l).groups() for l in env_lines if l.startswith("Environment="))
    assert env["LASERNAV_MODE"] == "client" and env["LASERNAV_CONNECT"].startswith("tcp/")
    assert service.get("Restart") in ("on-failure", "always")


def test_docs_reference_the_deploy_files_and_their_install_paths():
    docs = (ROOT / "docs" / "deploy.md").read_text()
    for name in ("deploy/99-rplidar.rules", "deploy/lasernav-a1m8.service", "/etc/udev/rules.d/",
                 "/etc/systemd/system/", "requirements-pi.txt", "7447/tcp"):
        assert name in docs, f"docs/deploy.md does not mention {name}"
    working_dir = unit_sections()["Service"]["WorkingDirectory"]
    assert working_dir.endswith("/lasernav") and working_dir in docs  # the docs clone where the unit looks


def test_udev_rule_keeps_modemmanager_off_the_port():
    rule = [l for l in RULES.read_text().splitlines() if 'SYMLINK+="rplidar"' in l]
    assert rule and 'ENV{ID_MM_DEVICE_IGNORE}="1"' in rule[0]


def test_systemd_unit_needs_no_login_user_and_gets_the_serial_group():
    service = unit_sections()["Service"]
    assert "User" not in service, "current Raspberry Pi OS images have no `pi` user"
    assert service.get("DynamicUser") == "yes" and "dialout" in service.get("SupplementaryGroups", "").split()
    exec_start = shlex.split(service["ExecStart"])[0]
    assert exec_start.startswith(service["WorkingDirectory"] + "/")


def test_systemd_analyze_accepts_the_unit(tmp_path):
    import shutil
    import subprocess
    import sys

    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / "lasernav-a1m8.service"  # the ExecStart binary must exist for verify: point at python
    text = re.sub(r"^ExecStart=\S+", f"ExecStart={sys.executable}", UNIT.read_text(), flags=re.M)
    unit.write_text(text)
    out = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    complaints = [l for l in (out.stdout + out.stderr).splitlines() if "lasernav-a1m8.service" in l]
    assert out.returncode == 0 and not complaints, out.stdout + out.stderr
