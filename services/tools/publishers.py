"""Who publishes each key: warn when a key that should have one producer has several.

Two simulators on one key (a stranger's `lasernav sim` joining by multicast scouting, a
forgotten `a1m8` next to the sim) interleave their scans and SLAM goes wrong silently. Every
lasernav publisher stamps its samples with Zenoh source info (``Bus.publish``), so a
subscriber can count distinct publishing sessions per key over a recent window.

Keys that several parties legitimately put (goals, cancel, initial pose, the pre-safety
``cmd_vel`` that both teleop and the planner drive, the safety lock) are not flagged.
Pure: the clock is passed in (monotonic seconds).
"""

from __future__ import annotations

import threading

from schemas import keys

MULTI_PUBLISHER_KEYS = frozenset({keys.GOAL, keys.GOAL_CANCEL, keys.INITIALPOSE, keys.CMD_VEL, keys.SAFETY_LOCK})


class PublisherTracker:
    """Distinct publishers seen per key within the last ``window_s`` seconds (thread-safe)."""

    def __init__(self, namespace: str, window_s: float = 5.0) -> None:
        self.prefix = namespace + "/"
        self.window_s = window_s
        self._seen: dict[str, dict[str, float]] = {}  # key (relative) -> publisher id -> last seen [s]
        self._lock = threading.Lock()

    def on_sample(self, key: str, source: str | None, now_s: float) -> None:
        if source is None:
            return
        name = key[len(self.prefix):] if key.startswith(self.prefix) else key
        with self._lock:
            self._seen.setdefault(name, {})[source] = now_s

    def publishers(self, now_s: float) -> dict[str, int]:
        """Relative key -> number of distinct publishers seen within the window."""
        with self._lock:
            out = {}
            for name, sources in self._seen.items():
                for source in [s for s, t in sources.items() if now_s - t > self.window_s]:
                    del sources[source]
                if sources:
                    out[name] = len(sources)
            return dict(sorted(out.items()))

    def shared_keys(self, now_s: float) -> dict[str, int]:
        """Keys meant to have one producer that have more than one now (relative key -> count)."""
        return {name: n for name, n in self.publishers(now_s).items() if n > 1 and name not in MULTI_PUBLISHER_KEYS}


def warning_text(shared: dict[str, int]) -> str:
    """One line for the status table and the TUI, '' when nothing is shared."""
    if not shared:
        return ""
    listed = ", ".join(f"{name} ({n} publishers)" for name, n in shared.items())
    return (f"warning: more than one publisher on {listed}; another stack may have joined "
            "(run `lasernav up`, which keeps its stack to itself, or use --namespace)")
