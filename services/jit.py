"""Optional numba compilation for the few hot loops that numpy cannot vectorise (A*, LM).

Cores call :func:`compile_kernel` lazily; without numba they keep their pure-Python/numpy
path (e.g. on a Raspberry Pi, where the driver never needs either).
"""

from __future__ import annotations

from typing import Callable, TypeVar

T = TypeVar("T")

_error: str | None = None


def numba_error() -> str | None:
    """Why numba is unavailable (None while it is, or before the first attempt)."""
    return _error


def lazy(build: Callable[[], T]) -> Callable[[], T]:
    """A getter that runs ``build()`` at its first call and then returns that same result: a
    module's kernels are compiled only when first needed, so importing the module stays cheap.

    ``build`` compiles with :func:`compile_kernel` and returns what the module uses: one kernel
    (:func:`lazy_kernel`), or a group compiled together, where a kernel calls another through a
    module global that ``build`` binds to the compiled version before compiling the caller
    (numba resolves globals at compile time); None (or the plain functions) without numba."""
    built: list = []

    def get() -> T:
        if not built:
            built.append(build())
        return built[0]

    return get


def lazy_kernel(fn: Callable, **options) -> Callable[[], Callable | None]:
    """A getter that compiles ``fn`` (:func:`compile_kernel`) at its first call and then returns
    the same compiled function, or None when numba is not importable."""
    return lazy(lambda: compile_kernel(fn, **options))


def bind_compiled(namespace: dict, kernels: dict[str, Callable], **options) -> bool:
    """Compile each of ``kernels`` (name -> function, :func:`compile_kernel` with ``options``) and
    bind it as ``namespace[name]`` (a module's ``globals()``), so kernels calling one another
    through those module globals run the compiled versions. False (nothing bound) without numba."""
    compiled = {}
    for name, fn in kernels.items():
        kernel = compile_kernel(fn, **options)
        if kernel is None:
            return False
        compiled[name] = kernel
    namespace.update(compiled)
    return True


def compile_kernel(fn: Callable, **options) -> Callable | None:
    """``numba.njit(cache=True, nogil=True, **options)(fn)``, or None when numba is not importable.

    options: extra njit options, e.g. ``error_model="numpy"`` (no ZeroDivisionError checks on
    integer division: faster index arithmetic in search loops).

    The machine code is cached (loaded in ~0.1-0.4 s instead of compiled with LLVM in ~1-3 s)
    in ``NUMBA_CACHE_DIR`` when set (the Docker image sets it and fills it at build time), else
    next to the module, else in numba's user cache dir (~/.cache/numba); where none of these is
    writable (a read-only install run by a user without a home, e.g. systemd DynamicUser), in a
    private directory under the temporary directory; failing that it is compiled once per
    process.
    """
    global _error
    try:
        import numba  # noqa: PLC0415 - optional, heavy import kept lazy
    except ImportError as exc:  # pragma: no cover - depends on the install
        _error = f"numba not importable ({exc})"
        return None
    try:
        return numba.njit(cache=True, nogil=True, **options)(fn)
    except RuntimeError:  # no writable cache location
        pass
    fallback = _fallback_cache_dir()
    if fallback is not None and not numba.config.CACHE_DIR:
        numba.config.CACHE_DIR = fallback
        try:
            return numba.njit(cache=True, nogil=True, **options)(fn)
        except RuntimeError:
            numba.config.CACHE_DIR = ""
    return numba.njit(cache=False, nogil=True, **options)(fn)


def _fallback_cache_dir() -> str | None:
    """``<tmp>/lasernav-numba-<uid>`` (created 0700, ours and not a symlink), or None."""
    import os  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = os.path.join(tempfile.gettempdir(), f"lasernav-numba-{uid}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
    except OSError:
        return None
    import stat  # noqa: PLC0415

    if not stat.S_ISDIR(st.st_mode) or (hasattr(os, "getuid") and st.st_uid != uid) or not os.access(path, os.W_OK):
        return None
    return path


_warmers: dict[str, "threading.Thread | None"] = {}

warm_inline = False
"""Run warm-ups in the calling thread instead (``lasernav bench`` sets it): a benchmark's results
must not depend on when a background compile finished. Not every kernel is bit-identical to its
numpy path (the wall-normal sums of the match covariance differ in the last bits), and with loop
closure on such bits move closures: fhw's ATE varied 0.092-0.106 m run to run before."""


def warm_in_background(name: str, fn: Callable[[], None]) -> None:
    """Run ``fn`` (a module's kernel warm-up) once per process in a daemon thread. For kernels
    whose results are bit-identical to their numpy path: callers use numpy until the warm-up
    has marked them ready, so a cold numba cache (seconds of compiling) never delays a start."""
    import logging  # noqa: PLC0415
    import threading  # noqa: PLC0415

    if name in _warmers:
        return

    def run() -> None:
        try:
            fn()
        except Exception as exc:  # a compile failure leaves the numpy path in use
            logging.getLogger("lasernav.jit").warning("kernel warm-up %s failed: %s", name, exc)

    if warm_inline:
        _warmers[name] = None
        run()
        return
    t = threading.Thread(target=run, name=f"warm-{name}", daemon=True)
    _warmers[name] = t
    t.start()


def wait_warm(timeout_s: float = 600.0) -> None:
    """Wait for the background warm-ups started so far (benchmarks: time the steady state)."""
    for t in list(_warmers.values()):
        if t is not None:
            t.join(timeout_s)


def warm_all() -> list[str]:
    """Compile / load every numba kernel of the services into the cache (``python -m
    services.jit``: the Docker build runs it so that containers load instead of compile).
    Returns the failures, one line each (an empty list when all went well)."""
    import importlib  # noqa: PLC0415

    failures = []
    for module, name in (("services.slam.refine", "warm_up"), ("services.slam.slam", "warm_up_front_end"),
                         ("services.slam.branch_bound", "warm_up"), ("services.planner.astar", "warm_up"),
                         ("services.planner.search", "warm_up"), ("services.planner.smooth", "warm_up"),
                         ("services.explore.costmap", "warm_up")):
        try:
            getattr(importlib.import_module(module), name)()
        except Exception as exc:  # noqa: BLE001 - report every kernel, not only the first failure
            failures.append(f"{module}: {type(exc).__name__}: {exc}")
    return failures


if __name__ == "__main__":
    import sys

    if numba_error() is None:
        try:
            import numba  # noqa: F401
        except ImportError as exc:
            print(f"services.jit: numba not importable ({exc}); nothing to warm", file=sys.stderr)
            sys.exit(0)
    problems = warm_all()
    for line in problems:
        print(f"services.jit: {line}", file=sys.stderr)
    if not problems:
        import numba

        print(f"services.jit: kernels compiled / loaded, cache {numba.config.CACHE_DIR or 'next to the modules or ~/.cache/numba'}")
    sys.exit(1 if problems else 0)
