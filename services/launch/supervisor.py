"""Restart policy of ``lasernav up``: which crashed child comes back, and after how long.

Like ROS 2 launch's ``respawn=True`` with ``respawn_delay``, plus systemd's
``StartLimitIntervalSec`` / ``StartLimitBurst``: a child that exits unexpectedly is restarted
after a backoff that doubles with every crash inside the window (``backoff_initial_s``,
``2 * backoff_initial_s``, ... capped at ``backoff_max_s``); the crash that makes
``max_restarts + 1`` failures inside ``window_s`` gives up on it (and `up` stops the stack).

Pure: the clock is passed in (``now_s``, monotonic seconds); no processes here.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class RestartOptions:
    """How `up` restarts crashed children."""

    max_restarts: int = 5            # restarts allowed per child inside window_s; 0 = never restart
    window_s: float = 60.0           # crashes older than this no longer count [s]
    backoff_initial_s: float = 0.5   # delay before the first restart [s]
    backoff_max_s: float = 10.0      # cap of the doubling delay [s]

    def __post_init__(self) -> None:
        if self.max_restarts < 0:
            raise ValueError(f"max_restarts {self.max_restarts}: must be >= 0")
        if not (self.window_s > 0 and self.backoff_initial_s >= 0 and self.backoff_max_s >= self.backoff_initial_s):
            raise ValueError("restart window must be > 0 s and 0 <= initial backoff <= max backoff")


@dataclass
class ChildRecord:
    """Crash history of one child."""

    crashes_s: list[float] = field(default_factory=list)  # monotonic times of crashes inside the window
    restarts: int = 0                                      # restarts done since `up` started (all time)


class RestartPolicy:
    """Decides, per crash, the delay before the restart, or None to give up."""

    def __init__(self, options: RestartOptions) -> None:
        self.options = options
        self.records: dict[str, ChildRecord] = {}

    def on_crash(self, name: str, now_s: float) -> float | None:
        """Record a crash of ``name`` at ``now_s``; the delay before restarting it [s], or None."""
        record = self.records.setdefault(name, ChildRecord())
        record.crashes_s = [t for t in record.crashes_s if now_s - t < self.options.window_s] + [now_s]
        n = len(record.crashes_s)
        if n > self.options.max_restarts:
            return None
        return min(self.options.backoff_max_s, self.options.backoff_initial_s * 2.0 ** (n - 1))

    def restarted(self, name: str) -> None:
        self.records.setdefault(name, ChildRecord()).restarts += 1

    def restarts(self) -> dict[str, int]:
        """name -> restarts so far, only children restarted at least once."""
        return {name: r.restarts for name, r in sorted(self.records.items()) if r.restarts}

    def crashes_in_window(self, name: str) -> int:
        record = self.records.get(name)
        return len(record.crashes_s) if record else 0
