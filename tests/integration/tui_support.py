"""Helpers for the TUI pilot tests: run an async scenario against a real router."""

from __future__ import annotations

import asyncio
import importlib.util
import time
from typing import Any, Callable

import pytest


def have_service(name: str) -> bool:
    """True when ``services.NAME.service`` exists in this checkout."""
    try:
        return importlib.util.find_spec(f"services.{name}.service") is not None
    except (ImportError, ValueError):
        return False


def need_service(name: str) -> None:
    if not have_service(name):
        pytest.skip(f"services.{name}.service is not in this checkout yet")


async def until(pilot, predicate: Callable[[], Any], timeout_s: float = 10.0, what: str = "condition") -> Any:
    """Like tests.helpers.wait_for, but yields to the app's event loop while waiting."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")
        await pilot.pause(0.03)


def run(coro) -> Any:
    return asyncio.run(coro)


async def hold_key(app, key: str, duration_s: float, repeat_hz: float = 30.0) -> int:
    """Emulate a held key: one press then terminal auto-repeats at ``repeat_hz``.

    Pilot.press waits for the whole process to go idle after every key (up to ~2 s on a
    busy machine), which would turn a held key into slow taps; this posts the key events
    the terminal driver would post, at the terminal's pace. Returns the number of events.
    """
    from textual import events

    n = max(1, int(duration_s * repeat_hz))
    for _ in range(n):
        app.post_message(events.Key(key, None))
        await asyncio.sleep(1.0 / repeat_hz)
    return n
