"""``lasernav record -o run.mcap [KEY ...]``: every sample on the bus into an MCAP log (``ros2 bag record``).

    lasernav record -o run.mcap                  # every key of the namespace
    lasernav record -o scans.mcap scan sim/truth # only these keys (relative; wildcards allowed)
    lasernav record -o run.mcap --duration-s 60

Each sample is written with its key, its receive time (MCAP log_time) and the producer's stamp
(publish_time), payload bytes untouched (msgpack), one schema per message type
(services/logs/mcap_io.py). Latched keys (map, path, nav/status, ...) are asked for their last
sample at start, so a recording begun late still has the map. Chunks are closed every
``--flush-s`` (1 s): a kill -9 loses at most that. A live line on stderr shows messages,
bytes and the rate. Ctrl-C (SIGINT) or SIGTERM closes the file cleanly (summary written).
A path that cannot be created or a disk that fills up is one error line, exit 1; what was
recorded before stays readable.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time

log = logging.getLogger("lasernav.record")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("keys", nargs="*", metavar="KEY",
                        help="keys to record, relative to the namespace (scan, pose, 'sim/*'); default: every key")
    parser.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="the MCAP file to write")
    parser.add_argument("--duration-s", type=float, default=0.0, help="stop after this long, 0 = until Ctrl-C [s]")
    parser.add_argument("--flush-s", type=float, default=1.0,
                        help="close a chunk at least this often: the most a kill can lose [s]")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression")
    parser.add_argument("--no-latched", action="store_true", help="do not ask latched keys for their last sample")
    parser.add_argument("--foxglove", metavar="VIEW.mcap", default=None,
                        help="also write a Foxglove view of the recording there when it ends "
                             "(same as `lasernav export foxglove`)")
    parser.add_argument("--overwrite", action="store_true", help="replace FILE.mcap if it exists")
    parser.add_argument("--quiet", action="store_true", help="no live status line")


def latched_to_query(patterns: list[str]) -> list[str]:
    """Latched keys (schemas.keys.LATCHED_KEYS) that the recorded key patterns cover."""
    import zenoh

    from schemas import keys

    out = []
    for name in (*keys.LATCHED_KEYS, "sim/map"):   # sim/map: the simulator's true map, latched
        ke = zenoh.KeyExpr(name)
        if any(zenoh.KeyExpr(p).intersects(ke) for p in patterns):
            out.append(name)
    return out


class Recorder:
    """Bus samples -> LogWriter, under one lock; a disk error stops the recording."""

    def __init__(self, writer, namespace: str, stop: threading.Event) -> None:
        self.writer = writer
        self.prefix = namespace + "/"
        self.stop = stop
        self.lock = threading.Lock()
        self.error: Exception | None = None

    def on_sample(self, full_key: str, payload: bytes) -> None:
        from services.logs.mcap_io import LogError

        now = time.time_ns()
        key = full_key[len(self.prefix):] if full_key.startswith(self.prefix) else full_key
        with self.lock:
            if self.error is not None:
                return
            try:
                self.writer.write(key, payload, now)
            except LogError as exc:
                self.error = exc
                self.stop.set()

    def flush_if_due(self) -> None:
        from services.logs.mcap_io import LogError

        with self.lock:
            if self.error is not None:
                return
            try:
                self.writer.flush_if_due()
            except LogError as exc:
                self.error = exc
                self.stop.set()


def _status_line(w, t0: float) -> str:
    from services.logs.mcap_io import human_bytes

    el = time.monotonic() - t0
    return (f"recording {w.path}: {w.messages} msgs, {human_bytes(w.bytes)}, "
            f"{w.messages / el if el > 0 else 0.0:.1f} msg/s, {len(w._channels)} keys, {el:.0f} s")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from services.logs.mcap_io import LogError, LogWriter
    from services.runtime import stop_event
    from services.tools.common import open_tool_bus

    patterns = args.keys or ["**"]
    for p in patterns:
        try:
            zenoh.KeyExpr(p)
            ok = not p.startswith("/")
        except Exception:  # zenoh.ZError: not a key expression
            ok = False
        if not ok:
            sys.stderr.write(f"lasernav record: key {p!r}: give keys relative to the namespace, "
                             f"e.g. scan, sim/truth or 'sim/*'\n")
            return EXIT_USAGE
    if args.flush_s <= 0 or args.duration_s < 0:
        sys.stderr.write("lasernav record: --flush-s must be > 0 and --duration-s >= 0\n")
        return EXIT_USAGE
    if os.path.isfile(args.output) and not args.overwrite:
        sys.stderr.write(f"lasernav record: '{args.output}' exists; add --overwrite or choose another name\n")
        return EXIT_USAGE
    try:
        writer = LogWriter(args.output, args.namespace, source="record", flush_interval_s=args.flush_s,
                           compression=args.compression, metadata={"keys": " ".join(patterns)})
    except LogError as exc:
        sys.stderr.write(f"lasernav record: {exc}\n")
        return 1
    stop = stop_event()
    recorder = Recorder(writer, args.namespace, stop)
    tty = sys.stderr.isatty() and not args.quiet
    t0 = time.monotonic()
    try:
        with open_tool_bus(args, "record", stop) as bus:
            for p in patterns:
                bus.subscribe_samples(p, recorder.on_sample)
            if not args.no_latched:
                for name in latched_to_query(patterns):
                    for payload in bus.get(name, timeout_s=0.5):
                        recorder.on_sample(bus.key(name), payload)
            log.info("recording %s under '%s/' into %s", ", ".join(patterns), args.namespace, args.output)
            t0 = time.monotonic()
            last_line = 0.0
            while not stop.wait(0.1):
                recorder.flush_if_due()
                now = time.monotonic()
                if args.duration_s and now - t0 >= args.duration_s:
                    break
                if not args.quiet and now - last_line >= (0.5 if tty else 10.0):
                    last_line = now
                    line = _status_line(writer, t0)
                    sys.stderr.write(("\r" + line + "   ") if tty else line + "\n")
                    sys.stderr.flush()
            # the bus closes here: no sample arrives after this block
    finally:
        if tty:
            sys.stderr.write("\n")
        with recorder.lock:
            if recorder.error is None:
                try:
                    writer.close()
                except LogError as exc:
                    recorder.error = exc
            if recorder.error is not None:
                writer.abandon()
    if recorder.error is not None:
        sys.stderr.write(f"lasernav record: {recorder.error}\n")
        return 1
    print(_status_line(writer, t0).replace("recording", "recorded", 1), flush=True)
    if args.foxglove:
        from services.logs.foxglove_convert import export_foxglove

        counts = export_foxglove(args.output, args.foxglove)
        print(f"foxglove view: {args.foxglove} ({sum(counts.values())} messages)")
    return 0
