"""Wire helpers shared by every message: msgpack maps, typed field checks, numpy arrays as bin.

Every payload is a msgpack map with short string keys and a schema version ``v``.
Numeric arrays travel as little-endian bytes (msgpack ``bin``) of a stated dtype.
Decoding validates and raises :class:`SchemaError` naming the key and the field.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 8 * 1024 * 1024
"""Largest payload any message may have [bytes]; bigger ones are refused before unpacking (the
largest real message, an uncompressed 2000 x 2000 cell map, is 4 MB). The bus drops larger
samples before copying them, and Zenoh's low-pass filter drops them on every link
(services/bus.py)."""


class SchemaError(ValueError):
    """A payload does not match its message schema."""


def where(key: str, field: str | None = None) -> str:
    """Human-readable location of a problem: ``'robot/scan' field 'stamp'``."""
    place = f"key '{key}'" if key else "message"
    return f"{place} field '{field}'" if field else place


def pack(msg_type: str, fields: dict[str, Any]) -> bytes:
    """Encode one message map (adds ``v`` and ``t``, the message type name)."""
    body = {"v": SCHEMA_VERSION, "t": msg_type}
    body.update(fields)
    return msgpack.packb(body, use_bin_type=True)


def unpack(payload: bytes | bytearray | memoryview, key: str, msg_type: str, *, require_version: bool = True) -> dict[str, Any]:
    """Decode a msgpack map and check its schema version (``v`` may be absent when not required)."""
    if isinstance(payload, memoryview):
        payload = payload.tobytes()
    if not isinstance(payload, (bytes, bytearray)):
        raise SchemaError(f"{where(key)}: payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise SchemaError(f"{where(key)}: {len(payload)}-byte payload is larger than the {MAX_PAYLOAD_BYTES} allowed")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise SchemaError(f"{where(key)}: not a msgpack {msg_type} ({type(exc).__name__}: {exc})") from exc
    if not isinstance(body, dict):
        raise SchemaError(f"{where(key)}: {msg_type} must be a msgpack map, got {type(body).__name__}")
    version = body.get("v", None if require_version else SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise SchemaError(f"{where(key, 'v')}: schema version {version!r} unsupported (expected {SCHEMA_VERSION})")
    kind = body.get("t", msg_type)
    if kind != msg_type:
        raise SchemaError(f"{where(key, 't')}: got a {kind!r} message where a {msg_type} was expected")
    return body


def req(body: dict[str, Any], name: str, key: str) -> Any:
    if name not in body:
        raise SchemaError(f"{where(key, name)}: missing")
    return body[name]


def as_float(value: Any, name: str, key: str, *, finite: bool = True) -> float:
    """A number (int or float, not bool); finite unless told otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SchemaError(f"{where(key, name)}: must be a number, got {type(value).__name__}")
    value = float(value)
    if finite and not math.isfinite(value):
        raise SchemaError(f"{where(key, name)}: must be finite, got {value}")
    return value


def get_float(body: dict[str, Any], name: str, key: str, default: float | None = None) -> float:
    if name not in body and default is not None:
        return default
    return as_float(req(body, name, key), name, key)


def get_opt_float(body: dict[str, Any], name: str, key: str) -> float | None:
    value = body.get(name)
    return None if value is None else as_float(value, name, key)


def get_int(body: dict[str, Any], name: str, key: str, default: int | None = None, *, minimum: int | None = None) -> int:
    if name not in body and default is not None:
        return default
    value = req(body, name, key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise SchemaError(f"{where(key, name)}: must be an integer, got {type(value).__name__}")
    if minimum is not None and value < minimum:
        raise SchemaError(f"{where(key, name)}: must be >= {minimum}, got {value}")
    return value


def get_str(body: dict[str, Any], name: str, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
    if name not in body and default is not None:
        return default
    value = req(body, name, key)
    if not isinstance(value, str):
        raise SchemaError(f"{where(key, name)}: must be a string, got {type(value).__name__}")
    if choices is not None and value not in choices:
        raise SchemaError(f"{where(key, name)}: {value!r} is not one of {', '.join(choices)}")
    return value


def array_to_bin(array: np.ndarray, dtype: str) -> bytes:
    """Little-endian bytes of ``array`` cast to ``dtype`` (e.g. ``'<u2'``)."""
    return np.ascontiguousarray(array, dtype=np.dtype(dtype)).tobytes()


def get_array(body: dict[str, Any], name: str, key: str, dtype: str, count: int | None = None) -> np.ndarray:
    """A read-only numpy view over a ``bin`` field; checks the element count."""
    value = req(body, name, key)
    if not isinstance(value, (bytes, bytearray)):
        raise SchemaError(f"{where(key, name)}: must be binary ({dtype}), got {type(value).__name__}")
    dt = np.dtype(dtype)
    if len(value) % dt.itemsize:
        raise SchemaError(f"{where(key, name)}: {len(value)} bytes is not a whole number of {dt.itemsize}-byte items")
    array = np.frombuffer(bytes(value), dtype=dt)
    if count is not None and array.size != count:
        raise SchemaError(f"{where(key, name)}: has {array.size} items, expected {count}")
    return array


def check_finite_array(array: np.ndarray, name: str, key: str) -> None:
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise SchemaError(f"{where(key, name)}: contains NaN or inf")
