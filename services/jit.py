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
