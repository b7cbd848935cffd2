"""`lasernav bench bus`: what the bus costs, every transport measured side by side in one run.

For the real messages (a Twist, an A1M8 Scan of 600 samples, a 400 x 400 OccupancyGrid raw and
zlib) a publisher (this process) sends to a subscriber in its own process, over:

- ``socket``: a plain TCP socket carrying length-prefixed msgpack (the baseline: no bus at all);
- ``peer-tcp`` / ``peer-udp`` / ``peer-unix``: two Zenoh peers, one listening on a TCP, UDP or
  Unix-socket endpoint, the other connecting to it;
- ``peer-shm``: the same over TCP with Zenoh shared memory (the payload is written into a
  shared-memory buffer; only a handle crosses the socket);
- ``router-tcp``: two Zenoh clients through a real ``lasernav router`` process (the default
  topology of ``lasernav up`` and compose).

Each payload carries its send time (``time.monotonic_ns``, one clock for every process on the
machine), so the subscriber measures one-way latency: ``latency`` messages paced ``--gap-ms``
apart (no queueing), then ``burst`` messages back to back for throughput (Zenoh with
congestion control BLOCK, so nothing is dropped on purpose; UDP may still lose some). The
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

CASES = ("socket", "peer-tcp", "peer-udp", "peer-unix", "peer-shm", "router-tcp")
KEY = "bench/bus"
HEADER = struct.Struct("<BIQ")  # message index, sequence number, send time [ns, monotonic]
DONE = 255
WARMUP = 20  # paced messages per message type sent first and not counted
IDLE_END_S = 10.0  # the subscriber ends this long after its last message if no DONE marker arrived
SHM_POOL_BYTES = 64 << 20  # the publisher's shared-memory pool
SHM_WAIT_S = 10.0  # the longest the publisher waits for a free shared-memory buffer
TARGET_SCAN_MEDIAN_US = 300.0
TARGET_SCAN_P99_US = 2000.0
TARGET_BUS_OVER_SOCKET = 2.0
TARGET_CODEC_US = 50.0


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
                  shm: bool = False):
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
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
        ep = f"unixsock-stream/{os.path.join(tmp, 'bus.sock')}"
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

    def summary(self) -> dict:
        return {"lat": self.lat, "burst": {n: [len(t), (t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0]
                                           for n, t in self.burst.items()},
                "burst_p50_us": {n: float(np.median(v)) if v else None for n, v in self.burst_lat.items()},
                "shm": self.shm}


def worker(case: str, endpoint_arg: str, names: list[str], timeout_s: float) -> int:
    """Subscriber process: print its endpoint (or 'ready'), collect until DONE, print JSON."""
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack (a stall)
    col = _Collector(names)
    end = time.monotonic() + timeout_s
    if case == "socket":
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        print(srv.getsockname()[1], flush=True)
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        f = conn.makefile("rb", buffering=1 << 20)
        while not col.done and time.monotonic() < end:
            head = f.read(4)
            if len(head) < 4:
                break
            col.on_payload(f.read(struct.unpack("<I", head)[0]))
        conn.close()
        srv.close()
    else:
        import zenoh
        mode, listen, connect = json.loads(endpoint_arg)
        shm = case == "peer-shm"
        session = zenoh.open(_zenoh_config(mode, listen=listen, connect=connect, shm=shm))

        def on_sample(sample) -> None:
            payload = sample.payload
            col.on_payload(payload.to_bytes(), is_shm=shm and payload.as_shm() is not None)

        sub = session.declare_subscriber(KEY, on_sample)
        print("ready", flush=True)
        while not col.done and time.monotonic() < end:
            if col.last_ns and time.monotonic_ns() - col.last_ns > IDLE_END_S * 1e9:
                break  # the DONE markers were lost (UDP): nothing came for a while
            time.sleep(0.01)
        sub.undeclare()
        session.close()
    print(json.dumps(col.summary()), flush=True)
    return 0


class _Publisher:
    """Publisher side of one case: ``send(bytes)`` and ``close()``."""

    def __init__(self, case: str, sub_line: str, connect: list[str] | None, mode: str,
                 express: bool = False) -> None:
        self.case = case
        self.sock = None
        self.session = None
        if case == "socket":
            self.sock = socket.create_connection(("127.0.0.1", int(sub_line)))
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return
        import zenoh
        shm = case == "peer-shm"
        self.session = zenoh.open(_zenoh_config(mode, connect=connect, shm=shm))
        self.pub = self.session.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK,
                                                  express=express)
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


def run_case(case: str, messages: dict[str, bytes], latency: int, burst: int, gap_s: float,
             router_endpoint: str | None, tmp: str, express: bool = False) -> dict:
    """One transport: start the subscriber process, send every phase, return its figures."""
    names = list(messages)
    cmd = [sys.executable, "-m", "services.tools.bus_bench", "--worker", case, "--names", ",".join(names)]
    pub_connect, pub_mode = None, "peer"
    if case == "router-tcp":
        cmd += ["--endpoint", json.dumps(["client", None, [router_endpoint]])]
        pub_connect, pub_mode = [router_endpoint], "client"
    elif case != "socket":
        port = _free_port(socket.SOCK_DGRAM if case == "peer-udp" else socket.SOCK_STREAM)
        mode, listen, connect, _ = _endpoints(case, port, tmp)
        cmd += ["--endpoint", json.dumps([mode, listen, None])]
        pub_connect = connect
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # the subscriber's stderr goes to a file: a pipe nobody reads until the end could fill and stall it
    errf = open(os.path.join(tmp, f"{case}.stderr"), "w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errf, text=True, env=env)

    def err_tail() -> str:
        errf.flush()
        errf.seek(0)
        return errf.read()[-300:].strip()

    try:
        line = proc.stdout.readline().strip()
        if not line:
            return {"error": f"subscriber did not start: {err_tail()}"}
        pub = _Publisher(case, line, pub_connect, pub_mode, express)
        cpu: dict[str, float] = {}
        try:
            for i, (name, payload) in enumerate(messages.items()):
                if proc.poll() is not None:
                    raise RuntimeError(f"the subscriber exited (code {proc.returncode}) before {name}: {err_tail()}")
                for k in range(WARMUP):  # connection, routes, allocations: not counted
                    pub.send(_stamp(2 * i, k, payload))
                    _pace(gap_s)
                spent = 0.0
                for k in range(WARMUP, WARMUP + latency):
                    data = _stamp(2 * i, k, payload)
                    c0 = time.process_time()
                    pub.send(data)
                    spent += time.process_time() - c0
                    _pace(gap_s)
                cpu[name] = spent / latency * 1e6
                for k in range(burst):
                    pub.send(_stamp(2 * i + 1, k, payload))
                time.sleep(0.2)  # let the burst drain before the next message type's latency phase
            for _ in range(1 if case == "socket" else 5):  # best-effort transports (UDP) may lose one
                pub.send(HEADER.pack(DONE, 0, 0))
                time.sleep(0.02)
        finally:
            pub.close()
        out, _ = proc.communicate(timeout=60)
        last = out.strip().splitlines()[-1] if out.strip() else ""
        if not last.startswith("{"):
            return {"error": f"subscriber failed: {err_tail()}"}
        res = json.loads(last)
    except (OSError, RuntimeError, subprocess.TimeoutExpired) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        errf.close()
    figures = {}
    for name, payload in messages.items():
        lat = np.asarray(res["lat"][name])
        count, span = res["burst"][name]
        figures[name] = {
            "bytes": len(payload),
            "received": int(lat.size), "sent": latency,
            "median_us": float(np.median(lat)) if lat.size else None,
            "p99_us": float(np.percentile(lat, 99)) if lat.size else None,
            "burst_received": count, "burst_sent": burst,
            "msgs_per_s": count / span if span > 0 else None,
            "mb_per_s": count * len(payload) / span / 1e6 if span > 0 else None,
            "publisher_cpu_us": cpu.get(name),
        }
    figures["shm_samples"] = res.get("shm", 0)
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
    median of 5 rounds of up to ``repeats`` calls (fewer for slow ones: ~50 ms a round)."""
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
            n = int(min(repeats, max(1, 0.05 / max(once, 1e-7))))  # about 50 ms per round
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(n):
                    fn()
                times.append((time.perf_counter() - t0) / n * 1e6)
            row[label] = float(np.median(times))
        row["msgpack_bytes"] = len(payload)
        row["json_bytes"] = len(json.dumps(to_jsonable(msg)))
        out[name] = row
    return out


# ------------------------------------------------------------------ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--latency", type=int, default=400, help="paced messages per message type and case")
    parser.add_argument("--burst", type=int, default=400, help="back-to-back messages per message type and case")
    parser.add_argument("--gap-ms", type=float, default=2.0, help="gap between paced messages [ms]")
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}")
    parser.add_argument("--express", action="store_true",
                        help="Zenoh publishers with express=True (no batching: lower latency, far lower throughput)")


def _start_router(tmp: str) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = open(os.path.join(tmp, "router.log"), "w")
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", endpoint,
                             "--no-multicast-scouting"], stdout=log, stderr=subprocess.STDOUT)
    end = time.monotonic() + 15.0
    while time.monotonic() < end and proc.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, endpoint
        time.sleep(0.05)
    raise RuntimeError(f"lasernav router did not open {endpoint} (see {log.name})")


def run(args: argparse.Namespace) -> int:
    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack (a stall)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        sys.stderr.write(f"lasernav bench bus: unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}\n")
        return 2
    messages = sample_messages()
    results: dict = {"bench": "bus", "express": args.express, "machine": f"{platform.machine()} {os.cpu_count()} cpus, python "
                     f"{platform.python_version()}", "load_avg_1m": os.getloadavg()[0], "cases": {}}
    with tempfile.TemporaryDirectory(prefix="lasernav-bench-bus-") as tmp:
        router = None
        try:
            if "router-tcp" in cases:
                router, endpoint = _start_router(tmp)
            for case in cases:
                results["cases"][case] = run_case(case, messages, args.latency, args.burst, args.gap_ms / 1e3,
                                                  endpoint if case == "router-tcp" else None, tmp, args.express)
        finally:
            if router is not None:
                router.send_signal(signal.SIGTERM)
                try:
                    router.wait(5)
                except subprocess.TimeoutExpired:
                    router.kill()
    results["codecs"] = codec_figures()
    _print_tables(results, messages)
    _verdict(results)
    print(json.dumps(results, sort_keys=True))
    return 0


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _print_tables(results: dict, messages: dict[str, bytes]) -> None:
    print(f"one-way latency (paced), throughput (back to back) and publisher CPU per message; "
          f"load average {results['load_avg_1m']:.1f}")
    print(f"{'case':<12}{'message':<14}{'bytes':>8}{'median us':>11}{'p99 us':>9}{'recv':>9}"
          f"{'msgs/s':>9}{'MB/s':>8}{'pub CPU us':>11}")
    for case, figs in results["cases"].items():
        if "error" in figs:
            print(f"{case:<12}{figs['error']}")
            continue
        for name in messages:
            f = figs[name]
            print(f"{case:<12}{name:<14}{f['bytes']:>8}{_fmt(f['median_us'], '.0f'):>11}{_fmt(f['p99_us'], '.0f'):>9}"
                  f"{f['received']:>5}/{f['sent']:<3}{_fmt(f['msgs_per_s'], '.0f'):>9}{_fmt(f['mb_per_s'], '.1f'):>8}"
                  f"{_fmt(f['publisher_cpu_us'], '.0f'):>11}")
        if case == "peer-shm":
            print(f"{'':<12}(samples delivered through shared memory: {figs['shm_samples']})")
    print("\nencode + decode in one process [us] (and payload bytes)")
    print(f"{'message':<14}{'msgpack':>9}{'json':>9}{'raw numpy':>11}{'msgpack B':>11}{'json B':>10}")
    for name, row in results["codecs"].items():
        print(f"{name:<14}{row['msgpack']:>9.1f}{row['json']:>9.1f}{row['raw_numpy']:>11.1f}"
              f"{row['msgpack_bytes']:>11}{row['json_bytes']:>10}")


def _verdict(results: dict) -> None:
    cases = results["cases"]
    router = cases.get("router-tcp", {}).get("scan600", {})
    base = cases.get("socket", {}).get("scan600", {})
    checks = {}
    if router.get("median_us") is not None:
        checks["scan_router_median_us"] = (router["median_us"], router["median_us"] <= TARGET_SCAN_MEDIAN_US)
        checks["scan_router_p99_us"] = (router["p99_us"], router["p99_us"] <= TARGET_SCAN_P99_US)
        if base.get("median_us"):
            ratio = router["median_us"] / base["median_us"]
            checks["scan_router_over_socket"] = (ratio, ratio <= TARGET_BUS_OVER_SOCKET)
        peer = cases.get("peer-tcp", {}).get("scan600", {})
        if peer.get("median_us") and base.get("median_us"):
            ratio = peer["median_us"] / base["median_us"]
            checks["scan_peer_over_socket"] = (ratio, ratio <= TARGET_BUS_OVER_SOCKET)
    codec = results["codecs"]["scan600"]["msgpack"]
    checks["scan_codec_us"] = (codec, codec <= TARGET_CODEC_US)
    print("\ntargets: Scan through a router median <= 300 us, p99 <= 2 ms; bus <= 2x the socket; codec <= 50 us")
    for name, (value, ok) in checks.items():
        print(f"  {name:<26}{value:>9.2f}  {'ok' if ok else 'MISSED'}")
    results["targets"] = {name: {"value": v, "met": ok} for name, (v, ok) in checks.items()}


def main(argv: list[str] | None = None) -> int:
    """Subscriber entry (``python -m services.tools.bus_bench --worker CASE``)."""
    p = argparse.ArgumentParser(description="lasernav bench bus: subscriber process")
    p.add_argument("--worker", choices=CASES, required=True)
    p.add_argument("--endpoint", default="")
    p.add_argument("--names", required=True)
    p.add_argument("--timeout-s", type=float, default=300.0)
    a = p.parse_args(argv)
    return worker(a.worker, a.endpoint, a.names.split(","), a.timeout_s)


if __name__ == "__main__":
    sys.exit(main())
