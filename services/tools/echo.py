"""``lasernav echo KEY``: print the messages on a key as JSON lines (like ``ros2 topic echo``).

Each line is the decoded message (``schemas.to_jsonable``: arrays as lists); payloads that
are no lasernav message print as generic msgpack/JSON, or ``{"len": N, "hex": ...}``.
A latched key (map, path, nav/status, ...) prints its last sample at once.

    lasernav echo pose                      # {ns}/pose, until Ctrl-C
    lasernav echo map --once --no-arrays    # the latched map's header
    lasernav echo '**' --show-key           # everything under the namespace
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import sys
import threading
import time
from typing import Any

from schemas import keys
from services import runtime
from services.tools.common import KeyArgumentError, full_key, open_tool_bus, positive_float, positive_int
from services.tools.zenoh_cli_codec import payload_to_jsonable, to_json_line

log = logging.getLogger("lasernav.echo")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", help="key under the namespace (pose, scan, nav/status, '**'), or /absolute/key")
    parser.add_argument("--once", action="store_true", help="print one message and exit (same as --count 1)")
    parser.add_argument("--count", type=positive_int, default=None, help="exit after N messages")
    parser.add_argument("--timeout-s", type=positive_float, default=None,
                        help="give up after this long without the wanted messages, exit 1 [s]")
    parser.add_argument("--show-key", action="store_true",
                        help='print {"key": ..., "type": ..., "value": ...} per line instead of the bare message')
    parser.add_argument("--no-arrays", action="store_true",
                        help="replace lists longer than 16 items by '<N items>' (like ros2 --no-arr)")
    parser.add_argument("--no-latched", action="store_true",
                        help="do not ask latched producers for their last sample on start")


def shorten_arrays(value: Any, limit: int = 16) -> Any:
    """Lists longer than ``limit`` -> ``'<N items>'``, recursively."""
    if isinstance(value, dict):
        return {k: shorten_arrays(v, limit) for k, v in value.items()}
    if isinstance(value, list):
        if len(value) > limit:
            return f"<{len(value)} items>"
        return [shorten_arrays(v, limit) for v in value]
    return value


def format_line(key: str, payload: bytes, *, show_key: bool = False, no_arrays: bool = False) -> str:
    """One output line for one sample."""
    value, kind = payload_to_jsonable(key, payload)
    if no_arrays:
        value = shorten_arrays(value)
    if show_key:
        return to_json_line({"key": key, "type": kind, "value": value})
    return to_json_line(value)


def run(args: argparse.Namespace) -> int:
    try:
        key = full_key(args.namespace, args.key)
    except KeyArgumentError as exc:
        sys.stderr.write(f"lasernav echo: {exc}\n")
        return 2
    wanted = 1 if args.once else args.count
    stop = runtime.stop_event()
    samples: queue.Queue[tuple[str, bytes]] = queue.Queue()

    with open_tool_bus(args, "echo", stop) as bus:
        def on_sample(sample: Any) -> None:
            samples.put((str(sample.key_expr), sample.payload.to_bytes()))

        try:
            subscriber = bus.session.declare_subscriber(key, on_sample)
        except Exception as exc:  # zenoh.ZError: invalid key expression
            sys.stderr.write(f"lasernav echo: cannot subscribe to '{key}': {exc}\n")
            return 2
        if not args.no_latched:
            threading.Thread(target=_fetch_latched, args=(bus, key, samples), daemon=True).start()

        printed = 0
        deadline = time.monotonic() + args.timeout_s if args.timeout_s else None
        try:
            while not stop.is_set() and (wanted is None or printed < wanted):
                wait = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                if wait <= 0:
                    sys.stderr.write(f"lasernav echo: {printed} message(s) on '{key}' within {args.timeout_s} s\n")
                    return 1
                try:
                    sample_key, payload = samples.get(timeout=wait)
                except queue.Empty:
                    continue
                sys.stdout.write(format_line(sample_key, payload, show_key=args.show_key,
                                             no_arrays=args.no_arrays) + "\n")
                sys.stdout.flush()
                printed += 1
        except BrokenPipeError:  # `lasernav echo pose | head -1`: quiet exit, no flush error at shutdown
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        finally:
            subscriber.undeclare()
    return 0


def latched_keys_matching(namespace: str, key: str) -> list[str]:
    """The latched keys (schemas.keys.LATCHED_KEYS) that ``key`` covers; only these are queried,
    so echo never triggers another queryable (``slam/save``, ``*/config``)."""
    import zenoh

    wanted = zenoh.KeyExpr(key)
    return [f"{namespace}/{name}" for name in keys.LATCHED_KEYS
            if wanted.intersects(zenoh.KeyExpr(f"{namespace}/{name}"))]


def _fetch_latched(bus: Any, key: str, samples: "queue.Queue[tuple[str, bytes]]") -> None:
    """Queue the last sample of each latched producer on ``key`` (map, path, nav/status ...)."""
    for latched in latched_keys_matching(bus.namespace, key):
        try:
            for reply in bus.session.get(latched, timeout=1.0):
                if reply.ok is not None:
                    samples.put((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        except Exception as exc:  # session closing while the get runs
            log.debug("latched get on %s: %s", latched, exc)
            return
