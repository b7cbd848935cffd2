"""Test helpers: condition waits with timeouts and thread-safe message collectors."""

from __future__ import annotations

import socket
import threading
import time
from typing import Any, Callable, Generic, TypeVar

T = TypeVar("T")


def wait_for(predicate: Callable[[], T], timeout_s: float = 10.0, interval_s: float = 0.02, what: str = "condition") -> T:
    """Poll ``predicate`` until it returns a truthy value (returned), or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")
        time.sleep(interval_s)


def wait_ready(bus, service: str, timeout_s: float = 30.0) -> None:
    """Wait until ``service``'s config queryable answers on ``bus``.

    A service's liveliness token is declared when its bus opens, before its subscribers: a message
    published as soon as the token shows may reach nobody. Every service serves its config after
    declaring its subscribers, and Zenoh handles one session's declarations in order, so once the
    config answers, the subscribers are routed too (to the router and, through it, to ``bus``)."""
    from schemas import keys

    wait_for(lambda: bus.get(keys.config_key(service), timeout_s=1.0), timeout_s, interval_s=0.1,
             what=f"{service}'s config queryable (its subscribers declared)")


def declared(bus) -> None:
    """Return once the subscribers ``bus`` declared so far are known to the router: a round trip
    through it (a liveliness get) after them; Zenoh handles one session's messages in order."""
    bus.alive_services(timeout_s=2.0)


def free_port() -> int:
    """An ephemeral TCP port on loopback that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Collector(Generic[T]):
    """A bus callback that keeps decoded messages; ``wait(n)`` blocks until n have arrived."""

    def __init__(self, msg_cls: type[T] | None = None) -> None:
        self.msg_cls = msg_cls
        self._items: list[T] = []
        self._times: list[float] = []
        self._cond = threading.Condition()

    def __call__(self, msg: T) -> None:
        with self._cond:
            self._items.append(msg)
            self._times.append(time.monotonic())
            self._cond.notify_all()

    @property
    def items(self) -> list[T]:
        with self._cond:
            return list(self._items)

    @property
    def times(self) -> list[float]:
        with self._cond:
            return list(self._times)

    @property
    def last(self) -> T | None:
        with self._cond:
            return self._items[-1] if self._items else None

    def clear(self) -> None:
        with self._cond:
            self._items.clear()
            self._times.clear()

    def wait(self, count: int = 1, timeout_s: float = 10.0, where: Callable[[T], Any] | None = None) -> list[T]:
        """Block until ``count`` messages (matching ``where``, if given) arrived; return them."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                items = [m for m in self._items if where is None or where(m)]
                if len(items) >= count:
                    return items
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout_s:.1f} s: {len(items)} of {count} messages arrived")
                self._cond.wait(left)
