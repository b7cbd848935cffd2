"""A one-line progress bar on stderr (play, slam --replay, imports): redrawn in place on a
terminal, a plain line every ``plain_every_s`` otherwise (logs, CI)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``update(done, total, extra)``; ``close()`` ends the line. ``total`` in any unit (s, scans)."""

    def __init__(self, label: str, *, enabled: bool = True, stream=None, plain_every_s: float = 10.0,
                 width: int = 30) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and self.stream.isatty()
        self.every_s = 0.2 if self.tty else plain_every_s
        self.width = width
        self._last = -1e9
        self._drawn = False

    def line(self, done: float, total: float, extra: str = "") -> str:
        frac = min(max(done / total, 0.0), 1.0) if total > 0 else 1.0
        filled = int(round(frac * self.width))
        return f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {100 * frac:5.1f}% {extra}"

    def update(self, done: float, total: float, extra: str = "", force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.every_s:
            return
        self._last = now
        text = self.line(done, total, extra)
        self.stream.write(("\r" + text + "  ") if self.tty else text + "\n")
        self.stream.flush()
        self._drawn = True

    def close(self, done: float | None = None, total: float | None = None, extra: str = "") -> None:
        if done is not None and total is not None:
            self.update(done, total, extra, force=True)
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
