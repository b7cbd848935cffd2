"""``lasernav play run.mcap``: republish a recorded log on the bus (``ros2 bag play``).

    lasernav play run.mcap                      # original timing
    lasernav play run.mcap --rate 2 --loop      # twice as fast, forever
    lasernav play run.mcap --keys scan --rate 0 # scans only, as fast as SLAM keeps up
    lasernav play run.mcap --start 10 --end 40  # seconds from the start of the recording

Payloads are published unchanged on ``{ns}/{key}`` (``--namespace`` of this command, not the
one recorded), spaced by their receive times divided by ``--rate``. ``--loop``: pass k (0, 1, ...)
shifts every message's top-level ``stamp`` by k x D (``loop_period_s``: the played span plus one
mean message interval), so stamps keep increasing across passes (SLAM and other consumers
reject time going backwards); the first pass is unchanged, pacing follows the shifted times. Latched keys (map, path,
nav/status, ...) are also served to late joiners' ``get``. ``--rate 0``: lockstep: after each
scan, wait until a consumer publishes a pose with that scan's stamp (``--ack-key``, SLAM's
``pose``) or ``--ack-timeout-s`` passes; when nobody subscribes to the scans, play as fast as possible.
A progress bar on stderr shows the playback position.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time

log = logging.getLogger("lasernav.play")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap", help="a log written by `lasernav record` or an import")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="speed factor of the original timing; 0 = lockstep, as fast as consumers keep up")
    parser.add_argument("--loop", action="store_true",
                        help="start again at the end (until Ctrl-C); pass k's stamps are shifted by k x the played "
                             "span (+ one mean message interval), so they keep increasing")
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds [s]")
    parser.add_argument("--end", type=float, default=None, metavar="S", help="stop S seconds after the log's start [s]")
    parser.add_argument("--keys", nargs="+", default=None, metavar="KEY",
                        help="only these keys (relative, e.g. scan sim/truth); default: every recorded key")
    parser.add_argument("--ack-key", default="pose", help="--rate 0: the key whose message acknowledges a scan")
    parser.add_argument("--ack-timeout-s", type=float, default=5.0,
                        help="--rate 0: give up waiting for one scan's acknowledgement after this long [s]")
    parser.add_argument("--wait-subscribers-s", type=float, default=0.5,
                        help="pause after declaring the publishers, so subscribers' routes are in place [s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


class Acks:
    """Stamps of the acknowledgements (poses) seen on the ack key."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.stamps: set[float] = set()
        self.any = False

    def on_ack(self, pose) -> None:
        with self.cond:
            self.stamps.add(round(float(pose.stamp), 6))
            self.any = True
            self.cond.notify_all()

    def wait(self, stamp: float, timeout_s: float, stop: threading.Event) -> bool:
        key = round(float(stamp), 6)
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while key not in self.stamps:
                left = deadline - time.monotonic()
                if left <= 0 or stop.is_set():
                    return False
                self.cond.wait(min(left, 0.1))
            self.stamps.discard(key)
            return True


def select(messages, start_s: float, end_s: float | None):
    """Messages whose receive time is within [start, end] seconds of the log's first message."""
    if not messages:
        return []
    t0 = min(m.log_time_ns for m in messages)
    lo = t0 + int(start_s * 1e9)
    hi = t0 + int(end_s * 1e9) if end_s is not None else None
    return [m for m in messages if m.log_time_ns >= lo and (hi is None or m.log_time_ns <= hi)]


def loop_period_s(messages) -> float:
    """D of ``--loop`` [s]: pass k's stamps are shifted by k x D. D = the played span (the larger of
    the receive-time and the stamp spans) + the mean interval between messages, so pass k + 1's
    first stamp of a key comes after pass k's last one, about one interval later."""
    from services.logs.mcap_io import peek

    if not messages:
        return 0.0
    t = [m.log_time_ns for m in messages]
    log_span = (max(t) - min(t)) * 1e-9
    stamps = [st for st in (peek(m.payload)[1] for m in messages) if st is not None and st > 0]
    stamp_span = max(stamps) - min(stamps) if stamps else 0.0
    span = max(log_span, stamp_span)
    gap = span / (len(messages) - 1) if len(messages) > 1 and span > 0 else 1.0
    return span + gap


def shift_stamp(payload: bytes, offset_s: float) -> bytes:
    """The payload with its top-level ``stamp`` (a positive number, msgpack map) + offset_s; anything
    else (no stamp, stamp 0 = none, not msgpack) unchanged."""
    import msgpack

    if offset_s == 0:
        return payload
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # not msgpack (e.g. a JSON goal): nothing to shift
        return payload
    if not isinstance(body, dict):
        return payload
    st = body.get("stamp")
    if not isinstance(st, (int, float)) or isinstance(st, bool) or not st > 0:
        return payload
    body["stamp"] = float(st) + offset_s
    return msgpack.packb(body, use_bin_type=True)


def run(args: argparse.Namespace) -> int:
    from schemas import Pose, keys
    from services.logs.mcap_io import LogError, peek, read_all
    from services.logs.progress import Progress
    from services.runtime import stop_event
    from services.tools.common import open_tool_bus

    if args.rate < 0 or args.start < 0 or (args.end is not None and args.end <= args.start):
        sys.stderr.write("lasernav play: --rate must be >= 0, --start >= 0 and --end > --start\n")
        return EXIT_USAGE
    try:
        messages, report = read_all(args.file, keys=args.keys)
    except LogError as exc:
        sys.stderr.write(f"lasernav play: {exc}\n")
        return 1
    messages = select(messages, args.start, args.end)
    if not messages:
        sys.stderr.write(f"lasernav play: '{args.file}' has no messages"
                         f"{' on ' + ', '.join(args.keys) if args.keys else ''} in the chosen span\n")
        return 1
    messages.sort(key=lambda m: m.log_time_ns)   # stable: file order among equal times
    t_first, t_last = messages[0].log_time_ns, messages[-1].log_time_ns
    span_s = (t_last - t_first) * 1e-9
    stop = stop_event()
    lockstep = args.rate == 0
    acks = Acks()
    waiting = lockstep
    sent = 0
    progress = Progress(f"play {args.file}", enabled=not args.no_progress)
    with open_tool_bus(args, "play", stop) as bus:
        latched = {name: bus.latched(name) for name in {m.key for m in messages} if name in keys.LATCHED_KEYS}
        probe = None
        if lockstep:
            bus.subscribe(args.ack_key, Pose, acks.on_ack)
            # is anyone listening to the scans? (Zenoh matching status of a scan publisher)
            probe = bus.session.declare_publisher(bus.key(keys.SCAN))
            deadline = time.monotonic() + args.ack_timeout_s
            while not probe.matching_status.matching and time.monotonic() < deadline and not stop.is_set():
                stop.wait(0.05)
            if not probe.matching_status.matching:
                log.warning("nobody subscribes to '%s': --rate 0 has no consumer to wait for; playing as fast as "
                            "possible", bus.key(keys.SCAN))
                waiting = False
        stop.wait(args.wait_subscribers_s)
        log.info("playing %d messages (%.1f s) from %s at %s", len(messages), span_s, args.file,
                 "lockstep (--rate 0)" if lockstep else f"rate {args.rate:g}")
        period = loop_period_s(messages) if args.loop else 0.0
        wall0 = time.monotonic()
        passes = 0
        while not stop.is_set():
            offset = passes * period          # --loop: pass k's stamps shifted by k x D
            for m in messages:
                if stop.is_set():
                    break
                if not lockstep:
                    due = wall0 + (offset + (m.log_time_ns - t_first) * 1e-9) / args.rate
                    delay = due - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                payload = shift_stamp(m.payload, offset)
                if m.key in latched:
                    latched[m.key].put(payload)
                else:
                    bus.publish(m.key, payload)
                sent += 1
                if waiting and m.key == keys.SCAN:
                    stamp = peek(payload)[1]
                    if stamp is not None and not acks.wait(stamp, args.ack_timeout_s, stop):
                        if not acks.any and not probe.matching_status.matching:
                            log.warning("nothing answered on '%s' within %.1f s and nobody subscribes to the "
                                        "scans: playing on without waiting", bus.key(args.ack_key), args.ack_timeout_s)
                            waiting = False
                        else:   # a skipped (unusable) scan, or the first ack raced our subscription
                            bus.bad.warning("ack", f"scan stamped {stamp:.3f} not acknowledged on "
                                                   f"'{bus.key(args.ack_key)}' within {args.ack_timeout_s:g} s")
                pos = (m.log_time_ns - t_first) * 1e-9
                progress.update(pos, span_s, f"{pos:7.1f}/{span_s:.1f} s  {sent} msgs")
            if not args.loop:
                break
            passes += 1
        progress.close(span_s if not stop.is_set() else 0.0, span_s, f"{sent} msgs sent")
    if report.damage:
        log.warning("the log was damaged: played the %d messages before the damage", report.messages)
    print(f"played {sent} messages from {args.file}", flush=True)
    return 0
