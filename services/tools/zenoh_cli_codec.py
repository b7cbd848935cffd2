"""msgpack codec for the ``zenoh`` command-line tool (PyPI ``zenoh-cli``) and for ``lasernav echo``.

zenoh-cli loads codecs from the entry-point groups ``zenoh_cli.codecs.encoders`` and
``zenoh_cli.codecs.decoders`` (pyproject.toml registers both as ``msgpack``):

    encoder(key: str, value: str) -> bytes      # the text given to ``put -v``
    decoder(key: str, payload: bytes) -> str    # one line printed by ``subscribe`` / ``get``

So, with lasernav installed next to zenoh-cli::

    zenoh --mode client --connect tcp/localhost:7447 put -k robot/goal -v '{"x": 2.0, "y": 1.5}' --encoder msgpack
    zenoh --mode client --connect tcp/localhost:7447 subscribe -k robot/pose --decoder msgpack

The message type comes from the payload's own type tag ``t`` or, failing that, from the
key's last components (``robot/nav/status`` -> NavStatus, see ``schemas.MESSAGE_FOR_KEY``).
Anything else msgpack is shown generically; non-msgpack bytes as ``{"len", "hex"}``.
Pure: imports schemas and msgpack, never zenoh.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import typing
from typing import Any

import msgpack
import numpy as np

from schemas import ALL_MESSAGES, MESSAGE_FOR_KEY, Message, SchemaError

MESSAGE_FOR_TYPE: dict[str, type[Message]] = {cls.TYPE: cls for cls in ALL_MESSAGES}
HEX_LIMIT_BYTES = 256  # raw payloads longer than this are shown truncated


class CodecError(ValueError):
    """A value cannot be encoded for, or decoded from, a lasernav key."""


def message_class_for_key(key: str) -> type[Message] | None:
    """The message class a key carries, matching its longest known suffix (``*/nav/status``)."""
    parts = [p for p in str(key).split("/") if p]
    for start in range(len(parts)):
        cls = MESSAGE_FOR_KEY.get("/".join(parts[start:]))
        if cls is not None:
            return cls
    return None


def _plain(value: Any) -> Any:
    """msgpack-decoded value -> JSON-able (bytes as hex strings, non-finite floats as strings)."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value).hex()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def raw_jsonable(payload: bytes) -> dict[str, Any]:
    """``{"len": N, "hex": "..."}`` for bytes that are no message (hex cut at HEX_LIMIT_BYTES)."""
    data = bytes(payload)
    out: dict[str, Any] = {"len": len(data), "hex": data[:HEX_LIMIT_BYTES].hex()}
    if len(data) > HEX_LIMIT_BYTES:
        out["truncated"] = True
    return out


def payload_to_jsonable(key: str, payload: bytes) -> tuple[dict[str, Any] | Any, str]:
    """Decode a payload seen on ``key`` -> (JSON-able value, kind).

    kind is the message type name (``Pose``), ``msgpack`` (valid msgpack, no lasernav message),
    ``json`` (a UTF-8 JSON document) or ``raw`` (``{"len", "hex"}``). Never raises.
    """
    data = bytes(payload)
    body: Any = None
    is_msgpack = False
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=False)
        is_msgpack = True
    except Exception:  # msgpack raises several unrelated types for non-msgpack bytes
        is_msgpack = False
    cls: type[Message] | None = None
    if is_msgpack and isinstance(body, dict) and isinstance(body.get("t"), str):
        cls = MESSAGE_FOR_TYPE.get(body["t"])
    if cls is None:
        cls = message_class_for_key(key)
    if cls is not None:
        try:
            return cls.decode(data, key=str(key)).to_jsonable(), cls.TYPE
        except SchemaError:
            pass  # shown generically below
    # RecursionError: deeply nested input (b"[" * 100000) must not crash echo / status
    if is_msgpack:
        try:
            value = _plain(body)
            json.dumps(value)
            return value, "msgpack"
        except (RecursionError, TypeError, ValueError):
            return raw_jsonable(data), "raw"
    try:
        value = json.loads(data.decode("utf-8"))
        json.dumps(value)
        return value, "json"
    except (UnicodeDecodeError, ValueError, RecursionError):
        return raw_jsonable(data), "raw"


def to_json_line(value: Any) -> str:
    """One compact JSON line (NaN/inf, which JSON lacks, become strings)."""
    try:  # fast path: the C encoder over plain lists (a map is ~10^5 cells)
        return json.dumps(value, separators=(", ", ": "), allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(_plain(value), separators=(", ", ": "), allow_nan=False)


def _build_message(cls: type[Message], obj: dict[str, Any], key: str) -> Message:
    """A message instance from a JSON object of its fields (arrays as lists; stamp defaults to now)."""
    names = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    obj = {k: v for k, v in obj.items() if k not in ("v", "t")}
    unknown = sorted(set(obj) - set(names))
    if unknown:
        raise CodecError(f"key '{key}': {cls.TYPE} has no field(s) {', '.join(unknown)} "
                         f"(fields: {', '.join(names)})")
    if "stamp" in names and "stamp" not in obj and cls.TYPE != "Goal":
        obj["stamp"] = time.time()
    required = [n for n, f in names.items()
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]  # type: ignore[misc]
    missing = [n for n in required if n not in obj]
    if missing:
        raise CodecError(f"key '{key}': {cls.TYPE} is missing field(s) {', '.join(missing)} "
                         f"(got {', '.join(sorted(obj)) or 'none'})")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in obj.items():
        if hints.get(name) is np.ndarray:
            value = np.asarray(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise CodecError(f"key '{key}': cannot build a {cls.TYPE} from {sorted(obj)} ({exc})") from exc


def encode_value(key: str, value: str) -> bytes:
    """Text given on a command line -> msgpack payload for ``key``.

    For a key that carries a lasernav message (``robot/goal``), ``value`` is a JSON object of
    that message's fields and the result is the validated message. For other keys
    (``robot/goal/cancel``) a JSON value is packed as is, and non-JSON text as a msgpack string.
    Raises CodecError with a one-line reason.
    """
    try:
        obj: Any = json.loads(value)
        is_json = True
    except ValueError:
        obj, is_json = value, False
    cls = message_class_for_key(key)
    if cls is None:
        return msgpack.packb(obj, use_bin_type=True)
    if not is_json or not isinstance(obj, dict):
        raise CodecError(f"key '{key}' carries {cls.TYPE}: the value must be a JSON object of its fields, "
                         f"e.g. '{{\"x\": 2.0, \"y\": 1.5}}' for a Goal")
    msg = _build_message(cls, obj, key)
    try:
        payload = msg.encode()
        cls.decode(payload, key=key)  # validate exactly as a consumer will
    except (SchemaError, TypeError, ValueError) as exc:
        raise CodecError(f"key '{key}': invalid {cls.TYPE}: {exc}") from exc
    return payload


# ---------------------------------------------------------------- zenoh-cli entry points


def encode_msgpack(key: str, value: str) -> bytes:
    """zenoh-cli encoder ``msgpack``: JSON text -> lasernav msgpack payload.

    A value that does not fit the key is one line on stderr and exit code 2 for a single
    ``put -v``; with ``put --line`` (values read from stdin) zenoh-cli logs it and skips the line.
    """
    try:
        return encode_value(str(key), value)
    except CodecError as exc:
        if "--line" in sys.argv:
            raise
        sys.stderr.write(f"zenoh put --encoder msgpack: {exc}\n")
        raise SystemExit(2) from None


def decode_msgpack(key: str, payload: bytes) -> str:
    """zenoh-cli decoder ``msgpack``: payload -> one JSON line (arrays as lists)."""
    value, _kind = payload_to_jsonable(str(key), payload)
    return to_json_line(value)
