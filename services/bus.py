"""The one place that talks to Zenoh: session from CLI flags, namespaced keys, safe subscribe,
latched topics, liveliness and the config queryable.

Every process opens one :class:`Bus` (``with Bus.open(args, "sim") as bus:``). Keys are
namespaced (``{ns}/{name}``). Subscriber callbacks run on Zenoh's receive thread itself
(:func:`subscriber_handler`): keep them short, never block on anything slow, and never query
the bus from them (:meth:`Bus.query` refuses: the reply would need the very thread that waits).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

import msgpack
import zenoh

from schemas import SchemaError, keys
from schemas.codec import MAX_PAYLOAD_BYTES
from .config import ConfigError, ServiceConfig
from .runtime import RateLimitedLog

log = logging.getLogger("lasernav.bus")

M = TypeVar("M")
MODES = ("peer", "client", "router")
DEFAULT_ROUTER_PORT = 7447
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES
"""Largest message a lasernav session or router lets through [bytes] (:func:`bounded_config`).
Two Zenoh settings together: ``transport/link/rx/max_message_size`` (default 1 GiB) bounds
what a link reassembles from fragments, so a 100 MB put costs a router 10 MB, not 130 MB;
the low-pass filter drops bigger put/delete/query/reply messages on every link (the rx limit
alone still let a 10 MB put through a router in our measurement, zenoh 1.10), so services
never see them. ``lasernav bench flood`` measures both."""


SHM_THRESHOLD_BYTES = 64 * 1024
"""Smallest payload a lasernav session puts through Zenoh's shared memory (to a peer or router on
the same machine) [bytes]; Zenoh's default is 3 kB, which sends every Scan through it. Through the
router on loopback a Scan arrives no sooner that way (with this threshold: -39..+4 us, four runs)
and costs its publisher 1-19 us more CPU per put, while raw grids (160 kB) arrive 1.4-1.6x sooner
with it: so only payloads over one batch (64 kB) take it (``lasernav bench bus --cases
socket,router-unix --messages scan600,grid400 --variants default,stack,stack+shm3k,stack+noshm``,
docs/bus.md). A process that never puts such a payload never maps the 16 MB pool either."""


ZENOH_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 2))"
"""Zenoh's thread layout for a lasernav client or peer (env ``ZENOH_RUNTIME``, RON, read by Zenoh
once, when the process first opens a session; :func:`apply_runtime_default`). Zenoh's default has
five tokio runtimes, each with its own epoll reactor: a link's socket belongs to the runtime that
connected (``app``, a client) or accepted (``acc``) it, while its reader task runs on ``rx``; so every
received message woke two threads, the reactor's and then an ``rx`` worker (strace of a router and a
client). Here ``rx``, ``acc`` and ``net`` share ``app``'s runtime (two workers, as ``rx`` had): the
thread woken by the socket reads it itself, one wake-up less per received message (and two Zenoh
threads fewer). Measured through the router under load 16-23 (``lasernav bench bus --variants
default,rtclient,stack,stack+rtzenoh``): 42-146 us less for zenoh-python's threaded subscribers, within
the noise (median -2 us) for the stack's direct ones. ``tx`` keeps its own thread (handed over too, a
router's forward blocks on its own full queue and bursts are lost).

**Not for a router** (:func:`apply_runtime_default` skips router mode): there a reader task that
blocks on a full outgoing queue (congestion control BLOCK: declarations, replies, other tools'
puts) holds a worker of the very runtime whose reactor the outgoing links' writers wait on, and in
bursts of raw grids through the Unix socket the router stalled for seconds and lost 40-60 % of them
(docs/bus.md, ``rtstack``). A client's reader blocks only in its own callbacks, which are short.
Set ``ZENOH_RUNTIME`` yourself to override it (``ZENOH_RUNTIME='()'``: Zenoh's own layout)."""

_RUNTIME_MARK = "LASERNAV_ZENOH_RUNTIME_DEFAULT"  # set next to ZENOH_RUNTIME when it is ours, not the user's


def apply_runtime_default(mode: str = "client") -> None:
    """Set :data:`ZENOH_RUNTIME` in this process's environment unless the user set it (its children
    inherit it), for a client or peer; a router drops the one it inherited from a lasernav parent
    (``lasernav up``) and keeps Zenoh's layout. Zenoh reads the variable when the process first opens a
    session: afterwards this changes nothing."""
    ours = os.environ.get(_RUNTIME_MARK) == "1" and os.environ.get("ZENOH_RUNTIME") == ZENOH_RUNTIME
    if mode == "router":
        if ours:
            os.environ.pop("ZENOH_RUNTIME", None)
            os.environ.pop(_RUNTIME_MARK, None)
        return
    if "ZENOH_RUNTIME" not in os.environ:
        os.environ["ZENOH_RUNTIME"] = ZENOH_RUNTIME
        os.environ[_RUNTIME_MARK] = "1"


SHM_THRESHOLD_KEY = "transport/shared_memory/transport_optimization/message_size_threshold"


def _zenoh_default(key: str) -> Any:
    """Zenoh's own default for a config key (None when unreadable)."""
    return _config_value(zenoh.Config(), key)


def bounded_config(limit_bytes: int = MAX_MESSAGE_BYTES) -> dict[str, Any]:
    """Zenoh config sections that bound message sizes (merged into every lasernav session)."""
    return {"transport": {"link": {"rx": {"max_message_size": int(limit_bytes)}}},
            "low_pass_filter": payload_filter(limit_bytes)}


def payload_filter(limit_bytes: int = MAX_MESSAGE_BYTES) -> list[dict[str, Any]]:
    """The ``low_pass_filter`` section: drop messages larger than ``limit_bytes``, both directions."""
    return [{"id": "lasernav_max_message", "messages": ["put", "delete", "query", "reply"],
             "flows": ["ingress", "egress"], "key_exprs": ["**"], "size_limit": int(limit_bytes)}]


class BusError(RuntimeError):
    """The Zenoh session could not be opened or used."""


# thread id -> the direct subscriber callbacks it is running (nested: a put to a key its own session
# subscribes runs that callback inline, in the putting thread). A plain dict, not threading.local:
# Zenoh's thread gets a fresh Python thread state for every callback, and a threading.local
# lookup on a fresh state cost a Scan ~45 us through the router (bench bus, stack vs stack+direct)
_callback_depth: dict[int, int] = {}


def subscriber_handler(callback: Callable[[Any], None], direct: bool = True) -> Any:
    """The Zenoh handler of a Bus subscriber: with ``direct``, ``callback`` runs on Zenoh's receive
    thread (zenoh-python's ``Callback(indirect=False)``) instead of the Python thread zenoh-python
    starts per subscriber by default, one thread hand-off less per sample: a Scan through the
    router arrives 40-85 us sooner on this VM (docs/bus.md, ``lasernav bench bus --variants
    stack,stack+indirect``). The price: while the callback runs, that session receives nothing
    else (so keep it short), and a query from it could never get its reply (Bus.query refuses).
    Zenoh delivers a put to a key its own session subscribes inline, in the putting thread: never
    publish such a key while holding a lock that key's callback takes.
    ``direct=False`` (or a zenoh-python without the option) is zenoh-python's default."""
    if not direct:
        return callback

    def run(sample: Any) -> None:
        ident = threading.get_ident()
        _callback_depth[ident] = _callback_depth.get(ident, 0) + 1
        try:
            callback(sample)
        finally:
            depth = _callback_depth.pop(ident) - 1
            if depth:
                _callback_depth[ident] = depth

    try:
        return zenoh.handlers.Callback(run, indirect=False)
    except TypeError:  # a zenoh-python before the (unstable) indirect option
        return callback


def _refuse_query_in_callback(what: str) -> None:
    if _callback_depth.get(threading.get_ident()):
        raise BusError(f"{what} from inside a subscriber callback: its reply would arrive on the thread "
                       "running the callback, so it could only time out; query from another thread "
                       "(or subscribe with direct=False)")


def _env_list(name: str) -> list[str]:
    value = os.environ.get(name, "")
    return [item.strip() for item in value.split(",") if item.strip()]


def _env_flag(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The connection flags every lasernav program shares (defaults from LASERNAV_* variables)."""
    group = parser.add_argument_group("bus (Zenoh) options")
    group.add_argument("--mode", choices=MODES, default=os.environ.get("LASERNAV_MODE"),
                       help="Zenoh mode: peer, client (needs --connect to a router) or router "
                            "[env LASERNAV_MODE, default: the --zenoh-config file's mode, else peer]")
    group.add_argument("-e", "--connect", action="append", default=None, metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/192.168.1.10:7447; repeatable "
                            "[env LASERNAV_CONNECT, comma-separated]")
    group.add_argument("-l", "--listen", action="append", default=None, metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/0.0.0.0:7447; repeatable [env LASERNAV_LISTEN]")
    group.add_argument("--namespace", default=os.environ.get("LASERNAV_NAMESPACE", keys.DEFAULT_NAMESPACE),
                       help="key prefix, so several robots share one network [env LASERNAV_NAMESPACE, "
                            "default: %(default)s]")
    group.add_argument("-c", "--config", default=os.environ.get("LASERNAV_CONFIG"), metavar="FILE",
                       help="JSON file of this service's options (flags override it) [env LASERNAV_CONFIG]")
    group.add_argument("--zenoh-config", default=os.environ.get("LASERNAV_ZENOH_CONFIG"), metavar="FILE",
                       help="a Zenoh JSON5 configuration file, applied before the flags [env LASERNAV_ZENOH_CONFIG]")
    group.add_argument("--secure", default=os.environ.get("LASERNAV_SECURE") or None, metavar="DIR",
                       help="use this process's role credentials from a secure profile (`lasernav secure init DIR`): "
                            "the same as --zenoh-config DIR/ROLE.json5 [env LASERNAV_SECURE]")
    group.add_argument("--no-multicast-scouting", action="store_true",
                       default=_env_flag("LASERNAV_NO_MULTICAST_SCOUTING"),
                       help="disable multicast discovery of peers [env LASERNAV_NO_MULTICAST_SCOUTING=1]")
    group.add_argument("--connect-wait-s", type=float, default=float(os.environ.get("LASERNAV_CONNECT_WAIT_S", "10")),
                       help="in client mode, how long to keep retrying to reach a router before giving up, "
                            "0 = forever [s, env LASERNAV_CONNECT_WAIT_S, default: %(default)s]")
    if "--allow-limit-changes" not in parser._option_string_actions:  # a service may declare it itself
        group.add_argument("--allow-limit-changes", action="store_true",
                           default=_env_flag("LASERNAV_ALLOW_LIMIT_CHANGES"),
                           help="let bus config patches change safety limits (speeds, deadman, robot radius, "
                                "stop distance); without it they are read-only over the bus "
                                "[env LASERNAV_ALLOW_LIMIT_CHANGES=1]")
    group.add_argument("--log-level", default=os.environ.get("LASERNAV_LOG_LEVEL", "INFO"),
                       choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log verbosity [default: %(default)s]")


def validate_namespace(namespace: str) -> str:
    bad = set("*$?#") & set(namespace)
    if not namespace or namespace.startswith("/") or namespace.endswith("/") or "//" in namespace or bad:
        raise BusError(f"namespace {namespace!r} is not a valid Zenoh key prefix "
                       "(use letters, digits, '_', '-' and single '/' separators, e.g. 'robot' or 'lab/robot1')")
    return namespace


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """Build a zenoh.Config: the --zenoh-config file first, then the flags (and set Zenoh's thread
    layout, :func:`apply_runtime_default`, before the first session of the process opens)."""
    path = getattr(args, "zenoh_config", None)
    try:
        conf = zenoh.Config.from_file(path) if path else zenoh.Config()
    except Exception as exc:  # zenoh raises ZError for unreadable / invalid files
        raise BusError(f"Zenoh config file '{path}': {exc}") from exc
    mode = getattr(args, "mode", None) or (_config_value(conf, "mode") if path else None) or "peer"
    args.mode = mode  # a secure profile's client config keeps its client mode unless --mode says otherwise
    apply_runtime_default(mode)
    connect = getattr(args, "connect", None) or _env_list("LASERNAV_CONNECT")
    listen = getattr(args, "listen", None) or _env_list("LASERNAV_LISTEN")
    if mode == "client" and not connect and not (path and _config_value(conf, "connect/endpoints")):
        raise BusError("--mode client needs a router to connect to: add --connect tcp/HOST:7447 "
                       "(start one with `lasernav router`)")
    try:
        conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if getattr(args, "no_multicast_scouting", False):
            conf.insert_json5("scouting/multicast/enabled", "false")
        if not path:  # a config file states its own limit (secure profiles do)
            conf.insert_json5("low_pass_filter", json.dumps(payload_filter()))
            conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
        # the shared-memory threshold: ours unless a config file sets its own (a value other than
        # Zenoh's default; secure profiles set none, so their sessions get ours too)
        if not path or _config_value(conf, SHM_THRESHOLD_KEY) == _zenoh_default(SHM_THRESHOLD_KEY):
            conf.insert_json5(SHM_THRESHOLD_KEY, str(SHM_THRESHOLD_BYTES))
    except Exception as exc:
        raise BusError(f"invalid Zenoh option ({exc}); endpoints look like tcp/127.0.0.1:7447") from exc
    return conf


def use_secure_profile(args: argparse.Namespace, service: str) -> None:
    """With ``--secure DIR`` (and no --zenoh-config): the role's client config of ``service``."""
    directory = getattr(args, "secure", None)
    if not directory or getattr(args, "zenoh_config", None):
        return
    from services.secure.profile import ProfileError, service_flags

    try:
        args.zenoh_config = service_flags(directory, service)[1]
    except ProfileError as exc:
        raise BusError(str(exc)) from exc


def _config_value(conf: zenoh.Config, key: str) -> Any:
    """A value of a Zenoh config (None when unset or unreadable)."""
    try:
        return json.loads(conf.get_json(key))
    except Exception:  # unknown key / older layout
        return None


def open_session(args: argparse.Namespace, stop: threading.Event | None = None) -> zenoh.Session:
    """Open a Zenoh session; in client mode retry (with backoff) until a router answers."""
    conf = zenoh_config(args)
    mode = getattr(args, "mode", "peer")
    wait_s = float(getattr(args, "connect_wait_s", 10.0))
    deadline = time.monotonic() + wait_s if wait_s > 0 else float("inf")
    delay = 0.2
    while True:
        try:
            return zenoh.open(conf)
        except Exception as exc:  # zenoh.ZError: endpoint unreachable / invalid / address in use
            text = str(exc).split(" at /")[0]
            retriable = mode == "client" and "Unable to connect" in text
            if not retriable or time.monotonic() + delay > deadline or (stop is not None and stop.is_set()):
                endpoints = getattr(args, "connect", None) or getattr(args, "listen", None) or []
                hint = (" - is a router running there? start one with `lasernav router`"
                        if retriable else "")
                if retriable and _config_value(conf, "transport/auth/usrpwd/user"):
                    hint = " - is a router running there, and are the credentials right (the secure profile's)?"
                elif retriable and getattr(args, "zenoh_config", None) is None:
                    hint += " (a secure router also needs credentials: --secure DIR or --zenoh-config DIR/ROLE.json5)"
                raise BusError(f"cannot open Zenoh session ({mode}, {', '.join(endpoints) or 'defaults'}): "
                               f"{text}{hint}") from exc
            log.info("waiting for a Zenoh router at %s (%s); retrying in %.1f s",
                     ", ".join(getattr(args, "connect", None) or []), text, delay)
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
            delay = min(delay * 2, 2.0)


def _payload_bytes(payload: Any) -> bytes | None:
    if payload is None:
        return None
    if isinstance(payload, (bytes, bytearray)):
        return bytes(payload)
    return payload.to_bytes()


@dataclass
class Reply:
    """One answer to a query: ok or error, and its payload bytes."""

    ok: bool
    payload: bytes
    key: str = ""


class Latched:
    """A publisher that also answers ``get`` on its key with the last sample (late joiners)."""

    def __init__(self, bus: "Bus", name: str) -> None:
        self.bus = bus
        self.name = name
        self.key = bus.key(name)
        self._last: bytes | None = None
        self._lock = threading.Lock()
        self._queryable = bus.session.declare_queryable(self.key, self._answer)

    def put(self, msg: Any) -> bytes:
        payload = msg if isinstance(msg, (bytes, bytearray)) else msg.encode()
        with self._lock:
            self._last = bytes(payload)
        self.bus.publish(self.name, payload)
        return self._last

    @property
    def last(self) -> bytes | None:
        with self._lock:
            return self._last

    def _answer(self, query: zenoh.Query) -> None:
        last = self.last
        if last is not None:
            query.reply(self.key, last)


class Bus:
    """One process's connection: namespaced publish/subscribe/query plus its liveliness token."""

    def __init__(self, session: zenoh.Session, namespace: str, service: str, announce: bool = True) -> None:
        """``announce=False`` holds the liveliness token back until :meth:`announce`: a service declares
        its subscribers and queryables first, so "alive" means it hears its keys (a goal put as soon
        as the planner shows alive is not lost)."""
        self.session = session
        self.namespace = validate_namespace(namespace)
        self.service = service
        self.bad = RateLimitedLog(logging.getLogger(f"lasernav.{service}"), sink=self._publish_log)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._sequence: dict[str, int] = {}
        self._entities: list[Any] = []
        self._lock = threading.Lock()
        self._token: Any = None
        self._closed = False
        self.allow_limit_changes = False  # set from --allow-limit-changes by Bus.open
        if announce:
            self.announce()

    def announce(self) -> None:
        """Declare this process's liveliness token ``{ns}/alive/{service}`` (once; later calls do nothing).
        Zenoh sends declarations in order on the link, so every subscriber and queryable declared
        before this call is routed before any other process sees the token."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.key(keys.alive_key(self.service)))

    # -- construction -----------------------------------------------------------

    @classmethod
    def open(cls, args: argparse.Namespace, service: str, stop: threading.Event | None = None,
             announce: bool = True) -> "Bus":
        namespace = validate_namespace(getattr(args, "namespace", keys.DEFAULT_NAMESPACE))
        use_secure_profile(args, service)
        session = open_session(args, stop)
        bus = cls(session, namespace, service, announce=announce)
        bus.allow_limit_changes = bool(getattr(args, "allow_limit_changes", False))
        return bus

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._token is not None:
                self._token.undeclare()
        except Exception:  # session may already be closing
            pass
        self.session.close()

    def _publish_log(self, level: str, text: str) -> None:
        """A bad-input line, also on ``{ns}/log`` (JSON), so whoever sent it can see it (TUI, `echo log`)."""
        if not self._closed:
            self.publish(keys.LOG, json.dumps({"stamp": time.time(), "service": self.service, "level": level,
                                               "message": text}).encode())

    # -- keys and data ----------------------------------------------------------

    def key(self, name: str) -> str:
        return f"{self.namespace}/{name}"

    def publish(self, name: str, msg: Any) -> None:
        """Put an encoded message (or raw bytes) on ``{ns}/{name}``.

        Each sample carries Zenoh source info (this publisher's global id and a sequence
        number), so subscribers can tell two publishers of one key apart (:meth:`watch_publishers`)."""
        payload = msg if isinstance(msg, (bytes, bytearray)) else msg.encode()
        with self._lock:
            pub = self._publishers.get(name)
            if pub is None:
                pub = self.session.declare_publisher(self.key(name))
                self._publishers[name] = pub
            sn = self._sequence[name] = (self._sequence.get(name, 0) + 1) & 0xFFFFFFFF
        pub.put(bytes(payload), source_info=zenoh.SourceInfo(pub.id, sn))

    def subscribe(self, name: str, msg_cls: type[M], callback: Callable[[M], None], direct: bool = True) -> None:
        """Decode each sample on ``{ns}/{name}`` as ``msg_cls``; a bad payload is logged and dropped.

        ``callback`` runs on Zenoh's receive thread (``direct``, :func:`subscriber_handler`): keep it short."""
        key = self.key(name)

        def on_bytes(payload: bytes) -> None:
            try:
                msg = msg_cls.decode(payload, key)  # type: ignore[attr-defined]
            except SchemaError as exc:
                self.bad.warning(key, f"dropped bad payload on '{key}': {exc}")
                return
            callback(msg)

        self._subscribe_bytes(key, on_bytes, direct)

    def subscribe_raw(self, name: str, callback: Callable[[bytes], None], direct: bool = True) -> None:
        """Raw payload bytes of every sample on ``{ns}/{name}`` (wildcards allowed)."""
        self._subscribe_bytes(self.key(name), callback, direct)

    def subscribe_samples(self, name: str, callback: Callable[[str, bytes], None], direct: bool = True) -> None:
        """(key, payload) of every sample on ``{ns}/{name}``; use with wildcards like ``**``."""
        key = self.key(name)

        def on_sample(sample: zenoh.Sample) -> None:
            if len(sample.payload) > MAX_PAYLOAD_BYTES:
                self.bad.warning(f"big:{key}", f"dropped a {len(sample.payload)}-byte payload on '{sample.key_expr}'")
                return
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                self.bad.logger.exception("handler for '%s' failed", key)

        self._entities.append(self.session.declare_subscriber(key, subscriber_handler(on_sample, direct)))

    def watch_publishers(self, name: str, callback: Callable[[str, str | None], None], direct: bool = True) -> None:
        """(key, publisher id) of every sample on ``{ns}/{name}``, payload untouched (cheap on big maps).

        The id is the publishing session's Zenoh id (one per process), from the sample's source info;
        None for samples put without it (e.g. the zenoh CLI)."""
        key = self.key(name)

        def on_sample(sample: zenoh.Sample) -> None:
            info = sample.source_info
            source = str(info.source_id.zid) if info is not None and info.source_id is not None else None
            try:
                callback(str(sample.key_expr), source)
            except Exception:
                self.bad.logger.exception("publisher watch on '%s' failed", key)

        self._entities.append(self.session.declare_subscriber(key, subscriber_handler(on_sample, direct)))

    def _subscribe_bytes(self, key: str, callback: Callable[[bytes], None], direct: bool = True) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            size = len(sample.payload)
            if size > MAX_PAYLOAD_BYTES:  # never copied into Python, never decoded
                self.bad.warning(f"big:{key}", f"dropped a {size}-byte payload on '{key}' "
                                               f"(more than the {MAX_PAYLOAD_BYTES} allowed)")
                return
            try:
                callback(sample.payload.to_bytes())
            except Exception as exc:  # a bug in a handler must not kill the Zenoh thread silently
                self.bad.warning(f"handler:{key}", f"handler for '{key}' failed: {type(exc).__name__}: {exc}")

        self._entities.append(self.session.declare_subscriber(key, subscriber_handler(on_sample, direct)))

    def latched(self, name: str) -> Latched:
        latched = Latched(self, name)
        self._entities.append(latched)
        return latched

    # -- queries ----------------------------------------------------------------

    def query(self, name: str, payload: bytes | None = None, timeout_s: float = 2.0) -> list[Reply]:
        """All replies (ok and error) to a get on ``{ns}/{name}``."""
        _refuse_query_in_callback(f"query on '{self.key(name)}'")
        replies = []
        kwargs: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            kwargs["payload"] = payload
        for reply in self.session.get(self.key(name), **kwargs):
            if reply.ok is not None:
                replies.append(Reply(True, reply.ok.payload.to_bytes(), str(reply.ok.key_expr)))
            elif reply.err is not None:
                replies.append(Reply(False, reply.err.payload.to_bytes()))
        return replies

    def get(self, name: str, payload: bytes | None = None, timeout_s: float = 2.0) -> list[bytes]:
        """Payloads of the ok replies to a get on ``{ns}/{name}``."""
        return [r.payload for r in self.query(name, payload, timeout_s) if r.ok]

    def get_latest(self, name: str, msg_cls: type[M], timeout_s: float = 2.0) -> M | None:
        """The latched sample of ``{ns}/{name}`` decoded, or None (nothing there, or undecodable)."""
        for payload in self.get(name, timeout_s=timeout_s):
            try:
                return msg_cls.decode(payload, self.key(name))  # type: ignore[attr-defined]
            except SchemaError as exc:
                log.warning("latched '%s' undecodable: %s", self.key(name), exc)
        return None

    def queryable(self, name: str, handler: Callable[[bytes | None], bytes]) -> None:
        """Answer gets on ``{ns}/{name}``; a handler raising ValueError sends an error reply."""
        key = self.key(name)

        def on_query(query: zenoh.Query) -> None:
            if query.payload is not None and len(query.payload) > MAX_PAYLOAD_BYTES:
                query.reply_err(json.dumps({"error": f"request larger than {MAX_PAYLOAD_BYTES} bytes"}).encode())
                return
            try:
                answer = handler(_payload_bytes(query.payload))
            except ValueError as exc:  # ConfigError, SchemaError, bad request
                query.reply_err(json.dumps({"error": str(exc)}).encode())
                return
            except Exception as exc:
                self.bad.warning(f"query:{key}", f"query on '{key}' failed: {type(exc).__name__}: {exc}")
                query.reply_err(json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode())
                return
            query.reply(key, answer)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def serve_config(self, config: ServiceConfig) -> None:
        """``{ns}/{service}/config``: get -> JSON values; get with a JSON/msgpack map -> apply, reply new values.

        ``{ns}/{service}/config/describe`` replies each parameter's value, type, bounds, unit, choices,
        help and read_only (and ignores any payload, so reading it needs no right to patch).
        Safety limits (``Param.read_only``) are refused unless the process has ``--allow-limit-changes``.
        """
        config.allow_limit_changes = config.allow_limit_changes or self.allow_limit_changes

        def on_config(payload: bytes | None) -> bytes:
            if payload:
                config.apply(decode_map(payload))
                log.info("%s config changed: %s", self.service, config.get())
            return json.dumps(config.get()).encode()

        self.queryable(keys.config_key(self.service), on_config)
        self.queryable(keys.config_key(self.service) + "/describe", lambda _p: json.dumps(config.describe()).encode())

    # -- liveliness -------------------------------------------------------------

    def alive_services(self, timeout_s: float = 1.0) -> set[str]:
        """Names of the services whose liveliness token is present now."""
        _refuse_query_in_callback("alive_services()")
        prefix = self.key(keys.ALIVE) + "/"
        names = set()
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout_s):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):])
        return names

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(service, alive)`` for every token now present and on every change."""
        prefix = self.key(keys.ALIVE) + "/"

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr)[len(prefix):], sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(self.session.liveliness().declare_subscriber(prefix + "*", on_sample, history=True))


def decode_map(payload: bytes) -> dict[str, Any]:
    """A request map sent as a UTF-8 JSON object or as msgpack; ValueError otherwise."""
    text = payload.lstrip()
    if text.startswith(b"{"):
        try:
            body = json.loads(text.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
            raise ConfigError(f"request is not valid JSON ({exc})") from exc
    else:
        try:
            body = msgpack.unpackb(payload, raw=False)
        except Exception as exc:
            raise ConfigError(f"request is neither a JSON object nor a msgpack map ({type(exc).__name__})") from exc
    if not isinstance(body, dict):
        raise ConfigError("request must be a map of names to values")
    return body

