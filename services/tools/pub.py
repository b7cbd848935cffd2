"""``lasernav pub KEY JSON``: put one message (or a stream) on any key (like ``ros2 topic pub``).

For a key that carries a lasernav message (goal, cmd_vel, initialpose, ...) the JSON object
is that message's fields, validated exactly as its consumer will decode it and sent as
msgpack; ``stamp`` defaults to now. Any other key gets the JSON value packed as msgpack,
or with ``--raw`` the text's UTF-8 bytes as they are.

    lasernav pub goal '{"x": 2.0, "y": 1.5}'
    lasernav pub cmd_vel '{"vx": 0.2, "source": "teleop"}' --rate-hz 10 --duration-s 3
    lasernav pub goal/cancel '{}'
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import zenoh

from services import runtime
from services.tools.common import KeyArgumentError, full_key, open_tool_bus, positive_float, positive_int
from services.tools.zenoh_cli_codec import CodecError, encode_value, message_class_for_key

log = logging.getLogger("lasernav.pub")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", help="key under the namespace (goal, cmd_vel, goal/cancel), or /absolute/key")
    parser.add_argument("value", help="JSON: the message's fields for a lasernav key, any JSON value otherwise")
    parser.add_argument("--raw", action="store_true", help="send the value's UTF-8 bytes as they are")
    parser.add_argument("--rate-hz", type=positive_float, default=None,
                        help="repeat at this rate until Ctrl-C, --count or --duration-s [Hz]")
    parser.add_argument("--count", type=positive_int, default=None, help="with --rate-hz: stop after N messages")
    parser.add_argument("--duration-s", type=positive_float, default=None, help="with --rate-hz: stop after [s]")
    parser.add_argument("--wait-subscribers-s", type=float, default=0.5,
                        help="pause after connecting so the router has our declarations before the first put [s]")


def _with_stamp(key: str, value: str) -> str:
    """A message value without ``stamp`` gets the current epoch time (most consumers need one)."""
    cls = message_class_for_key(key)
    try:
        obj = json.loads(value)
    except ValueError:
        return value
    if cls is not None and isinstance(obj, dict) and "stamp" not in obj and "stamp" in getattr(
            cls, "__dataclass_fields__", {}):
        obj["stamp"] = time.time()
        return json.dumps(obj)
    return value


def payload_for(key: str, value: str, raw: bool) -> bytes:
    """The bytes ``pub`` puts on ``key`` (CodecError with one line when the value does not fit)."""
    if raw:
        return value.encode("utf-8")
    return encode_value(key, _with_stamp(key, value))


def run(args: argparse.Namespace) -> int:
    stop = runtime.stop_event()
    try:
        key = full_key(args.namespace, args.key)
        if "*" in key:
            raise KeyArgumentError(f"key '{args.key}': cannot publish on a wildcard")
        payload = payload_for(key, args.value, args.raw)
    except (KeyArgumentError, CodecError) as exc:
        sys.stderr.write(f"lasernav pub: {exc}\n")
        return EXIT_USAGE
    with open_tool_bus(args, "pub", stop) as bus:
        publisher = bus.session.declare_publisher(key)
        stop.wait(max(0.0, args.wait_subscribers_s))
        sent = 0
        started = time.monotonic()
        period = 1.0 / args.rate_hz if args.rate_hz else None
        while not stop.is_set():
            if sent and not args.raw:  # a fresh stamp per message of a stream
                payload = payload_for(key, args.value, args.raw)
            sent += 1
            publisher.put(payload, source_info=zenoh.SourceInfo(publisher.id, sent))  # as Bus.publish does
            if period is None or (args.count and sent >= args.count) or (
                    args.duration_s and time.monotonic() - started >= args.duration_s):
                break
            stop.wait(max(0.0, started + sent * period - time.monotonic()))
        publisher.undeclare()
    print(f"published {sent} message(s) on {key}", flush=True)
    return 0
