"""`lasernav bench bus`: what the bus costs, every transport measured side by side in one run.

For the real messages (a Twist, an A1M8 Scan of 600 samples, a 400 x 400 OccupancyGrid raw and
zlib) a publisher (this process) sends to a subscriber in its own process, over:

- ``socket``: a plain TCP socket carrying length-prefixed msgpack (the baseline: no bus at all);
- ``socket-relay``: the same through a plain TCP relay process (the router's topology, no bus);
- ``peer-tcp`` / ``peer-udp`` / ``peer-unix``: two Zenoh peers, one listening on a TCP, UDP or
  Unix-socket endpoint, the other connecting to it;
- ``peer-shm``: the same over TCP with Zenoh shared memory (the payload is written into a
  shared-memory buffer; only a handle crosses the socket);
- ``router-tcp``: two Zenoh clients through a real ``lasernav router`` process (the default
  topology of ``lasernav up`` and compose).

Each payload carries its send time (``time.monotonic_ns``, one clock for every process on the
machine), so the subscriber measures one-way latency: ``latency`` messages paced ``--gap-ms``
apart (no queueing), then ``burst`` messages back to back for throughput (Zenoh with
congestion control BLOCK, so nothing is dropped on purpose; UDP may still lose some). Every
case runs at once: the paced messages go round-robin over them, so load changes hit all
alike. ``--variants`` adds Zenoh's latency settings (express, lowlatency, ... and the stack's
own config), each one more set of cases measured in the same rounds. The
publisher's CPU time per message (``put`` only, the payload already encoded) is the cost a
Raspberry Pi pays per scan. Then msgpack (our schemas), JSON and raw numpy bytes are compared
for encode + decode of each message in this process. A table, then one JSON line.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import platform
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import zlib

import numpy as np

CASES = ("socket", "socket-relay", "peer-tcp", "peer-udp", "peer-unix", "peer-shm", "router-tcp", "router-unix")
ROUTER_CASES = ("router-tcp", "router-unix")
SOCKET_CASES = ("socket", "socket-relay")
KEY = "bench/bus"  # + "/<n>": one key per measured pair (pairs through one router must not hear each other)
HEADER = struct.Struct("<BIQ")  # message index, sequence number, send time [ns, monotonic]
DONE = 255
WARMUP = 20  # paced messages per message type sent first and not counted
IDLE_END_S = 10.0  # the subscriber ends this long after its last message if no DONE marker arrived
SHM_POOL_BYTES = 64 << 20  # the publisher's shared-memory pool
SHM_WAIT_S = 10.0  # the longest the publisher waits for a free shared-memory buffer
CODEC_ROUNDS = 30  # timed rounds per codec and message
TARGET_SCAN_MEDIAN_US = 300.0
TARGET_SCAN_P99_US = 2000.0
TARGET_BUS_OVER_SOCKET = 2.0
TARGET_CODEC_US = 50.0


# Zenoh latency settings measured side by side (``--variants``, combine with "+": lowlatency+express).
# "config" entries go into both clients' and the router's Zenoh config (they must agree on both ends).
VARIANTS: dict[str, dict] = {
    "default": {},  # batching on, QoS on, congestion control BLOCK, priority DATA, callback subscriber
    "express": {"express": True},  # publisher: no batching, each put written (flushed) at once
    "drop": {"congestion": "drop"},  # publisher: congestion control DROP (Zenoh's default for put)
    "realtime": {"priority": "REAL_TIME"},  # publisher: the highest priority queue
    "nobatch": {"config": {"transport/link/tx/queue/batching/enabled": False}},  # no batching on any link
    # the low-latency transport: no tx queue and its thread, the caller writes to the socket; needs QoS off
    "lowlatency": {"config": {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}},
    "channel": {"handler": "channel"},  # subscriber: a FIFO channel read by the main thread, no callback
    # subscriber: the callback runs on Zenoh's receive thread (zenoh-python's Callback(indirect=False)),
    # not on the Python thread zenoh-python starts per subscriber by default (one hand-off less)
    "direct": {"handler": "direct"},
    "indirect": {"handler": "indirect"},  # with stack: zenoh-python's default callback thread, as before
    "thread": {"handler": "thread"},  # socket baseline: a reader thread (as the Zenoh callback thread)
    # the stack's own sessions and calls: services.bus (low-pass filter, shared memory over 64 kB,
    # Bus.publish: default publisher, source info; Bus subscribe: size check, to_bytes, the
    # callback on Zenoh's receive thread: services.bus.subscriber_handler)
    "stack": {"stack": True},
    # Zenoh's tokio runtimes (env ZENOH_RUNTIME, RON) in the subscriber and the router: the tx tasks
    # handed over to the rx runtime, so a router's forward (rx task -> tx task) can stay on one thread;
    # rtapp: every runtime on the one app thread. Measured, rejected: the router then loses most of a
    # burst (its rx task blocks on a full tx queue whose tx task can only run on that same thread)
    "rtrx": {"runtime": "(tx: (handover: rx))"},
    # Zenoh's default thread layout: five runtimes, each with its own reactor, so a received message
    # wakes the socket's reactor (acc in a router, app in a client) and then an rx worker. "stack"
    # runs services.bus.ZENOH_RUNTIME (rx, acc, net on app's runtime, tx apart); "stack+rtzenoh"
    # is the stack with Zenoh's layout, "rtstack" the bench's base settings with the stack's layout
    "rtzenoh": {"runtime": "()"},
    "rtstack": {"runtime": "stack"},  # in the router too (rejected there: it stalls, services.bus)
    "rtclient": {"runtime": "stack", "router_runtime": "()"},  # the stack's layout in the clients only
    "rtaccrx": {"runtime": "(acc: (handover: rx), net: (handover: rx))"},  # the router's reactor only
    "rtrx1": {"runtime": "(rx: (handover: app), acc: (handover: app), net: (handover: app))"},  # one worker
    # the stack's layout with tx on app's runtime too (two workers): a router's forward on one thread
    "rtall": {"runtime": "(rx: (handover: app), acc: (handover: app), net: (handover: app), tx: (handover: app), "
                         "app: (worker_threads: 2))"},
    "rtapp": {"runtime": "(rx: (handover: app), tx: (handover: app), net: (handover: app), acc: (handover: app))"},
    "noshm": {"config": {"transport/shared_memory/enabled": False}},  # with stack: no shared memory
    # with stack: Zenoh's default shared-memory threshold (3 kB: scans too) instead of services.bus's 64 kB
    "shm3k": {"config": {"transport/shared_memory/transport_optimization/message_size_threshold": 3072}},
    "nofilter": {"config": {"low_pass_filter": []}},  # with stack: no payload size filter (services.bus)
    "nosource": {"source_info": False},  # with stack: Bus.publish's put without its source info
}
ZENOH_KEYS = ("express", "congestion", "priority", "config", "stack", "source_info", "runtime", "router_runtime")


def parse_variant(name: str) -> dict:
    """``express+lowlatency`` -> the merged settings (ValueError for an unknown part)."""
    out: dict = {"config": {}}
    for part in name.partition("#")[0].split("+"):  # "#2": the same settings once more (another --fanout group)
        if part not in VARIANTS:
            raise ValueError(part)
        for k, v in VARIANTS[part].items():
            if k == "config":
                out["config"].update(v)
            else:
                out[k] = v
    if not out["config"]:
        del out["config"]
    return out


def variant_applies(case: str, variant: dict) -> bool:
    """Socket baselines run with the default and the ``thread`` reader; Zenoh cases with the rest."""
    if case in SOCKET_CASES:
        return not any(k in variant for k in ZENOH_KEYS) and variant.get("handler") in (None, "thread")
    return variant.get("handler") != "thread" and not (case == "peer-shm" and variant.get("stack"))


def sample_messages() -> dict[str, bytes]:
    """The encoded messages of the bench: name -> msgpack payload (what the services publish)."""
    from schemas import OccupancyGrid, Scan, Twist
    rng = np.random.default_rng(0)
    n = 600
    deg = np.sort(rng.uniform(0, 360, n))
    scan = Scan(stamp=1.0, seq=1, source="bench", scan_time=0.14,
                angle_z_q14=(deg * 16384 / 90).astype(np.uint16),
                dist_mm_q2=(rng.uniform(150, 8000, n) * 4).astype(np.uint32),
                quality=np.full(n, 188, np.uint8), flag=np.r_[1, np.zeros(n - 1)].astype(np.uint8))
    cells = np.full((400, 400), -1, np.int8)
    cells[50:350, 50:350] = 0
    cells[50:350:25, 50:350] = 100  # walls: a map-like grid compresses like a real one
    cells[50:350, 50:350:40] = 100
    grid = dict(stamp=1.0, seq=1, resolution=0.05, width=400, height=400, origin_x=-10.0, origin_y=-10.0, data=cells)
    return {
        "twist": Twist(stamp=1.0, vx=0.2, vy=0.0, wz=0.1, source="teleop").encode(),
        "scan600": scan.encode(),
        "grid400": OccupancyGrid(**grid).encode(compression="none"),
        "grid400_zlib": OccupancyGrid(**grid).encode(compression="zlib"),
    }


# ------------------------------------------------------------------ transports

def _zenoh_config(mode: str, listen: list[str] | None = None, connect: list[str] | None = None,
                  shm: bool = False, variant: dict | None = None):
    import zenoh
    variant = variant or {}
    if variant.get("stack"):  # exactly what a lasernav service opens (services.bus.zenoh_config)
        from services.bus import zenoh_config
        conf = zenoh_config(argparse.Namespace(mode=mode, connect=connect, listen=listen, zenoh_config=None,
                                               no_multicast_scouting=True))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    for key, value in variant.get("config", {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _endpoints(case: str, port: int, tmp: str) -> tuple[str, list[str] | None, list[str] | None, bool]:
    """(subscriber mode, its listen endpoints, the publisher's connect endpoints, shm)."""
    if case == "peer-tcp":
        ep = f"tcp/127.0.0.1:{port}"
        return "peer", [ep], [ep], False
    if case == "peer-udp":
        ep = f"udp/127.0.0.1:{port}"
        return "peer", [ep], [ep], False
    if case == "peer-unix":
        ep = f"unixsock-stream/{os.path.join(tmp, f'bus-{port}.sock')}"
        return "peer", [ep], [ep], False
    if case == "peer-shm":
        ep = f"tcp/127.0.0.1:{port}"
        return "peer", [ep], [ep], True
    raise ValueError(case)


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Collector:
    """Subscriber side: latencies [us] per message and phase, burst arrival times."""

    def __init__(self, names: list[str]) -> None:
        self.names = names
        self.lat: dict[str, list[float]] = {n: [] for n in names}
        self.seq: dict[str, list[int]] = {n: [] for n in names}  # the sequence number of each latency
        self.burst: dict[str, list[int]] = {n: [] for n in names}  # receive times [ns]
        self.burst_lat: dict[str, list[float]] = {n: [] for n in names}
        self.shm = 0
        self.done = False
        self.last_ns = 0  # receive time of the newest message [ns, monotonic]

    def on_payload(self, data, is_shm: bool = False) -> None:
        now = time.monotonic_ns()
        self.last_ns = now
        index, seq, sent = HEADER.unpack_from(data, 0)
        if index == DONE:
            self.done = True
            return
        name = self.names[index >> 1]
        self.shm += int(is_shm)
        if index & 1:
            self.burst[name].append(now)
            self.burst_lat[name].append((now - sent) / 1e3)
        elif seq >= WARMUP:
            self.lat[name].append((now - sent) / 1e3)
            self.seq[name].append(seq)

    def summary(self) -> dict:
        return {"lat": self.lat, "seq": self.seq, "burst": {n: [len(t), (t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0]
                                           for n, t in self.burst.items()},
                "burst_p50_us": {n: float(np.median(v)) if v else None for n, v in self.burst_lat.items()},
                "shm": self.shm}


def _wait_done(col: _Collector, end: float) -> None:
    """The main thread while another thread receives: poll for the end (as a service's main loop)."""
    while not col.done and time.monotonic() < end:
        if col.last_ns and time.monotonic_ns() - col.last_ns > IDLE_END_S * 1e9:
            break  # the DONE markers were lost (UDP): nothing came for a while
        time.sleep(0.01)


def relay(downstream_port: int) -> int:
    """``socket-relay``'s middle process: accept the publisher, forward its bytes to the subscriber's
    socket as they come (a plain TCP relay: the like-for-like baseline of a router's extra hop)."""
    faulthandler.register(signal.SIGUSR1)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    down = socket.create_connection(("127.0.0.1", downstream_port))
    down.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    print(srv.getsockname()[1], flush=True)
    conn, _ = srv.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray(1 << 20)
    view = memoryview(buf)
    while True:
        n = conn.recv_into(buf)
        if not n:
            break
        down.sendall(view[:n])
    conn.close()
    down.close()
    srv.close()
    return 0


def worker(case: str, endpoint_arg: str, names: list[str], timeout_s: float, variant: dict, key: str = KEY) -> int:
    """Subscriber process: print its endpoint (or 'ready'), collect until DONE, print JSON."""
    import threading
    if case == "relay":
        return relay(int(endpoint_arg))
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack (a stall)
    col = _Collector(names)
    end = time.monotonic() + timeout_s
    # the stack's subscriber is services.bus.subscriber_handler's (direct); the others' zenoh-python's default
    handler = variant.get("handler") or ("stack" if variant.get("stack") else "callback")
    if case == "socket":
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        print(srv.getsockname()[1], flush=True)
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        f = conn.makefile("rb", buffering=1 << 20)

        def read_all() -> None:
            while not col.done and time.monotonic() < end:
                head = f.read(4)
                if len(head) < 4:
                    break
                col.on_payload(f.read(struct.unpack("<I", head)[0]))

        if handler == "thread":  # like Zenoh's callback: a reader thread, the main thread idle
            reader = threading.Thread(target=read_all, daemon=True)
            reader.start()
            _wait_done(col, end)
            reader.join(5)
        else:  # the main thread blocks on the socket
            read_all()
        conn.close()
        srv.close()
    else:
        import zenoh
        mode, listen, connect = json.loads(endpoint_arg)
        shm = case == "peer-shm"
        session = zenoh.open(_zenoh_config(mode, listen=listen, connect=connect, shm=shm, variant=variant))

        from schemas.codec import MAX_PAYLOAD_BYTES

        def on_sample(sample) -> None:
            payload = sample.payload
            if variant.get("stack") and len(payload) > MAX_PAYLOAD_BYTES:  # as Bus._subscribe_bytes
                return
            via_shm = (shm or bool(variant.get("stack"))) and payload.as_shm() is not None
            col.on_payload(payload.to_bytes(), is_shm=via_shm)

        if handler == "channel":  # the main thread blocks on a FIFO channel
            sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(4096))
            print("ready", flush=True)

            def watchdog() -> None:  # end a recv() that would wait forever for a lost DONE marker
                _wait_done(col, end)
                if not col.done:
                    col.done = True
                    sub.undeclare()

            threading.Thread(target=watchdog, daemon=True).start()
            while not col.done:
                try:
                    sample = sub.recv()
                except Exception:  # the watchdog undeclared the subscriber
                    break
                on_sample(sample)
        else:  # a callback (zenoh-python's own thread, or Zenoh's receive thread: direct), the main thread idle
            if handler == "stack":
                from services.bus import subscriber_handler
                callback = subscriber_handler(on_sample)
            elif handler == "direct":
                callback = zenoh.handlers.Callback(on_sample, indirect=False)
            else:  # "callback" / "indirect": a Python callable, zenoh-python's own thread per subscriber
                callback = on_sample
            sub = session.declare_subscriber(key, callback)
            print("ready", flush=True)
            _wait_done(col, end)
        try:
            sub.undeclare()
        except Exception:  # undeclared by the watchdog
            pass
        session.close()
    print(json.dumps(col.summary()), flush=True)
    return 0


class _Publisher:
    """Publisher side of one case: ``send(bytes)`` and ``close()``."""

    def __init__(self, case: str, sub_line: str, connect: list[str] | None, mode: str,
                 variant: dict | None = None, key: str = KEY) -> None:
        variant = variant or {}
        self.case = case
        self.sock = None
        self.session = None
        self.stack = bool(variant.get("stack"))
        self.source_info = variant.get("source_info", True)
        self.sn = 0
        if case == "socket":
            self.sock = socket.create_connection(("127.0.0.1", int(sub_line)))
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return
        import zenoh
        shm = case == "peer-shm"
        self.session = zenoh.open(_zenoh_config(mode, connect=connect, shm=shm, variant=variant))
        if self.stack:  # as Bus.publish declares it: Zenoh's defaults (congestion DROP, no express)
            options = {"express": True} if variant.get("express") else {}  # stack+express: that one change
            self.pub = self.session.declare_publisher(key, **options)
        else:
            congestion = getattr(zenoh.CongestionControl, variant.get("congestion", "block").upper())
            kwargs = {"congestion_control": congestion, "express": bool(variant.get("express", False))}
            if variant.get("priority"):
                kwargs["priority"] = getattr(zenoh.Priority, variant["priority"])
            self.pub = self.session.declare_publisher(key, **kwargs)
        self.provider = zenoh.shm.ShmProvider.default_backend(SHM_POOL_BYTES) if shm else None
        # Reclaim the chunks the subscriber has released before giving up (and defragment): with
        # the default JustAlloc a freed chunk is never reused, so BlockOn() waited forever once
        # pool / size buffers had been sent (~400 raw grids: the hang of the full default run).
        self._policy = (zenoh.shm.GarbageCollect(alt_policy=zenoh.shm.Defragment())
                        if shm else None)
        end = time.monotonic() + 10.0
        while not self.pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)
        if not self.pub.matching_status.matching:
            raise RuntimeError(f"{case}: the subscriber was not matched within 10 s")

    def send(self, data: bytes) -> None:
        if self.sock is not None:
            self.sock.sendall(struct.pack("<I", len(data)) + data)
        elif self.provider is not None:
            buf = self._alloc_shm(len(data))
            buf[:] = data
            self.pub.put(buf)
        elif self.stack:  # Bus.publish: a bytes copy, a sequence number in the source info
            import zenoh
            self.sn = (self.sn + 1) & 0xFFFFFFFF
            if self.source_info:
                self.pub.put(bytes(data), source_info=zenoh.SourceInfo(self.pub.id, self.sn))
            else:
                self.pub.put(bytes(data))
        else:
            self.pub.put(data)

    def _alloc_shm(self, size: int):
        """A shared-memory buffer; waits (bounded) while the subscriber still holds the pool."""
        import zenoh
        deadline = time.monotonic() + SHM_WAIT_S
        while True:
            try:
                return self.provider.alloc(size, policy=self._policy)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no {size}-byte shared-memory buffer free for {SHM_WAIT_S:.0f} s "
                                       f"(pool {SHM_POOL_BYTES >> 20} MB)") from None
                time.sleep(0.0005)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        if self.session is not None:
            self.pub.undeclare()
            self.session.close()


def _stamp(index: int, seq: int, payload: bytes) -> bytes:
    return HEADER.pack(index, seq, time.monotonic_ns()) + payload


class _Pair:
    """One measured (case, variant): its subscriber process and this process's publisher."""

    def __init__(self, label: str, case: str, variant: dict, names: list[str], router_endpoint: str | None,
                 tmp: str, key: str = KEY, publish: bool = True) -> None:
        """``publish=False``: a fan-out follower (``--fanout``): its subscriber hears another pair's
        publisher on the same key, so the two measure the very same messages."""
        self.label, self.case, self.variant = label, case, variant
        self.publish, self.key = publish, key
        self.leader: _Pair | None = None  # --fanout: the pair whose publisher this one's subscriber hears
        self.raw: dict | None = None  # the subscriber's own figures
        self.pub: _Publisher | None = None
        self.relay: subprocess.Popen | None = None
        self.error: str | None = None
        self.ended: str | None = None  # the message type before which the subscriber ended by itself
        self.cpu: dict[str, float] = {}  # publisher CPU per paced put [s, summed]
        sub_case = "socket" if case == "socket-relay" else case
        cmd = [sys.executable, "-m", "services.tools.bus_bench", "--worker", sub_case, "--names", ",".join(names),
               "--variant", json.dumps(variant), "--key", key]
        pub_connect, pub_mode = None, "peer"
        if case in ROUTER_CASES:
            cmd += ["--endpoint", json.dumps(["client", None, [router_endpoint]])]
            pub_connect, pub_mode = [router_endpoint], "client"
        elif case not in SOCKET_CASES:
            port = _free_port(socket.SOCK_DGRAM if case == "peer-udp" else socket.SOCK_STREAM)
            mode, listen, connect, _ = _endpoints(case, port, tmp)
            cmd += ["--endpoint", json.dumps([mode, listen, None])]
            pub_connect = connect
        env = _child_env(variant, PYTHONUNBUFFERED="1")
        # the subscriber's stderr goes to a file: a pipe nobody reads until the end could fill and stall it
        self.errf = open(os.path.join(tmp, f"{case}-{_free_port()}.stderr"), "w+")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self.errf, text=True, env=env)
        try:
            line = self.proc.stdout.readline().strip()
            if not line:
                raise RuntimeError(f"subscriber did not start: {self.err_tail()}")
            if case == "socket-relay":  # publisher -> relay process -> subscriber
                self.relay = subprocess.Popen([sys.executable, "-m", "services.tools.bus_bench", "--worker", "relay",
                                               "--names", ",".join(names), "--endpoint", line],
                                              stdout=subprocess.PIPE, stderr=self.errf, text=True, env=env)
                line = self.relay.stdout.readline().strip()
                if not line:
                    raise RuntimeError(f"relay did not start: {self.err_tail()}")
            if publish:
                self.pub = _Publisher(sub_case, line, pub_connect, pub_mode, variant, key)
        except (OSError, RuntimeError) as exc:
            self.fail(exc)

    def err_tail(self) -> str:
        self.errf.flush()
        self.errf.seek(0)
        return self.errf.read()[-300:].strip()

    def fail(self, exc: BaseException) -> None:
        self.error = f"{type(exc).__name__}: {exc}"
        self.stop()

    @property
    def ok(self) -> bool:
        return self.error is None

    def check(self, what: str) -> None:
        """Stop sending on this pair if its subscriber has ended (its figures so far are kept)."""
        if self.ok and self.ended is None and self.proc.poll() is not None:
            self.ended = what
            if self.proc.returncode != 0:
                self.fail(RuntimeError(f"the subscriber exited (code {self.proc.returncode}) before {what}: "
                                       f"{self.err_tail()}"))

    def send(self, data: bytes, cpu_name: str | None = None) -> None:
        if not self.ok or self.ended is not None or not self.publish:
            return
        try:
            if cpu_name is None:
                self.pub.send(data)
            else:
                c0 = time.process_time()
                self.pub.send(data)
                self.cpu[cpu_name] = self.cpu.get(cpu_name, 0.0) + time.process_time() - c0
        except (OSError, RuntimeError) as exc:
            self.fail(exc)

    def finish(self) -> dict:
        """Send the end marker, collect the subscriber's figures (or the error)."""
        res = None
        if self.ok:
            try:
                if self.publish:  # a fan-out follower's subscriber ends on its leader's marker
                    for _ in range(0 if self.ended else 1 if self.case in SOCKET_CASES else 5):
                        self.pub.send(HEADER.pack(DONE, 0, 0))  # 5 on Zenoh: best effort (UDP) may lose one
                        time.sleep(0.02)
                    self.pub.close()
                    self.pub = None
                out, _ = self.proc.communicate(timeout=60)
                last = out.strip().splitlines()[-1] if out.strip() else ""
                if not last.startswith("{"):
                    raise RuntimeError(f"subscriber failed: {self.err_tail()}")
                res = json.loads(last)
            except (OSError, RuntimeError, subprocess.TimeoutExpired) as exc:
                self.fail(exc)
        self.stop()
        if res is not None and self.ended:
            res["note"] = (f"the subscriber stopped before {self.ended}: nothing arrived for {IDLE_END_S:.0f} s "
                           "(a message this transport cannot carry?)")
        return res

    def stop(self) -> None:
        if self.pub is not None:
            try:
                self.pub.close()
            except Exception:  # the session may be half closed already
                pass
            self.pub = None
        for proc in (self.proc, self.relay):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(5)
        if self.relay is not None and self.relay.stdout is not None:
            self.relay.stdout.close()
        self.errf.close()


def run_pairs(pairs: list[_Pair], messages: dict[str, bytes], latency: int, burst: int, gap_s: float) -> dict:
    """Measure every pair side by side: the paced messages go round-robin over the pairs (one in
    flight at a time, ``gap_s`` apart, each round rotated by one), so a change of machine load hits
    every pair alike; then
    each pair's burst on its own. Returns label -> figures (or {"error": ...})."""
    for i, (name, payload) in enumerate(messages.items()):
        for pair in pairs:
            pair.check(name)
        senders = [pair for pair in pairs if pair.publish]
        for k in range(WARMUP + latency):  # the first WARMUP: connection, routes, allocations, not counted
            # each round starts one pair further on: every pair is as often first (just after the
            # burst of the others' wake-ups) as last, else the order itself biases the medians
            # (two identical pairs differed by up to 46 us in a fixed order)
            start = k % len(senders) if senders else 0
            for pair in senders[start:] + senders[:start]:
                pair.send(_stamp(2 * i, k, payload), name if k >= WARMUP else None)
                _pace(gap_s)
        for pair in senders:
            for k in range(burst):
                pair.send(_stamp(2 * i + 1, k, payload))
            time.sleep(0.2)  # let the burst drain before the next pair's burst and the next latency phase
    out = {}
    for pair in pairs:
        res = pair.raw = pair.finish()
        out[pair.label] = {"error": pair.error} if res is None else _figures(res, pair, messages, latency, burst)
    for pair in pairs:  # --fanout: the same messages, so compare message by message
        if pair.leader is not None and pair.raw is not None and pair.leader.raw is not None:
            for name in messages:
                out[pair.label][name]["paired"] = _paired(pair.raw, pair.leader.raw, name, pair.leader.label)
    return out


def _paired(res: dict, lead: dict, name: str, lead_label: str) -> dict:
    """A fan-out follower against its leader, message by message (both heard the same put at the
    same moment of machine load): the median of (follower - leader) latency and how often the
    follower was first."""
    mine = dict(zip(res["seq"][name], res["lat"][name]))
    theirs = dict(zip(lead["seq"][name], lead["lat"][name]))
    common = sorted(set(mine) & set(theirs))
    diff = np.array([mine[k] - theirs[k] for k in common])
    return {"vs": lead_label, "n": len(common),
            "median_diff_us": float(np.median(diff)) if diff.size else None,
            "first_frac": float(np.mean(diff < 0)) if diff.size else None}


def _figures(res: dict, pair: _Pair, messages: dict[str, bytes], latency: int, burst: int) -> dict:
    figures = {}
    names = list(messages)
    for name, payload in messages.items():
        lat = np.asarray(res["lat"][name])
        count, span = res["burst"][name]
        skipped = pair.ended is not None and names.index(name) >= names.index(pair.ended)  # never sent
        figures[name] = {
            "bytes": len(payload),
            "received": int(lat.size), "sent": 0 if skipped else latency,
            "median_us": float(np.median(lat)) if lat.size else None,
            "p99_us": float(np.percentile(lat, 99)) if lat.size else None,
            "burst_received": count, "burst_sent": 0 if skipped else burst,
            "msgs_per_s": count / span if span > 0 else None,
            "mb_per_s": count * len(payload) / span / 1e6 if span > 0 else None,
            "publisher_cpu_us": pair.cpu[name] / latency * 1e6 if name in pair.cpu else None,
        }
    figures["shm_samples"] = res.get("shm", 0)
    if "note" in res:
        figures["note"] = res["note"]
    return figures


def _pace(gap_s: float) -> None:
    """Wait ``gap_s`` between latency messages (a spin for the last 0.2 ms: sleep is coarse)."""
    end = time.perf_counter() + gap_s
    if gap_s > 0.0005:
        time.sleep(gap_s - 0.0003)
    while time.perf_counter() < end:
        pass


# ------------------------------------------------------------------ codecs

def codec_figures(repeats: int = 300) -> dict:
    """Encode + decode time [us] of each message: msgpack (schemas), JSON, raw numpy bytes; the
    best of CODEC_ROUNDS rounds of up to ``repeats`` calls (~2 ms a round; 5 rounds of one call
    for the slow JSON grids), as timeit advises: on a shared machine the slower rounds measure the
    other jobs, not the codec. The median round is kept too (``<codec>_median``)."""
    from schemas import OccupancyGrid, Scan, Twist, to_jsonable
    msgs = sample_messages()
    classes = {"twist": Twist, "scan600": Scan, "grid400": OccupancyGrid, "grid400_zlib": OccupancyGrid}
    out = {}
    for name, payload in msgs.items():
        cls = classes[name]
        msg = cls.decode(payload)
        arrays = [v for v in vars(msg).values() if isinstance(v, np.ndarray)]

        kw = {"compression": "zlib" if name.endswith("zlib") else "none"} if cls is OccupancyGrid else {}

        def mp():
            cls.decode(msg.encode(**kw))

        def js():
            doc = json.loads(json.dumps(to_jsonable(msg)))
            for v in doc.values():  # rebuild the arrays, as a JSON consumer must
                if isinstance(v, list):
                    np.asarray(v)

        def raw():
            blob = b"".join(a.tobytes() for a in arrays) if arrays else struct.pack("<4d", 1.0, 0.2, 0.0, 0.1)
            if name == "grid400_zlib":
                blob = zlib.compress(blob)
                blob = zlib.decompress(blob)
            np.frombuffer(blob, np.uint8)

        row = {}
        for label, fn in (("msgpack", mp), ("json", js), ("raw_numpy", raw)):
            t0 = time.perf_counter()
            fn()
            once = time.perf_counter() - t0
            # short rounds (~2 ms), many of them: on a shared machine a round that another job
            # interrupts is slow, and the best round is the codec's own cost (timeit's advice)
            n = int(min(repeats, max(1, 0.002 / max(once, 1e-7))))
            times = []
            for _ in range(CODEC_ROUNDS if once < 0.01 else 5):
                t0 = time.perf_counter()
                for _ in range(n):
                    fn()
                times.append((time.perf_counter() - t0) / n * 1e6)
            row[label] = float(np.min(times))
            row[f"{label}_median"] = float(np.median(times))
        row["msgpack_bytes"] = len(payload)
        row["json_bytes"] = len(json.dumps(to_jsonable(msg)))
        out[name] = row
    return out


# ------------------------------------------------------------------ Zenoh in one process

def inprocess_figures(count: int = 1500, gap_s: float = 0.0005) -> dict:
    """A Scan-sized put to a subscriber of the same session, no network: Zenoh's own cost per
    message (Python -> Rust, key routing, the sample, the Python callback, ``to_bytes``) [us,
    median]. ``direct``: the callback runs inline in the putting thread (Callback(indirect=False));
    ``thread``: zenoh-python's default, handed to its per-subscriber Python thread (one wake-up)."""
    import threading
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    session = zenoh.open(conf)
    data = bytes(len(sample_messages()["scan600"]))
    out = {}
    try:
        for label, indirect in (("direct", False), ("thread", True)):
            lat: list[float] = []
            got = threading.Event()
            sent = [0]

            def on_sample(sample, lat=lat, got=got) -> None:
                lat.append((time.perf_counter_ns() - sent[0]) / 1e3)
                sample.payload.to_bytes()
                got.set()

            key = f"{KEY}/inprocess/{label}"
            sub = session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=indirect))
            pub = session.declare_publisher(key)
            for _ in range(WARMUP + count):
                got.clear()
                sent[0] = time.perf_counter_ns()
                pub.put(data)
                got.wait(1.0)
                _pace(gap_s)
            pub.undeclare()
            sub.undeclare()
            out[f"{label}_median_us"] = float(np.median(lat[WARMUP:])) if len(lat) > WARMUP else None
    finally:
        session.close()
    return out


# ------------------------------------------------------------------ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--latency", type=int, default=400, help="paced messages per message type and case")
    parser.add_argument("--burst", type=int, default=400, help="back-to-back messages per message type and case")
    parser.add_argument("--gap-ms", type=float, default=2.0, help="gap between paced messages [ms]")
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}")
    parser.add_argument("--messages", default=None,
                        help="comma-separated subset of twist, scan600, grid400, grid400_zlib [default: all]")
    parser.add_argument("--variants", default="default",
                        help="comma-separated Zenoh settings to measure side by side, each a '+'-joined set of "
                             f"{', '.join(VARIANTS)} (e.g. default,express,lowlatency+express)")
    parser.add_argument("--fanout", action="store_true",
                        help="router cases: variants that differ only in the subscriber (direct, indirect, channel) "
                             "share one publisher and key, so every message reaches their subscribers at once and "
                             "they are compared message by message; a '#tag' suffix (stack#2) starts another group")
    parser.add_argument("--express", action="store_true",
                        help="add the express variant to --variants (no batching: lower latency, lower throughput)")


_USER_RUNTIME = os.environ.get("ZENOH_RUNTIME")  # the caller's own (it wins over the stack's default)


def _runtime_of(variant: dict, router: bool = False) -> str:
    """The ZENOH_RUNTIME a variant's subscriber (or router) runs with: the variant's own, else for the
    stack what lasernav runs (services.bus.ZENOH_RUNTIME in clients, or the caller's ZENOH_RUNTIME;
    Zenoh's own layout in the router), else Zenoh's defaults ("()", for every process the bench starts)."""
    from services.bus import ZENOH_RUNTIME
    runtime = variant.get("router_runtime", variant.get("runtime")) if router else variant.get("runtime")
    if runtime == "stack":
        return ZENOH_RUNTIME
    if runtime:
        return runtime
    if variant.get("stack"):
        return _USER_RUNTIME or ("()" if router else ZENOH_RUNTIME)
    return "()"


def _child_env(variant: dict, router: bool = False, **extra: str) -> dict[str, str]:
    env = dict(os.environ, ZENOH_RUNTIME=_runtime_of(variant, router), **extra)
    env.pop("LASERNAV_ZENOH_RUNTIME_DEFAULT", None)  # an explicit layout: `lasernav router` keeps it
    return env


def _start_router(tmp: str, variant: dict | None = None) -> tuple[subprocess.Popen, str, str]:
    """A real ``lasernav router`` on a free port and a Unix socket (``router-tcp`` and ``router-unix``
    go through the same router); a variant's transport settings go in its config file (with the size
    limits the router has without one). Returns (process, TCP endpoint, Unix endpoint)."""
    from services.bus import bounded_config
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    unix = f"unixsock-stream/{os.path.join(tmp, f'router-{port}.sock')}"
    log = open(os.path.join(tmp, f"router-{port}.log"), "w")
    cmd = [sys.executable, "-m", "services.cli", "router", "--listen", endpoint, "--listen", unix,
           "--no-multicast-scouting"]
    config = dict((variant or {}).get("config", {}))
    if config:
        tree = bounded_config()
        for key, value in config.items():  # "a/b/c": value -> {"a": {"b": {"c": value}}}
            node = tree
            *parents, leaf = key.split("/")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
        path = os.path.join(tmp, f"router-{port}.json5")
        with open(path, "w") as f:
            json.dump(tree, f)
        cmd += ["--zenoh-config", path]
    env = _child_env(variant or {}, router=True)
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    end = time.monotonic() + 15.0
    while time.monotonic() < end and proc.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, endpoint, unix
        time.sleep(0.05)
    raise RuntimeError(f"lasernav router did not open {endpoint} (see {log.name})")


def run(args: argparse.Namespace) -> int:
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack (a stall)
    # this process (every publisher) keeps one thread layout whichever case opens first: Zenoh's own
    # unless the caller set one (a put's path, Python -> the tx task, is the same in both layouts)
    os.environ.setdefault("ZENOH_RUNTIME", "()")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        sys.stderr.write(f"lasernav bench bus: unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}\n")
        return 2
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    if args.express and "express" not in names:  # next to the others (the socket baseline runs with default)
        names.append("express")
    try:
        variants = {n: parse_variant(n) for n in names}
    except ValueError as exc:
        sys.stderr.write(f"lasernav bench bus: unknown variant {exc}; choose from {', '.join(VARIANTS)}\n")
        return 2
    messages = sample_messages()
    if args.messages:
        wanted = [m.strip() for m in args.messages.split(",") if m.strip()]
        if not wanted or set(wanted) - set(messages):
            sys.stderr.write(f"lasernav bench bus: --messages from {', '.join(messages)}\n")
            return 2
        messages = {m: messages[m] for m in wanted}
    results: dict = {"bench": "bus", "variants": names, "express": args.express, "fanout": bool(args.fanout),
                     "machine": f"{platform.machine()} {os.cpu_count()} cpus, python "
                     f"{platform.python_version()}", "load_avg_1m": os.getloadavg()[0], "cases": {},
                     "publisher_runtime": os.environ["ZENOH_RUNTIME"]}
    with tempfile.TemporaryDirectory(prefix="lasernav-bench-bus-") as tmp:
        routers: dict[str, tuple[subprocess.Popen, str, str]] = {}  # one per distinct transport config
        pairs: list[_Pair] = []
        leaders: dict[str, _Pair] = {}  # --fanout group (case, publisher-side settings) -> its first pair
        try:
            for case in cases:
                for name, variant in variants.items():
                    if not variant_applies(case, variant):
                        continue
                    label = case if name == "default" else f"{case}/{name}"
                    endpoint = None
                    if case in ROUTER_CASES:
                        conf_key = json.dumps([variant.get("config", {}), _runtime_of(variant, router=True)], sort_keys=True)
                        try:
                            if conf_key not in routers:
                                routers[conf_key] = _start_router(tmp, variant)
                        except RuntimeError as exc:
                            results["cases"][label] = {"error": str(exc)}
                            continue
                        endpoint = routers[conf_key][1 if case == "router-tcp" else 2]
                    # a fan-out group: one case, one publisher side, one "#tag" (a second group in mirrored
                    # order, e.g. "stack,stack+indirect,stack+indirect#2,stack#2", cancels the fan-out order)
                    group = json.dumps([case, name.partition("#")[2], {k: v for k, v in variant.items()
                                                                       if k != "handler"}], sort_keys=True)
                    leader = leaders.get(group) if getattr(args, "fanout", False) and case in ROUTER_CASES else None
                    pair = _Pair(label, case, variant, list(messages), endpoint, tmp,
                                 leader.key if leader else f"{KEY}/{len(pairs)}", publish=leader is None)
                    pair.leader = leader
                    if pair.ok:
                        leaders.setdefault(group, pair)
                    pairs.append(pair)
            measured = run_pairs(pairs, messages, args.latency, args.burst, args.gap_ms / 1e3)
            for pair in pairs:  # in the order asked
                results["cases"][pair.label] = measured[pair.label]
        finally:
            for pair in pairs:  # idempotent: whatever an error left running
                pair.stop()
            for router, *_ in routers.values():
                router.send_signal(signal.SIGTERM)
                try:
                    router.wait(5)
                except subprocess.TimeoutExpired:
                    router.kill()
    results["codecs"] = codec_figures()
    results["inprocess"] = inprocess_figures()
    _print_tables(results, messages)
    _verdict(results)
    print(json.dumps(results, sort_keys=True))
    return 0


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _print_tables(results: dict, messages: dict[str, bytes]) -> None:
    print(f"one-way latency (paced), throughput (back to back) and publisher CPU per message; "
          f"load average {results['load_avg_1m']:.1f}")
    w = max([12] + [len(c) + 2 for c in results["cases"]])
    print(f"{'case':<{w}}{'message':<14}{'bytes':>8}{'median us':>11}{'p99 us':>9}{'recv':>9}"
          f"{'msgs/s':>9}{'MB/s':>8}{'pub CPU us':>11}{'x socket':>10}")
    base = {n: results["cases"].get("socket", {}).get(n, {}).get("median_us") for n in messages}
    for case, figs in results["cases"].items():
        if "error" in figs:
            print(f"{case:<{w}}{figs['error']}")
            continue
        for name in messages:
            f = figs[name]
            ratio = f["median_us"] / base[name] if f["median_us"] and base[name] else None
            print(f"{case:<{w}}{name:<14}{f['bytes']:>8}{_fmt(f['median_us'], '.0f'):>11}{_fmt(f['p99_us'], '.0f'):>9}"
                  f"{f['received']:>5}/{f['sent']:<3}{_fmt(f['msgs_per_s'], '.0f'):>9}{_fmt(f['mb_per_s'], '.1f'):>8}"
                  f"{_fmt(f['publisher_cpu_us'], '.0f'):>11}{_fmt(ratio, '.2f'):>10}")
        if case.startswith("peer-shm") or figs.get("shm_samples"):
            print(f"{'':<{w}}(samples delivered through shared memory: {figs['shm_samples']})")
        if "note" in figs:
            print(f"{'':<{w}}({figs['note']})")
    paired = [(case, name, figs[name]["paired"]) for case, figs in results["cases"].items() if "error" not in figs
              for name in messages if "paired" in figs.get(name, {})]
    if paired:
        print("\nfan-out, message by message (the same puts): follower - leader latency, median [us], "
              "and how often the follower was first")
        for case, name, p in paired:
            print(f"  {case:<{w}}{name:<14}vs {p['vs']:<{w}}{_fmt(p['median_diff_us'], '+.0f'):>7} us"
                  f"  first {_fmt(p['first_frac'], '.0%'):>5}  n={p['n']}")
    inproc = results.get("inprocess", {})
    if inproc:
        print(f"\nZenoh in one process, a Scan-sized put to the same session's subscriber (no network), median: "
              f"{_fmt(inproc.get('direct_median_us'), '.1f')} us with the callback inline (direct), "
              f"{_fmt(inproc.get('thread_median_us'), '.1f')} us through zenoh-python's subscriber thread")
    print("\nencode + decode in one process [us] (and payload bytes)")
    print(f"{'message':<14}{'msgpack':>9}{'json':>9}{'raw numpy':>11}{'msgpack B':>11}{'json B':>10}")
    for name, row in results["codecs"].items():
        print(f"{name:<14}{row['msgpack']:>9.1f}{row['json']:>9.1f}{row['raw_numpy']:>11.1f}"
              f"{row['msgpack_bytes']:>11}{row['json_bytes']:>10}")


def _verdict(results: dict) -> None:
    """The issue's targets, for the router (and peer) path of every variant measured."""
    cases = results["cases"]
    base = cases.get("socket", {}).get("scan600", {}).get("median_us")
    checks = {}
    for label, figs in cases.items():
        case, _, variant = label.partition("/")
        scan = figs.get("scan600", {})
        if scan.get("median_us") is None or case not in ROUTER_CASES + ("peer-tcp",):
            continue
        tag = f"[{variant}]" if variant else ""
        if case in ROUTER_CASES:
            tag = tag if case == "router-tcp" else f"[unix{'+' + variant if variant else ''}]"
            checks[f"scan_router_median_us{tag}"] = (scan["median_us"], scan["median_us"] <= TARGET_SCAN_MEDIAN_US)
            checks[f"scan_router_p99_us{tag}"] = (scan["p99_us"], scan["p99_us"] <= TARGET_SCAN_P99_US)
        if base:
            ratio = scan["median_us"] / base
            kind = "router" if case in ROUTER_CASES else "peer"
            checks[f"scan_{kind}_over_socket{tag}"] = (ratio, ratio <= TARGET_BUS_OVER_SOCKET)
    if "scan600" in results["codecs"]:
        codec = results["codecs"]["scan600"]["msgpack"]
        checks["scan_codec_us"] = (codec, codec <= TARGET_CODEC_US)
    print("\ntargets: Scan through a router median <= 300 us, p99 <= 2 ms; bus <= 2x the socket; codec <= 50 us")
    w = max([26] + [len(n) + 2 for n in checks])
    for name, (value, ok) in checks.items():
        print(f"  {name:<{w}}{value:>9.2f}  {'ok' if ok else 'MISSED'}")
    results["targets"] = {name: {"value": v, "met": ok} for name, (v, ok) in checks.items()}
    relay = cases.get("socket-relay", {}).get("scan600", {}).get("median_us")
    if relay:  # like for like: one relay process in the path, as the router is (not a target of the issue)
        ratios = {label: figs["scan600"]["median_us"] / relay for label, figs in cases.items()
                  if label.startswith("router-") and figs.get("scan600", {}).get("median_us")}
        ratios["socket-relay/socket"] = relay / base if base else None
        print("Scan median over a plain TCP relay (the same topology as the router): "
              + ", ".join(f"{k} {_fmt(v, '.2f')}" for k, v in ratios.items()))
        results["router_over_relay"] = ratios


def main(argv: list[str] | None = None) -> int:
    """Subscriber entry (``python -m services.tools.bus_bench --worker CASE``)."""
    p = argparse.ArgumentParser(description="lasernav bench bus: subscriber process")
    p.add_argument("--worker", choices=CASES + ("relay",), required=True)
    p.add_argument("--endpoint", default="")
    p.add_argument("--names", required=True)
    p.add_argument("--timeout-s", type=float, default=300.0)
    p.add_argument("--variant", default="{}", help="the variant's settings (JSON, from parse_variant)")
    p.add_argument("--key", default=KEY)
    a = p.parse_args(argv)
    return worker(a.worker, a.endpoint, a.names.split(","), a.timeout_s, json.loads(a.variant), a.key)


if __name__ == "__main__":
    sys.exit(main())
