"""Shared pieces of the bus tools (status, echo, hz, goal, cancel): key names, the tool's bus,
argument types and the rate statistics ``lasernav hz`` and ``lasernav status`` print.

Key names follow ROS habits: ``pose`` means ``{ns}/pose``; a leading ``/`` makes a key absolute
(``/lab/robot2/pose``); a key that already starts with ``{ns}/`` is taken as it is.
"""

from __future__ import annotations

import argparse
import math
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.bus import Bus

# Tools declare their liveliness token one level deeper ({ns}/alive/cli/NAME-PID), so
# `lasernav status` and Bus.alive_services() (which list {ns}/alive/*) never show them.
TOOL_TOKEN_PREFIX = "cli"


class KeyArgumentError(ValueError):
    """A key given on the command line is not a usable Zenoh key expression."""


def full_key(namespace: str, key: str) -> str:
    """Command-line key -> absolute Zenoh key expression (see the module doc)."""
    key = key.strip()
    if not key or key == "/":
        raise KeyArgumentError("key is empty: give a key such as 'pose', 'scan' or '/robot/pose'")
    if key.startswith("/"):
        out = key[1:]
    elif key == namespace or key.startswith(namespace + "/"):
        out = key
    else:
        out = f"{namespace}/{key}"
    if out.endswith("/") or "//" in out or any(c in out for c in " \t\n#?"):
        raise KeyArgumentError(f"key '{key}' is not a valid Zenoh key expression "
                               "(chunks separated by single '/', wildcards '*' and '**' allowed)")
    return out


def relative_name(namespace: str, key: str) -> str:
    """``robot/nav/status`` -> ``nav/status`` under ``robot``; other keys unchanged."""
    prefix = namespace + "/"
    return key[len(prefix):] if key.startswith(prefix) else key


def open_tool_bus(args: argparse.Namespace, tool: str, stop: threading.Event | None = None) -> Bus:
    """The tool's Bus; its liveliness token is hidden from service listings (see TOOL_TOKEN_PREFIX)."""
    return Bus.open(args, f"{TOOL_TOKEN_PREFIX}/{tool}-{os.getpid()}", stop)


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"'{text}' must be finite")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"'{text}' must be > 0")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"'{text}' must be >= 1")
    return value


@dataclass(frozen=True)
class RateStats:
    """Statistics over the arrival times of a key's messages (as ``ros2 topic hz`` prints them).

    count: messages in the window; rate_hz: 1 / mean period [Hz]; min_s, max_s, std_s: period
    extremes and standard deviation [s]. Periods need >= 2 messages, else rate_hz is 0.
    """

    count: int
    rate_hz: float
    min_s: float
    max_s: float
    std_s: float

    @classmethod
    def from_times(cls, times_s: Any) -> "RateStats":
        t = np.asarray(times_s, dtype=np.float64)
        if t.size < 2:
            return cls(int(t.size), 0.0, 0.0, 0.0, 0.0)
        periods = np.diff(t)
        mean = float(periods.mean())
        rate = 1.0 / mean if mean > 0 else math.inf
        return cls(int(t.size), rate, float(periods.min()), float(periods.max()), float(periods.std()))

    def ros_text(self) -> str:
        """The two lines ``ros2 topic hz`` prints."""
        return (f"average rate: {self.rate_hz:.3f}\n"
                f"\tmin: {self.min_s:.3f}s max: {self.max_s:.3f}s std dev: {self.std_s:.5f}s window: {self.count}")

    def as_dict(self) -> dict[str, Any]:
        return {"count": self.count, "rate_hz": round(self.rate_hz, 4), "min_s": round(self.min_s, 6),
                "max_s": round(self.max_s, 6), "std_s": round(self.std_s, 6)}
