#!/usr/bin/env python3
"""Set up and run lasernav from a fresh clone: `python3 dev.py run` or `python3 dev.py test`.

Creates ./.venv on first use and installs the pinned dependencies (requirements*.txt) plus
lasernav itself; later calls reuse it and reinstall only when a requirements file changed.

  python3 dev.py run [lasernav up options]   the whole stack on a bundled map, TUI in front
  python3 dev.py test [pytest options]       the test suite
  python3 dev.py setup                       only create/update the environment
  python3 dev.py lasernav ARGS...            any lasernav command inside the environment
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
STAMP = VENV / ".lasernav-stamp"
REQUIREMENTS = {"run": ["requirements.txt"], "test": ["requirements-dev.txt"]}


def _fingerprint(files: list[str]) -> str:
    digest = hashlib.sha256()
    for name in sorted(set(files + ["requirements.txt", "pyproject.toml"])):
        path = ROOT / name
        digest.update(name.encode() + b"\0" + (path.read_bytes() if path.exists() else b""))
    return digest.hexdigest()


def _run(cmd: list[str]) -> None:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    result = subprocess.run(cmd, cwd=ROOT)
    if result.returncode:
        sys.exit(f"dev.py: command failed with exit code {result.returncode}: {' '.join(map(str, cmd))}")


def ensure_env(kind: str) -> None:
    """Create .venv and install what `kind` (run | test) needs, unless it is already current."""
    if sys.version_info < (3, 11):
        sys.exit(f"dev.py: lasernav needs Python 3.11 or newer (this is {sys.version.split()[0]})")
    files = REQUIREMENTS[kind]
    wanted = f"{kind}:{_fingerprint(files)}"
    have = STAMP.read_text().split() if STAMP.exists() else []
    if wanted in have and PY.exists():
        return
    if not PY.exists():
        print(f"dev.py: creating virtual environment in {VENV}", flush=True)
        try:
            venv.create(VENV, with_pip=True)
        except Exception as exc:  # e.g. Debian without python3-venv
            sys.exit(f"dev.py: could not create {VENV} ({exc}); on Debian/Ubuntu: apt install python3-venv")
    for name in files:
        _run([str(PY), "-m", "pip", "install", "--disable-pip-version-check", "-q", "-r", str(ROOT / name)])
    _run([str(PY), "-m", "pip", "install", "--disable-pip-version-check", "-q", "--no-deps", "-e", str(ROOT)])
    kept = [line for line in have if not line.startswith(kind + ":")]
    STAMP.write_text("\n".join(kept + [wanted]) + "\n")


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command == "setup":
        ensure_env("test")
        return 0
    if command == "run":
        ensure_env("run")
        os.execv(str(PY), [str(PY), "-m", "services.cli", "up", *rest])
    if command == "test":
        ensure_env("test")
        os.chdir(ROOT)
        os.execv(str(PY), [str(PY), "-m", "pytest", *rest])
    if command == "lasernav":
        ensure_env("run")
        os.execv(str(PY), [str(PY), "-m", "services.cli", *rest])
    print(f"dev.py: unknown command {command!r}\n{__doc__}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
