"""Twist mux: which command source drives now (after ROS twist_mux: priorities, timeouts, lock).

Pure: no bus, no clock; every call takes ``now_s`` (any monotonic clock, seconds).

- Each source (the last key chunk of ``{ns}/cmd_vel/{source}``) keeps only its newest command
  and the time it ARRIVED (``now_s`` of ``command``; the sender's stamp is not trusted: clocks
  of a laptop and a Pi differ).
- A source is *fresh* while ``now_s - arrival <= timeout`` (per source, ``MuxOptions.timeouts_s``,
  else ``default_timeout_s``). The fresh source of highest priority drives; ``priorities`` lists
  the known ones highest first, any other source ranks below them all (ties among unknown
  sources: the most recent wins). A zero command from a fresh source still holds the mux: a
  teleop "stop" keeps the planner out until teleop times out, then the planner resumes.
- A flood from one source cannot starve a higher one: selection looks only at each source's
  newest command, so the rate of a source has no weight.
- Lock (``{ns}/safety/lock``, ``parse_lock``): while locked no source drives (``select`` returns
  None) until an explicit unlock.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import msgpack

DEFAULT_PRIORITIES = ("teleop", "planner", "explore")
LOCK_REASON_MAX = 200


@dataclass(frozen=True)
class MuxOptions:
    """priorities: known sources, highest priority first; others rank below all of them.
    default_timeout_s: a source's command is used for this long after it arrived [s].
    timeouts_s: per-source overrides, ((source, timeout_s), ...) [s]."""

    priorities: tuple[str, ...] = DEFAULT_PRIORITIES
    default_timeout_s: float = 0.5
    timeouts_s: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if len(set(self.priorities)) != len(self.priorities) or not all(self.priorities):
            raise ValueError(f"mux: priorities must be distinct non-empty names, got {self.priorities!r}")
        for name, value in (("default", self.default_timeout_s), *self.timeouts_s):
            if not (math.isfinite(value) and 0.0 < value <= 60.0):
                raise ValueError(f"mux: timeout of {name!r} must be in (0, 60] s, got {value!r}")

    def timeout_of(self, source: str) -> float:
        for name, value in self.timeouts_s:
            if name == source:
                return value
        return self.default_timeout_s

    def rank_of(self, source: str) -> int:
        """0 = highest priority; every unknown source gets len(priorities)."""
        try:
            return self.priorities.index(source)
        except ValueError:
            return len(self.priorities)


@dataclass(frozen=True)
class Command:
    """A source's newest command: robot-frame vx, vy [m/s], wz [rad/s]; arrival time [s]."""

    source: str
    vx: float
    vy: float
    wz: float
    arrived_s: float

    @property
    def is_zero(self) -> bool:
        return self.vx == 0.0 and self.vy == 0.0 and self.wz == 0.0


@dataclass(frozen=True)
class LockState:
    """locked: no source drives; reason: free text from the locker; since_s: when it changed [s]."""

    locked: bool = False
    reason: str = ""
    since_s: float = 0.0


class LockPayloadError(ValueError):
    """A lock payload that asks to unlock but is malformed (it locks instead)."""


def parse_lock(payload: bytes | None) -> tuple[bool, str]:
    """Meaning of a sample on ``{ns}/safety/lock`` -> (locked, reason).

    Fail-safe: ANY payload locks, except a JSON object or msgpack map whose ``locked`` field is
    exactly ``false``. Accepted forms (JSON or msgpack):
      ``{"locked": true, "reason": "e-stop pressed"}``  lock (reason optional, <= 200 chars kept)
      ``{"locked": false}``                              unlock
      empty payload, ``true``, garbage, a map without ``locked``: lock ("lock requested").
    """
    body = None
    if payload:
        text = payload.lstrip()
        try:
            body = json.loads(text.decode("utf-8")) if text[:1] in (b"{", b"[", b"t", b"f", b"n") else \
                msgpack.unpackb(payload, raw=False)
        except Exception:  # anything undecodable is a lock request: fail safe
            body = None
    if isinstance(body, dict):
        reason = body.get("reason", "")
        reason = reason[:LOCK_REASON_MAX] if isinstance(reason, str) else ""
        if body.get("locked") is False:
            return False, reason
        return True, reason or "lock requested"
    if body is False:
        return True, "lock requested (a bare false does not unlock: send {\"locked\": false})"
    return True, "lock requested"


@dataclass
class TwistMux:
    """Newest command per source, priority selection, timeouts and the lock."""

    options: MuxOptions = field(default_factory=MuxOptions)

    def __post_init__(self) -> None:
        self._latest: dict[str, Command] = {}
        self.lock_state = LockState()
        self.received: dict[str, int] = {}  # commands accepted per source

    def command(self, source: str, vx: float, vy: float, wz: float, now_s: float) -> bool:
        """Store ``source``'s newest command; False (ignored) if a value is not finite."""
        if not all(math.isfinite(v) for v in (vx, vy, wz)):
            return False
        self._latest[source] = Command(source, float(vx), float(vy), float(wz), float(now_s))
        self.received[source] = self.received.get(source, 0) + 1
        return True

    def set_lock(self, locked: bool, reason: str, now_s: float) -> bool:
        """Lock or unlock; True if the state changed."""
        changed = locked != self.lock_state.locked
        self.lock_state = LockState(locked, reason, now_s if changed else self.lock_state.since_s)
        return changed

    def fresh(self, now_s: float) -> list[Command]:
        """Commands still within their source's timeout, highest priority first."""
        o = self.options
        alive = [c for c in self._latest.values() if 0.0 <= now_s - c.arrived_s <= o.timeout_of(c.source)]
        return sorted(alive, key=lambda c: (o.rank_of(c.source), -c.arrived_s))

    def select(self, now_s: float, blocked: frozenset[str] | set[str] = frozenset()) -> Command | None:
        """The command that drives now, or None (locked, or no fresh source). Sources in
        ``blocked`` (e.g. autonomous ones while the pose is stale) are skipped."""
        if self.lock_state.locked:
            return None
        for cmd in self.fresh(now_s):
            if cmd.source not in blocked:
                return cmd
        return None

    def forget(self, source: str) -> None:
        self._latest.pop(source, None)
