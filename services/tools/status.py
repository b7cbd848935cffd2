"""``lasernav status``: alive services (liveliness tokens ``{ns}/alive/*``) and, over a short
window, every key's message count, rate, bandwidth and last-message age (``ros2 node list`` +
``ros2 topic list/hz/bw`` in one look). Latched keys that were silent in the window are listed
from their producer's last sample.

    lasernav status                              # table
    lasernav status --json                       # one JSON object
    lasernav status --check sim --check slam     # exit 0 iff all are alive (compose healthchecks)
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from schemas import keys
from services import runtime
from services.tools.common import RateStats, open_tool_bus, positive_float, relative_name
from services.tools.publishers import PublisherTracker, warning_text
from services.tools.zenoh_cli_codec import payload_to_jsonable

EXIT_NOT_ALIVE = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--window-s", type=positive_float, default=2.0,
                        help="how long to listen to the keys before printing [s]")
    parser.add_argument("--check", action="append", default=None, metavar="SERVICE",
                        help="only check that SERVICE's liveliness token {ns}/alive/SERVICE is present: "
                             "exit 0 if it (and every other --check) is, 1 if not; repeatable; "
                             "no key statistics (for healthchecks)")
    parser.add_argument("--timeout-s", type=positive_float, default=2.0,
                        help="liveliness query timeout [s]")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")


@dataclass
class KeyStats:
    """Arrivals on one key during the window."""

    times_s: list[float] = field(default_factory=list)
    bytes: int = 0
    kind: str = ""
    latched: bool = False
    stamp: float | None = None


class KeyMonitor:
    """Collects (key, payload) arrivals from a Zenoh callback thread."""

    def __init__(self) -> None:
        self.keys: dict[str, KeyStats] = {}
        self._lock = threading.Lock()

    def on_sample(self, key: str, payload: bytes, t_s: float | None = None) -> None:
        now = time.monotonic() if t_s is None else t_s
        with self._lock:
            stats = self.keys.setdefault(key, KeyStats())
            stats.times_s.append(now)
            stats.bytes += len(payload)
            if not stats.kind:
                stats.kind = _kind(key, payload)

    def add_latched(self, key: str, payload: bytes) -> None:
        with self._lock:
            stats = self.keys.setdefault(key, KeyStats())
            stats.latched = True
            if not stats.kind:
                stats.kind = _kind(key, payload)
            if not stats.times_s:
                value, _ = payload_to_jsonable(key, payload)
                stamp = value.get("stamp") if isinstance(value, dict) else None
                stats.stamp = float(stamp) if isinstance(stamp, (int, float)) else None

    def summary(self, window_s: float, end_s: float, wall_now_s: float) -> dict[str, dict[str, Any]]:
        """key -> {msgs, rate_hz, kB_s, age_s, type, latched}; age_s is None when unknown."""
        out: dict[str, dict[str, Any]] = {}
        with self._lock:
            items = sorted(self.keys.items())
        for key, stats in items:
            n = len(stats.times_s)
            rate = RateStats.from_times(stats.times_s).rate_hz if n >= 2 else n / window_s
            if n:
                age: float | None = end_s - stats.times_s[-1]
            elif stats.stamp is not None and 0 < stats.stamp <= wall_now_s + 1.0:
                age = wall_now_s - stats.stamp  # from the latched message's own stamp (epoch s)
            else:
                age = None
            out[key] = {"msgs": n, "rate_hz": round(rate, 3), "kB_s": round(stats.bytes / window_s / 1000.0, 2),
                        "age_s": None if age is None else round(max(0.0, age), 3), "type": stats.kind,
                        "latched": stats.latched}
        return out


def _kind(key: str, payload: bytes) -> str:
    _value, kind = payload_to_jsonable(key, payload)
    return kind


def check_alive(bus: Any, services: list[str], timeout_s: float) -> tuple[bool, set[str]]:
    """(all of ``services`` alive, the alive set); asks again until ``timeout_s`` while some are missing."""
    deadline = time.monotonic() + timeout_s
    while True:
        alive = bus.alive_services(timeout_s=max(0.2, min(1.0, deadline - time.monotonic())))
        if all(s in alive for s in services) or time.monotonic() >= deadline:
            return all(s in alive for s in services), alive
        time.sleep(0.1)


class AliveSet:
    """Services alive now, from a liveliness subscriber (history + changes) and explicit queries."""

    def __init__(self) -> None:
        self._alive: set[str] = set()
        self._lock = threading.Lock()

    def on_change(self, service: str, alive: bool) -> None:
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(service)

    def add(self, services: set[str]) -> None:
        with self._lock:
            self._alive |= services

    def get(self) -> set[str]:
        with self._lock:
            return set(self._alive)


NOTHING_ALIVE_HINT = ("  no service answered on namespace '{ns}' with {how}. Start the stack "
                      "(`lasernav up`), or point at it: `lasernav status --mode client --connect tcp/HOST:7447` "
                      "(and --namespace NS if it uses another)")


def local_router_hint(connect: list[str] | None, port: int = 7447) -> str | None:
    """When we were not pointed at 127.0.0.1:PORT but a router listens there (a local `lasernav up`),
    the exact command to look at it."""
    import socket

    endpoint = f"tcp/127.0.0.1:{port}"
    if connect and any(endpoint in e or f"localhost:{port}" in e for e in connect):
        return None
    with socket.socket() as sock:
        sock.settimeout(0.2)
        if sock.connect_ex(("127.0.0.1", port)) != 0:
            return None
    return (f"  a router answers on {endpoint} (a local `lasernav up`?): "
            f"`lasernav status --mode client --connect {endpoint}`")


def up_line(up: dict | None) -> str | None:
    """`lasernav up`'s supervision summary from its {ns}/up/status reply, None without an `up`."""
    if not up or not isinstance(up.get("children"), dict):
        return None
    children = up["children"]
    restarts = {name: c.get("restarts", 0) for name, c in children.items() if c.get("restarts")}
    down = [name for name, c in children.items() if not c.get("running")]
    text = f"lasernav up: {len(children)} children, restarts: "
    text += " ".join(f"{name} {n}" for name, n in sorted(restarts.items())) if restarts else "none"
    if down:
        text += f" (restarting: {', '.join(sorted(down))})"
    return text


def format_table(namespace: str, alive: set[str], summary: dict[str, dict[str, Any]], window_s: float,
                 how: str = "", shared: dict[str, int] | None = None, up: dict | None = None,
                 local_hint: str | None = None) -> str:
    lines = [f"namespace: {namespace}",
             f"services ({len(alive)} alive): {', '.join(sorted(alive)) if alive else '(none)'}"]
    if not alive:
        lines.append(NOTHING_ALIVE_HINT.format(ns=namespace, how=how or "these bus flags"))
        if local_hint:
            lines.append(local_hint)
    if up_line(up):
        lines.append(up_line(up))
    if shared:
        lines.append(warning_text(shared))
    lines += ["", f"keys (listened {window_s:g} s):"]
    if not summary:
        lines.append("  (no messages)")
        return "\n".join(lines)
    width = max(len(relative_name(namespace, k)) for k in summary) + 2
    lines.append(f"  {'key':<{width}}{'type':<15}{'msgs':>6}{'rate_hz':>10}{'kB/s':>9}{'age_s':>9}")
    for key, row in summary.items():
        age = "-" if row["age_s"] is None else f"{row['age_s']:.2f}"
        rate = f"{row['rate_hz']:.2f}" if row["msgs"] else ("latched" if row["latched"] else "-")
        lines.append(f"  {relative_name(namespace, key):<{width}}{row['type']:<15}{row['msgs']:>6}"
                     f"{rate:>10}{row['kB_s']:>9.2f}{age:>9}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    stop = runtime.stop_event()
    with open_tool_bus(args, "status", stop) as bus:
        if args.check:
            ok, alive = check_alive(bus, args.check, args.timeout_s)
            missing = [s for s in args.check if s not in alive]
            if args.json:
                print(json.dumps({"namespace": bus.namespace, "alive": sorted(alive), "ok": ok, "missing": missing}))
            elif ok:
                print(f"alive: {', '.join(args.check)}")
            else:
                sys.stderr.write(f"not alive on '{bus.namespace}': {', '.join(missing)} "
                                 f"(alive: {', '.join(sorted(alive)) or 'none'})\n")
            return 0 if ok else EXIT_NOT_ALIVE

        monitor = KeyMonitor()
        alive_set = AliveSet()
        bus.watch_alive(alive_set.on_change)
        alive_key_prefix = bus.key(keys.ALIVE)
        bus.subscribe_samples("**", lambda k, p: None if k.startswith(alive_key_prefix) else monitor.on_sample(k, p))
        tracker = PublisherTracker(bus.namespace, window_s=max(args.window_s, 1.0))
        bus.watch_publishers("**", lambda k, source: tracker.on_sample(k, source, time.monotonic()))
        started = time.monotonic()
        alive_set.add(bus.alive_services(timeout_s=args.timeout_s))
        for name in keys.LATCHED_KEYS:
            for payload in bus.get(name, timeout_s=min(1.0, args.window_s)):
                monitor.add_latched(bus.key(name), payload)
        up = None
        for payload in bus.get(keys.UP_STATUS, timeout_s=min(1.0, args.window_s)):
            try:
                up = json.loads(payload)
            except ValueError:
                pass
        stop.wait(max(0.0, args.window_s - (time.monotonic() - started)))
        end = time.monotonic()
        summary = monitor.summary(end - started, end, time.time())
        publishers = tracker.publishers(end)
        shared = tracker.shared_keys(end)
        alive = {name for name in alive_set.get() if "/" not in name}  # tools sit at alive/cli/NAME
    if args.json:
        print(json.dumps({"namespace": args.namespace, "alive": sorted(alive), "window_s": round(end - started, 3),
                          "keys": summary, "publishers": publishers, "shared_keys": shared, "up": up}))
    else:
        how = f"--mode {args.mode}" + "".join(f" --connect {e}" for e in (args.connect or []))
        hint = local_router_hint(args.connect) if not alive else None
        print(format_table(args.namespace, alive, summary, round(end - started, 2), how=how, shared=shared, up=up,
                           local_hint=hint))
    return 0
