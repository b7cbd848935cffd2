"""The one MCAP writer and reader of lasernav logs (``lasernav record``, ``play``, ``info``, imports).

File layout (MCAP, https://mcap.dev/spec):

- header profile ``lasernav``; a metadata record ``lasernav`` with ``namespace``, ``source``
  (record | carmen | rosbag | bench ...) and ``created`` (UTC ISO time);
- one channel per key; its topic is the key *relative to the namespace* (``scan``,
  ``sim/truth``), channel metadata ``namespace`` = the namespace recorded;
- message encoding ``msgpack``: the payload bytes exactly as they travelled on the bus;
- one schema per message type, name ``lasernav.<Type>`` (``lasernav.Scan``), encoding
  ``lasernav-msgpack``, data a JSON description (fields, version, docstring with units);
  payloads of no known type use schema id 0 (no schema);
- each message: ``log_time`` = receive time [ns, epoch], ``publish_time`` = the producer's
  ``stamp`` field [ns, epoch] (the receive time when the message has none), ``sequence`` =
  per-channel counter;
- chunks (zstd) are closed at least every ``flush_interval_s`` (1 s), so a killed recorder
  loses at most the last second.

Reading is tolerant: a truncated or corrupted file (a power cut, a kill -9, a disk that filled
up) is read up to the damage, then one warning says where it stopped and how much was read.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import struct
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import msgpack

log = logging.getLogger("lasernav.logs")

PROFILE = "lasernav"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "lasernav-msgpack"
SCHEMA_PREFIX = "lasernav."
METADATA_NAME = "lasernav"
DEFAULT_FLUSH_INTERVAL_S = 1.0
MAX_RECORD_BYTES = 512 * 2 ** 20       # a record larger than this is damage, not data


class LogError(RuntimeError):
    """A log file cannot be written or is not a lasernav/MCAP log at all (one readable sentence)."""


def message_types() -> dict[str, type]:
    """Message type name (``Scan``) -> class, for every message of schemas/messages.py."""
    from schemas.messages import ALL_MESSAGES

    return {cls.TYPE: cls for cls in ALL_MESSAGES}


def schema_description(msg_cls: type) -> bytes:
    """The schema record's data: a JSON description of a message class (fields, units in doc)."""
    from schemas.codec import SCHEMA_VERSION

    body = {"type": msg_cls.TYPE, "version": SCHEMA_VERSION,
            "encoding": "msgpack map with short string keys, 'v' schema version, 't' type; numeric "
                        "arrays as little-endian bytes (bin); see schemas/README.md",
            "fields": [{"name": f.name, "type": str(f.type)} for f in fields(msg_cls)],
            "doc": (msg_cls.__doc__ or "").strip()}
    return json.dumps(body, indent=1).encode()


def peek(payload: bytes) -> tuple[str, float | None]:
    """(message type name or "", producer stamp [s] or None) of a msgpack payload, without
    validating it (the recorder keeps every payload, valid or not)."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # not msgpack (e.g. a JSON goal): no type, no stamp
        return "", None
    if not isinstance(body, dict):
        return "", None
    kind = body.get("t")
    stamp = body.get("stamp")
    ok_stamp = isinstance(stamp, (int, float)) and not isinstance(stamp, bool) and 0 <= stamp < 1e11
    return (kind if isinstance(kind, str) else ""), (float(stamp) if ok_stamp else None)


@dataclass(frozen=True)
class LogMessage:
    """One recorded sample. ``key`` is relative to the namespace (``scan``)."""

    key: str
    log_time_ns: int        # receive time [ns, epoch]
    publish_time_ns: int    # producer stamp [ns, epoch] (receive time when the message had none)
    type_name: str          # "Scan", ... or "" (not a known lasernav message)
    payload: bytes

    @property
    def log_time_s(self) -> float:
        return self.log_time_ns * 1e-9

    @property
    def stamp_s(self) -> float:
        return self.publish_time_ns * 1e-9

    def decode(self) -> Any:
        """The decoded message (schemas.*); SchemaError when the payload is not valid."""
        from schemas import SchemaError

        cls = message_types().get(self.type_name)
        if cls is None:
            raise SchemaError(f"key '{self.key}': no lasernav message type recorded for this payload")
        return cls.decode(self.payload, self.key)


# --------------------------------------------------------------------------------- writing


class LogWriter:
    """Writes lasernav messages into an MCAP file (see the module docstring for the layout).

    Not thread-safe: callers serialise ``write`` / ``flush`` / ``close`` (the recorder holds a lock).
    Disk errors (full, removed, read-only) raise :class:`LogError` naming the file.
    """

    def __init__(self, path: str | Path, namespace: str = "robot", *, source: str = "record",
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S, metadata: dict[str, str] | None = None,
                 compression: str = "zstd") -> None:
        from mcap.writer import CompressionType, Writer

        self.path = str(path)
        self.namespace = namespace
        self.flush_interval_s = flush_interval_s
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise LogError(f"cannot create '{self.path}': {exc.strerror or exc} "
                           f"(check the directory exists and is writable)") from exc
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        # chunk_size is only a backstop: chunks are closed by time in flush_if_due()
        self._writer = Writer(self._file, chunk_size=8 * 2 ** 20, compression=kind, enable_crcs=True)
        self._types = message_types()
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.bytes = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._last_flush = time.monotonic()
        self._closed = False
        meta = {"namespace": namespace, "source": source,
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        meta.update(metadata or {})
        self._guard(lambda: (self._writer.start(profile=PROFILE, library="lasernav"),
                             self._writer.add_metadata(METADATA_NAME, {k: str(v) for k, v in meta.items()}),
                             self._file.flush()))

    def _guard(self, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except OSError as exc:
            raise LogError(f"cannot write '{self.path}': {exc.strerror or exc}"
                           f"{' (disk full: free some space)' if exc.errno == 28 else ''}; "
                           f"{self.messages} messages before the error are in the file") from exc

    def _schema_id(self, type_name: str) -> int:
        if not type_name or type_name not in self._types:
            return 0
        sid = self._schema_ids.get(type_name)
        if sid is None:
            sid = self._writer.register_schema(SCHEMA_PREFIX + type_name, SCHEMA_ENCODING,
                                               schema_description(self._types[type_name]))
            self._schema_ids[type_name] = sid
        return sid

    def _channel_id(self, key: str, type_name: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            cid = self._writer.register_channel(key, MESSAGE_ENCODING, self._schema_id(type_name),
                                                {"namespace": self.namespace})
            self._channels[key] = cid
            self._seq[cid] = 0
        return cid

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None, *,
              publish_time_ns: int | None = None, type_name: str | None = None) -> None:
        """Append one sample. Type and stamp are read from the payload unless given.
        A key's channel takes the type of its first message."""
        if log_time_ns is None:
            log_time_ns = time.time_ns()
        if type_name is None or publish_time_ns is None:
            kind, stamp = peek(payload)
            type_name = kind if type_name is None else type_name
            if publish_time_ns is None:
                publish_time_ns = int(round(stamp * 1e9)) if stamp is not None else log_time_ns
        log_time_ns, publish_time_ns = max(int(log_time_ns), 0), max(int(publish_time_ns), 0)  # MCAP times are u64
        cid = self._channel_id(key, type_name)
        seq = self._seq[cid] = self._seq[cid] + 1
        self._guard(lambda: self._writer.add_message(cid, log_time_ns, payload, publish_time_ns, seq))
        self.messages += 1
        self.bytes += len(payload)
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = log_time_ns if self.last_ns is None else max(self.last_ns, log_time_ns)

    def write_message(self, key: str, msg: Any, log_time_ns: int | None = None) -> None:
        """Encode a schemas message and append it (publish time = its stamp)."""
        payload = msg.encode()
        stamp = getattr(msg, "stamp", None)
        pub = int(round(float(stamp) * 1e9)) if stamp is not None else None
        if log_time_ns is None:
            log_time_ns = pub if pub is not None else time.time_ns()
        self.write(key, payload, log_time_ns, publish_time_ns=pub if pub is not None else log_time_ns,
                   type_name=msg.TYPE)

    def flush(self) -> None:
        """Close the current chunk and push it to the file (the data is then safe from a kill)."""
        self._guard(self._writer.flush)
        self._last_flush = time.monotonic()

    def flush_if_due(self) -> bool:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._guard(lambda: (self._writer.finish(), self._file.flush()))
        finally:
            try:
                self._file.close()
            except OSError:
                pass

    def abandon(self) -> None:
        """Close the file without a summary (after a disk error); readers stop at the damage."""
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, exc_type, *_exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()


# --------------------------------------------------------------------------------- reading


@dataclass
class ReadReport:
    """What a tolerant read found: messages read, and the damage (None when the file is whole)."""

    path: str
    messages: int = 0
    complete: bool = False          # the footer was reached (closed cleanly)
    damage: str | None = None       # why reading stopped early
    damage_offset: int | None = None
    namespace: str = ""
    metadata: dict[str, str] | None = None


def _open_checked(path: str | Path):
    """The file opened for reading; LogError when it is missing or not MCAP."""
    p = Path(path)
    if not p.is_file():
        raise LogError(f"'{p}': no such file (give an MCAP log written by `lasernav record`)")
    f = open(p, "rb")
    head = f.read(8)
    if head[:5] != b"\x89MCAP":
        f.close()
        raise LogError(f"'{p}': not an MCAP file (starts with {head[:8]!r}); record one with `lasernav record`")
    f.seek(0)
    return f


def iter_log(path: str | Path, *, keys: Iterable[str] | None = None, report: ReadReport | None = None,
             warn: Callable[[str], None] | None = None) -> Iterator[LogMessage]:
    """Every message of a lasernav MCAP log in file order (receive order), optionally only ``keys``.

    Tolerant: on a truncated or corrupted file, yields what precedes the damage, then calls
    ``warn`` (default: a log warning) once with where and why it stopped; ``report`` is filled
    in. Raises :class:`LogError` only when the file is missing or is not MCAP at all.
    """
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    warn = warn or log.warning
    report = report if report is not None else ReadReport(str(path))
    report.path = str(path)
    wanted = set(keys) if keys else None
    f = _open_checked(path)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    try:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=MAX_RECORD_BYTES)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as exc:  # EndOfFile, CRC mismatch, bad zstd, garbage lengths, bad utf-8 ...
                report.damage_offset = f.tell()
                report.damage = _describe_damage(exc)
                warn(f"'{path}': {report.damage} at byte {report.damage_offset} of "
                     f"{Path(path).stat().st_size}; read the {report.messages} messages before it")
                break
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (wanted is not None and ch[0] not in wanted):
                    continue
                report.messages += 1
                yield LogMessage(ch[0], rec.log_time, rec.publish_time, ch[1], bytes(rec.data))
            elif isinstance(rec, Schema):
                name = rec.name[len(SCHEMA_PREFIX):] if rec.name.startswith(SCHEMA_PREFIX) else ""
                schemas[rec.id] = name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                report.namespace = report.namespace or rec.metadata.get("namespace", "")
            elif isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                report.metadata = dict(rec.metadata)
                report.namespace = report.metadata.get("namespace", report.namespace)
            elif isinstance(rec, Footer):
                report.complete = True
    finally:
        f.close()


def _describe_damage(exc: Exception) -> str:
    from mcap.exceptions import EndOfFile

    name = type(exc).__name__
    if isinstance(exc, (EndOfFile, EOFError)) or (isinstance(exc, struct.error)):
        return "file ends early (not closed cleanly: the recorder was killed, or a power cut)"
    if "CRC" in name or "crc" in str(exc).lower():
        return f"corrupted data (checksum mismatch: {exc})"
    return f"corrupted data ({name}: {exc})"


def read_all(path: str | Path, **kwargs: Any) -> tuple[list[LogMessage], ReadReport]:
    """All messages (list) and the read report."""
    report = ReadReport(str(path))
    msgs = list(iter_log(path, report=report, **kwargs))
    return msgs, report


@dataclass
class KeyStats:
    key: str
    type_name: str
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class LogSummary:
    """``lasernav info``: what a log holds (like ``ros2 bag info``)."""

    path: str
    file_bytes: int
    report: ReadReport
    keys: dict[str, KeyStats]

    @property
    def messages(self) -> int:
        return sum(k.count for k in self.keys.values())

    @property
    def start_ns(self) -> int:
        return min((k.first_ns for k in self.keys.values()), default=0)

    @property
    def end_ns(self) -> int:
        return max((k.last_ns for k in self.keys.values()), default=0)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9 if self.keys else 0.0


def summarize(path: str | Path, warn: Callable[[str], None] | None = None) -> LogSummary:
    """Per-key counts, bytes, rates and the time span (reads the whole file: tolerant)."""
    report = ReadReport(str(path))
    stats: dict[str, KeyStats] = {}
    for m in iter_log(path, report=report, warn=warn):
        s = stats.get(m.key)
        if s is None:
            s = stats[m.key] = KeyStats(m.key, m.type_name, first_ns=m.log_time_ns, last_ns=m.log_time_ns)
        s.count += 1
        s.bytes += len(m.payload)
        s.first_ns = min(s.first_ns, m.log_time_ns)
        s.last_ns = max(s.last_ns, m.log_time_ns)
    return LogSummary(str(path), Path(path).stat().st_size, report, stats)


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} GiB"


def format_summary(s: LogSummary) -> str:
    """The text ``lasernav info`` prints."""
    r = s.report
    start = _dt.datetime.fromtimestamp(s.start_ns * 1e-9, _dt.timezone.utc) if s.keys else None
    lines = [f"Files:             {s.path}",
             f"Bag size:          {human_bytes(s.file_bytes)}",
             f"Storage id:        mcap (profile {PROFILE}, source {(r.metadata or {}).get('source', '?')})",
             f"Namespace:         {r.namespace or '?'}",
             f"Duration:          {s.duration_s:.3f} s",
             f"Start:             {start.isoformat(timespec='milliseconds') if start else '-'}",
             f"Messages:          {s.messages}",
             f"Closed cleanly:    {'yes' if r.complete else 'NO - ' + (r.damage or 'no footer')}"]
    extra = {k: v for k, v in (r.metadata or {}).items() if k not in ("namespace", "source")}
    if extra:
        lines.append("Metadata:          " + ", ".join(f"{k}={v}" for k, v in sorted(extra.items())))
    width = max([len(k) for k in s.keys] + [3])
    lines.append(f"{'key':<{width}}  {'type':<14} {'count':>7} {'rate Hz':>8} {'bytes':>10}")
    for k in sorted(s.keys):
        st = s.keys[k]
        lines.append(f"{k:<{width}}  {st.type_name or '(raw)':<14} {st.count:>7} {st.rate_hz:>8.2f} "
                     f"{human_bytes(st.bytes):>10}")
    return "\n".join(lines)


def summary_json(s: LogSummary) -> dict[str, Any]:
    return {"path": s.path, "file_bytes": s.file_bytes, "duration_s": round(s.duration_s, 6),
            "start_ns": s.start_ns, "messages": s.messages, "complete": s.report.complete,
            "damage": s.report.damage, "namespace": s.report.namespace,
            "keys": {k: {"type": v.type_name, "count": v.count, "rate_hz": round(v.rate_hz, 4), "bytes": v.bytes}
                     for k, v in sorted(s.keys.items())}}

