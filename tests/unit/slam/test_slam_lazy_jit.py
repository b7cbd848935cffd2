"""numba kernels: loaded lazily (not by ``Slam()``), and cached on disk even where the install
is read-only and there is no home: a private directory under the temporary directory
(services/jit.py)."""

from __future__ import annotations

import os
import pathlib
import stat
import subprocess
import sys
import tempfile

import pytest

from services import jit


def test_fallback_cache_dir_is_private(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    path = jit._fallback_cache_dir()
    assert path == str(tmp_path / f"lasernav-numba-{os.getuid()}")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o700
    os.rmdir(path)
    os.symlink(tmp_path, path)          # someone else's link in a shared /tmp: not used
    assert jit._fallback_cache_dir() is None


@pytest.mark.skipif(os.getuid() != 0 or not os.path.exists("/usr/bin/setpriv"), reason="needs root to run as nobody")
def test_read_only_install_without_home_caches_in_tmp():
    pytest.importorskip("numba")
    with tempfile.TemporaryDirectory() as d:     # pytest's tmp_path is private to root
        os.chmod(d, 0o755)
        _run_as_nobody(pathlib.Path(d))


def _run_as_nobody(tmp_path: pathlib.Path) -> None:
    src = tmp_path / "ro"
    (src / "pkg").mkdir(parents=True)
    (src / "pkg" / "__init__.py").write_text("")
    (src / "pkg" / "k.py").write_text("def add(a, b):\n    return a + b\n")
    os.chmod(src / "pkg", 0o555)
    cache_root = tmp_path / "tmp"
    cache_root.mkdir(mode=0o777)
    os.chmod(cache_root, 0o1777)
    root = os.path.dirname(os.path.dirname(os.path.abspath(jit.__file__)))
    code = ("import numba, services.jit as j, pkg.k as k; f = j.compile_kernel(k.add); assert f(1, 2) == 3; "
            "print(numba.config.CACHE_DIR)")
    env = {"PATH": os.environ.get("PATH", ""), "HOME": "/nonexistent", "TMPDIR": str(cache_root),
           "PYTHONPATH": f"{src}{os.pathsep}{root}", "PYTHONDONTWRITEBYTECODE": "1"}
    for _ in range(2):
        out = subprocess.run(["/usr/bin/setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
                              sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == str(cache_root / "lasernav-numba-65534")
    files = [f for _, _, fs in os.walk(cache_root) for f in fs]
    assert any(f.endswith(".nbi") for f in files) and any(f.endswith(".nbc") for f in files)


def test_slam_construction_imports_neither_numba_nor_gtsam():
    """``Slam()`` stays light (RSS right after construction): numba is imported by warm_up() or
    the first matched scan, gtsam at the first optimisation."""
    pytest.importorskip("numba")
    root = os.path.dirname(os.path.dirname(os.path.abspath(jit.__file__)))
    code = ("import sys; from services.slam.slam import Slam; s = Slam(); "
            "assert 'numba' not in sys.modules and 'gtsam' not in sys.modules, 'heavy import at construction'; "
            "s.warm_up(); assert 'numba' in sys.modules; assert 'gtsam' not in sys.modules; s.close()")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": root})
    assert out.returncode == 0, out.stderr


def test_benchmarks_warm_kernels_inline(monkeypatch):
    """With ``jit.warm_inline`` (set by ``lasernav bench``) a warm-up runs to its end in the calling
    thread, so a benchmark never switches kernels part-way through a run."""
    import threading

    monkeypatch.setattr(jit, "_warmers", {})
    seen = []
    monkeypatch.setattr(jit, "warm_inline", True)
    jit.warm_in_background("inline-case", lambda: seen.append(threading.current_thread()))
    assert seen == [threading.current_thread()]
    jit.wait_warm(1.0)                                   # nothing to join
    monkeypatch.setattr(jit, "warm_inline", False)
    done = threading.Event()
    jit.warm_in_background("thread-case", lambda: (seen.append(threading.current_thread()), done.set()))
    assert done.wait(10.0)
    jit.wait_warm(10.0)
    assert seen[1] is not threading.current_thread()



def test_bench_command_sets_inline_warm_up(monkeypatch):
    """``lasernav bench NAME`` runs the benchmark with inline warm-ups."""
    import types

    from services import cli

    seen = []
    probe = types.SimpleNamespace(add_arguments=lambda parser: None,
                                  run=lambda args: seen.append(jit.warm_inline) or 0)
    monkeypatch.setattr(jit, "warm_inline", False)
    monkeypatch.setitem(cli.BENCHES, "probe", "probe.module")
    monkeypatch.setattr(cli, "_load", lambda module_name, command: probe)
    assert cli.main(["bench", "probe"]) == 0
    assert seen == [True]
