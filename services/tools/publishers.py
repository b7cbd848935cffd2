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
        self._seen: dict[str, dict[str, list[float]]] = {}  # key (relative) -> publisher id -> [first, last] [s]
        self._lock = threading.Lock()

    def on_sample(self, key: str, source: str | None, now_s: float) -> None:
        if source is None:
            return
        name = key[len(self.prefix):] if key.startswith(self.prefix) else key
        with self._lock:
            span = self._seen.setdefault(name, {}).setdefault(source, [now_s, now_s])
            span[1] = now_s

    def _expire(self, now_s: float) -> dict[str, dict[str, list[float]]]:
        for name, sources in self._seen.items():
            for source in [s for s, (_first, last) in sources.items() if now_s - last > self.window_s]:
                del sources[source]
        return {name: sources for name, sources in self._seen.items() if sources}

    def publishers(self, now_s: float) -> dict[str, int]:
        """Relative key -> number of distinct publishers seen within the window."""
        with self._lock:
            return {name: len(sources) for name, sources in sorted(self._expire(now_s).items())}

    def shared_keys(self, now_s: float) -> dict[str, int]:
        """Keys meant to have one producer that have several publishing at the same time (relative key
        -> how many). A publisher that replaced another (a restarted service: the old one's last
        sample came before the new one's first) is not a second publisher."""
        with self._lock:
            out = {}
            for name, sources in sorted(self._expire(now_s).items()):
                if name in MULTI_PUBLISHER_KEYS or len(sources) < 2:
                    continue
                spans = list(sources.values())
                overlap = max(sum(1 for f, l in spans if f <= last and l >= first) for first, last in spans)
                if overlap > 1:
                    out[name] = overlap
            return out


def warning_text(shared: dict[str, int]) -> str:
    """One line for the status table and the TUI, '' when nothing is shared."""
    if not shared:
        return ""
    listed = ", ".join(f"{name} ({n} publishers)" for name, n in shared.items())
    return (f"warning: more than one publisher on {listed}; another stack may have joined "
            "(run `lasernav up`, which keeps its stack to itself, or use --namespace)")
