"""Optional numba compilation for the few hot loops that numpy cannot vectorise (A*, LM).

Cores call :func:`compile_kernel` lazily; without numba they keep their pure-Python/numpy
path (e.g. on a Raspberry Pi, where the driver never needs either).
"""

from __future__ import annotations

from typing import Callable

_error: str | None = None


def numba_error() -> str | None:
    """Why numba is unavailable (None while it is, or before the first attempt)."""
    return _error


def compile_kernel(fn: Callable, **options) -> Callable | None:
    """``numba.njit(cache=True, nogil=True, **options)(fn)``, or None when numba is not importable.

    options: extra njit options, e.g. ``error_model="numpy"`` (no ZeroDivisionError checks on
    integer division: faster index arithmetic in search loops).

    The machine code is cached next to the module (or in numba's user cache dir); where no
    cache location is writable it is compiled once per process instead.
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
        return numba.njit(cache=False, nogil=True, **options)(fn)


_warmers: dict[str, "threading.Thread"] = {}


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

    t = threading.Thread(target=run, name=f"warm-{name}", daemon=True)
    _warmers[name] = t
    t.start()


def wait_warm(timeout_s: float = 600.0) -> None:
    """Wait for the background warm-ups started so far (benchmarks: time the steady state)."""
    for t in list(_warmers.values()):
        t.join(timeout_s)
