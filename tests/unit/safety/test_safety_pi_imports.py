"""`lasernav safety` runs on the Raspberry Pi next to the driver: only numpy, msgpack and zenoh
(plus the standard library and lasernav itself), never OpenCV or Textual."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
ALLOWED = {"numpy", "msgpack", "zenoh", "services", "schemas",
           "cython_runtime"}  # the last: a module Cython-built extensions (msgpack's) register, not a package

# blocks the heavy packages outright, and reports every top-level module loaded at exit
WRAPPER = """
import atexit, importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('cv2', 'textual', 'matplotlib', 'numba', 'scipy', 'rich'):
            raise ImportError(f'{name} is not installed on the Pi')
        return None
sys.meta_path.insert(0, _Block())
def _report():
    tops = {m.split('.')[0] for m in list(sys.modules)}
    extra = sorted(t for t in tops if t not in sys.stdlib_module_names and not t.startswith('_'))
    sys.stderr.write('MODULES ' + ','.join(extra) + '\\n')
atexit.register(_report)
from services.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _modules(stderr: str) -> set[str]:
    line = next(l for l in stderr.splitlines() if l.startswith("MODULES "))
    return set(filter(None, line[len("MODULES "):].split(",")))


def test_safety_help_imports_only_the_pi_set(tmp_path):
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", WRAPPER, "safety", "--help"], capture_output=True, text=True,
                         timeout=60, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert _modules(out.stderr) <= ALLOWED, _modules(out.stderr)


def test_running_safety_service_imports_only_numpy_msgpack_zenoh(tmp_path):
    """The whole service (bus open, subscribers, the output loop, a clean SIGTERM exit)."""
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    log = tmp_path / "safety.log"
    with open(log, "w") as handle:
        proc = subprocess.Popen([sys.executable, "-c", WRAPPER, "safety", "--mode", "peer", "--listen",
                                 "tcp/127.0.0.1:0", "--no-multicast-scouting"], stdout=subprocess.DEVNULL,
                                stderr=handle, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60.0
        while "safety up" not in log.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "safety up" in log.read_text(), log.read_text()[-2000:]
        time.sleep(0.5)  # let the loop publish its first status (stale: no scan)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    text = log.read_text()
    assert "is not installed on the Pi" not in text and "Traceback" not in text, text[-2000:]
    mods = _modules(text)
    assert {"numpy", "msgpack", "zenoh"} <= mods
    assert mods <= ALLOWED, mods
