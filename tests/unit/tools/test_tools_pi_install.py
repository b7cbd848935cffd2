"""The Raspberry Pi (A1M8 driver only) install set must not pull OpenCV or Textual.

Resolved two ways: offline from the installed distributions' metadata (transitive closure
of requirements-pi.txt and of pyproject's base dependencies), and with pip's own resolver
for the Pi's platform (aarch64, CPython 3.11; metadata only, nothing is installed).
"""

from __future__ import annotations

import importlib.metadata as md
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[3]
FORBIDDEN = re.compile(r"^(opencv|textual)")  # opencv-python, opencv-python-headless, textual, ...


def pi_requirements() -> list[Requirement]:
    lines = (ROOT / "requirements-pi.txt").read_text().splitlines()
    return [Requirement(line.split("#", 1)[0].strip()) for line in lines if line.split("#", 1)[0].strip()]


def base_dependencies() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [Requirement(dep) for dep in project["dependencies"]]


def closure(requirements: list[Requirement]) -> dict[str, str]:
    """Installed name -> version of everything ``requirements`` pull in (no extras)."""
    env = default_environment()
    env["extra"] = ""
    seen: dict[str, str] = {}
    todo = list(requirements)
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        name = canonicalize_name(req.name)
        if name in seen:
            continue
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            pytest.skip(f"{name} is not installed here, cannot resolve offline")
        seen[name] = dist.version
        todo.extend(Requirement(r) for r in (dist.requires or []))
    return seen


def test_pi_requirements_are_pinned_and_light():
    reqs = pi_requirements()
    assert reqs, "requirements-pi.txt is empty"
    for req in reqs:
        assert len(req.specifier) == 1 and next(iter(req.specifier)).operator == "==", f"{req} is not pinned"
        assert not FORBIDDEN.match(canonicalize_name(req.name)), f"{req} on the Pi list"
    # the Pi pins match the main pins, so a Pi and a laptop run the same versions
    main = {canonicalize_name(r.name): str(r.specifier) for r in map(
        Requirement, [l.split("#", 1)[0].strip() for l in (ROOT / "requirements.txt").read_text().splitlines()
                      if l.split("#", 1)[0].strip()])}
    for req in reqs:
        assert main.get(canonicalize_name(req.name)) == str(req.specifier), f"{req} differs from requirements.txt"


def test_base_dependencies_are_covered_by_the_pi_list_and_exclude_heavy_ones():
    pi = {canonicalize_name(r.name): r for r in pi_requirements()}
    for dep in base_dependencies():
        name = canonicalize_name(dep.name)
        assert not FORBIDDEN.match(name), f"pyproject base dependency {dep} belongs in an extra"
        assert name in pi, f"base dependency {dep} missing from requirements-pi.txt"
        assert next(iter(pi[name].specifier)).version in dep.specifier, f"Pi pin {pi[name]} violates {dep}"
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"].get("optional-dependencies", {})
    heavy = {canonicalize_name(Requirement(d).name) for deps in extras.values() for d in deps}
    assert any(n.startswith("opencv") for n in heavy) and "textual" in heavy, "OpenCV/Textual should live in an extra"


def test_offline_closure_excludes_opencv_and_textual():
    resolved = closure(pi_requirements() + base_dependencies())
    assert {"eclipse-zenoh", "msgpack", "numpy", "pyserial"} <= set(resolved)
    bad = sorted(n for n in resolved if FORBIDDEN.match(n))
    assert not bad, f"the Pi install set pulls {bad}"


def test_installed_project_metadata_without_extras_excludes_opencv_and_textual():
    try:
        requires = md.requires("lasernav") or []
    except md.PackageNotFoundError:
        pytest.skip("lasernav is not installed (pip install -e .)")
    env = default_environment()
    env["extra"] = ""
    base = [Requirement(r) for r in requires]
    base = [r for r in base if r.marker is None or r.marker.evaluate(env)]
    bad = sorted(n for n in closure(base) if FORBIDDEN.match(n))
    assert not bad, f"`pip install lasernav` (no extras) pulls {bad}"


def test_pip_resolves_pi_set_for_aarch64_without_opencv_or_textual(tmp_path):
    report = tmp_path / "report.json"
    cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--quiet", "--ignore-installed",
           "--target", str(tmp_path / "target"), "--only-binary=:all:",
           "--platform", "manylinux_2_28_aarch64", "--platform", "manylinux2014_aarch64",
           "--python-version", "3.11", "--implementation", "cp", "--report", str(report),
           "-r", str(ROOT / "requirements-pi.txt"), *[str(d) for d in base_dependencies()]]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=110)
    if proc.returncode != 0:
        offline = re.search(r"NewConnectionError|Max retries|Temporary failure|Network is unreachable|"
                            r"Name or service not known|ConnectTimeout|ReadTimeout", proc.stderr)
        if offline:
            pytest.skip(f"no package index reachable: {offline.group(0)}")
        pytest.fail(f"pip could not resolve the Pi install set:\n{proc.stderr[-2000:]}")
    names = {canonicalize_name(item["metadata"]["name"]) for item in json.loads(report.read_text())["install"]}
    assert {"eclipse-zenoh", "msgpack", "numpy", "pyserial"} <= names
    bad = sorted(n for n in names if FORBIDDEN.match(n))
    assert not bad, f"the Pi install set pulls {bad}"
    assert not (tmp_path / "target").exists(), "--dry-run must not install anything"


BLOCK_HEAVY = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('cv2', 'textual', 'matplotlib'):
            raise ImportError(f'{name} is not installed on the Pi')
        return None
sys.meta_path.insert(0, _Block())
from services.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_driver_and_bus_tools_run_without_opencv_or_textual(tmp_path):
    """What the Pi runs (the driver, the healthcheck and bus tools) never imports OpenCV or Textual."""
    import importlib.util

    if importlib.util.find_spec("services.a1m8.service") is None:
        pytest.skip("services.a1m8.service is not written yet")
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    for argv in (["a1m8", "--help"], ["status", "--help"], ["goal", "--help"]):  # the tools share one import chain
        out = subprocess.run([sys.executable, "-c", BLOCK_HEAVY, *argv], capture_output=True, text=True, timeout=60,
                             env=env, cwd=tmp_path)
        assert out.returncode == 0, f"lasernav {' '.join(argv)} needs a heavy package:\n{out.stderr[-2000:]}"
    out = subprocess.run([sys.executable, "-c", BLOCK_HEAVY, "a1m8", "--port", str(tmp_path / "missing"),
                          "--mode", "client", "--connect", "tcp/127.0.0.1:9", "--connect-wait-s", "0.1"],
                         capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert "is not installed on the Pi" not in out.stderr and "Traceback" not in out.stderr, out.stderr[-2000:]
