"""Process plumbing shared by every service: logging setup and a stop event for SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def setup_logging(level: str = "INFO") -> None:
    """One line per record on stderr; zenoh's own Rust logging stays at its default (off)."""
    logging.basicConfig(level=getattr(logging, str(level).upper(), logging.INFO), format=LOG_FORMAT,
                        datefmt="%H:%M:%S", stream=sys.stderr, force=True)


def stop_event() -> threading.Event:
    """An Event set on SIGINT or SIGTERM (call from the main thread); a second signal exits at once."""
    event = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        if event.is_set():
            raise SystemExit(128 + signum)
        logging.getLogger("lasernav").info("%s received, shutting down", signal.Signals(signum).name)
        event.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return event


class RateLimitedLog:
    """Logs at most one line per ``interval_s`` for a recurring problem, with the running count.

    Occurrences inside the interval are not lost: when the interval ends, one summary line says
    how many more there were and repeats the latest message. ``sink(level, text)``, if given,
    receives every line logged (the Bus publishes them on ``{ns}/log`` for the TUI and `echo`)."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0, sink=None) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self.sink = sink
        self.counts: dict[str, int] = {}
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, tuple[int, str]] = {}  # topic -> (how many, latest message)
        self._timers: dict[str, threading.Timer] = {}
        self._lock = threading.Lock()

    def warning(self, topic: str, message: str) -> int:
        """Count one occurrence of ``topic``; log ``message`` unless logged within the interval."""
        now = time.monotonic()
        with self._lock:
            count = self.counts.get(topic, 0) + 1
            self.counts[topic] = count
            due = now - self._last.get(topic, -1e9) >= self.interval_s
            if due:
                self._last[topic] = now
            else:
                n, _ = self._suppressed.get(topic, (0, ""))
                self._suppressed[topic] = (n + 1, message)
                if topic not in self._timers:
                    timer = threading.Timer(max(0.0, self._last[topic] + self.interval_s - now), self._flush, (topic,))
                    timer.daemon = True
                    self._timers[topic] = timer
                    timer.start()
        if due:
            self._emit(f"{message} ({count} so far)")
        return count

    def _flush(self, topic: str) -> None:
        with self._lock:
            self._timers.pop(topic, None)
            n, message = self._suppressed.pop(topic, (0, ""))
            count = self.counts.get(topic, 0)
            self._last[topic] = time.monotonic()
        if n:
            self._emit(f"{message} ({count} so far; {n} more within {self.interval_s:g} s)")

    def _emit(self, text: str) -> None:
        self.logger.warning("%s", text)
        if self.sink is not None:
            try:
                self.sink("warning", text)
            except Exception:  # the bus may be closing; the log line above is what matters
                pass
