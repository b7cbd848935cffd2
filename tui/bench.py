"""`lasernav bench tui`: map render time and key-press -> Twist-on-the-bus latency.

1. Render: a seeded random 400x400 and 1000x1000 OccupancyGrid (walls, unknown areas),
   with robot, 600-point scan, path and goal, into a 200x60 view; median and p95 ms of a
   whole frame (render_view + cells_to_segments + Strips), at the fit zoom and zoomed in.
   The per-map-seq cost (classification + pyramid, done off the UI thread) is reported too.
2. Latency: starts its own `lasernav router` on a free loopback port, runs the real app
   headless (Textual's run_test) connected to it with the 1000x1000 map on screen, posts
   key events ("up" / "space" alternately) and times each until a subscriber on a second
   session receives the Twist.

Prints a table, then one JSON line (the last line).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

TARGET_FRAME_MS = 20.0
TARGET_LATENCY_MS = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=40, help="frames per render case")
    parser.add_argument("--presses", type=int, default=60, help="key presses for the latency test")
    parser.add_argument("--no-latency", action="store_true", help="skip the router + app latency test")
    parser.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def synthetic_grid(n: int, seed: int = 0):
    """n x n OccupancyGrid at 0.05 m: rooms of walls, 30 % unknown, noise."""
    from schemas import OccupancyGrid

    rng = np.random.default_rng(seed)
    data = np.zeros((n, n), dtype=np.int8)
    data[rng.random((n, n)) < 0.01] = 100
    for k in range(0, n, 40):  # walls every 2 m, with doors
        data[k, :] = 100
        data[:, k] = 100
        for d in range(20, n, 40):
            data[k, d:d + 8] = 0
            data[d:d + 8, k] = 0
    yy, xx = np.mgrid[0:n, 0:n]
    data[(xx - n * 0.8) ** 2 + (yy - n * 0.2) ** 2 < (n * 0.25) ** 2] = -1
    return OccupancyGrid(stamp=0.0, seq=1, resolution=0.05, width=n, height=n, origin_x=0.0, origin_y=0.0, data=data)


def bench_render(n: int, frames: int, zoom: float = 1.0) -> dict:
    from textual.strip import Strip

    from tui import render

    grid = synthetic_grid(n)
    t0 = time.perf_counter()
    layer = render.GridLayer.from_grid(grid)
    layer_ms = (time.perf_counter() - t0) * 1e3
    view = render.ViewTransform.fit(*layer.bounds, 200, 60).zoomed(zoom)
    rng = np.random.default_rng(1)
    side = n * 0.05
    robot = (side * 0.4, side * 0.5, 0.3)
    angles = np.linspace(-np.pi, np.pi, 600, endpoint=False)
    ranges = rng.uniform(0.5, 8.0, 600)
    scene = render.Scene(map=layer, scan_xy=render.scan_to_map_xy(angles, ranges, robot),
                         path_xy=rng.uniform(0, side, (40, 2)), goal_xy=(side * 0.7, side * 0.7), robot=robot,
                         true_robot=(robot[0] + 0.05, robot[1], robot[2]))
    times = []
    for _ in range(frames):
        t = time.perf_counter()
        cells = render.render_view(view, scene)
        strips = [Strip(segs, 200) for segs in render.cells_to_segments(cells)]
        times.append((time.perf_counter() - t) * 1e3)
        assert len(strips) == 60
    times.sort()
    return {"grid": f"{n}x{n}", "zoom": zoom, "median_ms": statistics.median(times),
            "p95_ms": times[int(0.95 * (len(times) - 1))], "layer_ms": layer_ms}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def bench_latency(presses: int) -> dict:
    from textual import events

    from schemas import Twist, keys
    from services.bus import Bus
    from tui.app import make_app

    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", endpoint,
                               "--no-multicast-scouting", "--log-level", "WARNING"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        if not _wait_port(port, 15.0):
            raise RuntimeError("router did not start")
        bus_args = argparse.Namespace(mode="client", connect=[endpoint], listen=None, namespace="bench",
                                      zenoh_config=None, no_multicast_scouting=True, connect_wait_s=10.0)
        with Bus.open(bus_args, "bench") as probe, Bus.open(bus_args, "tui") as tui_bus:
            received: list[float] = []
            cond = threading.Condition()

            def on_twist(_msg) -> None:
                with cond:
                    received.append(time.perf_counter())
                    cond.notify_all()

            probe.subscribe(keys.cmd_vel_source_key("teleop"), Twist, on_twist)
            probe.latched(keys.MAP).put(synthetic_grid(1000))
            latencies: list[float] = []

            async def scenario() -> None:
                app = make_app(tui_bus)
                async with app.run_test(size=(200, 62)) as pilot:
                    deadline = time.monotonic() + 10.0
                    while app.map_view.map_layer is None and time.monotonic() < deadline:
                        await pilot.pause(0.05)
                    await pilot.pause(0.3)
                    for i in range(presses + 5):
                        key = "up" if i % 2 == 0 else "space"
                        n0 = len(received)
                        t0 = time.perf_counter()
                        app.post_message(events.Key(key, None))
                        while len(received) <= n0 and time.perf_counter() - t0 < 2.0:
                            await asyncio.sleep(0.0005)
                        if len(received) > n0 and i >= 5:  # first few: warm-up
                            latencies.append((received[n0] - t0) * 1e3)
                        await asyncio.sleep(0.08)  # about a key-repeat apart

            asyncio.run(scenario())
    finally:
        router.terminate()
        try:
            router.wait(5)
        except subprocess.TimeoutExpired:
            router.kill()
    latencies.sort()
    if not latencies:
        return {"presses": presses, "received": 0}
    return {"presses": presses, "received": len(latencies), "median_ms": statistics.median(latencies),
            "p95_ms": latencies[int(0.95 * (len(latencies) - 1))], "max_ms": latencies[-1]}


def run(args: argparse.Namespace) -> int:
    cases = [bench_render(400, args.frames), bench_render(1000, args.frames),
             bench_render(1000, args.frames, zoom=4.0)]
    latency = None if args.no_latency else bench_latency(args.presses)
    cpu = platform.processor() or platform.machine()
    print(f"lasernav bench tui  ({os.cpu_count()} cpus, {cpu}, python {platform.python_version()})")
    print(f"{'case':<34} {'median ms':>10} {'p95 ms':>8} {'map prep ms':>12}")
    for c in cases:
        label = f"render {c['grid']} -> 200x60 zoom x{c['zoom']:g}"
        print(f"{label:<34} {c['median_ms']:>10.2f} {c['p95_ms']:>8.2f} {c['layer_ms']:>12.1f}")
    print(f"target per frame: <= {TARGET_FRAME_MS:.0f} ms")
    if latency is not None:
        if latency.get("received"):
            print(f"{'key -> Twist on the bus':<34} {latency['median_ms']:>10.2f} {latency['p95_ms']:>8.2f}"
                  f"   ({latency['received']} presses, max {latency['max_ms']:.1f} ms)")
        else:
            print("key -> Twist on the bus: no Twist received")
        print(f"target latency: <= {TARGET_LATENCY_MS:.0f} ms")
    result = {
        "bench": "tui",
        "render": [{k: round(v, 3) if isinstance(v, float) else v for k, v in c.items()} for c in cases],
        "render_1000_median_ms": round(cases[1]["median_ms"], 3),
        "render_400_median_ms": round(cases[0]["median_ms"], 3),
        "key_to_twist": ({k: round(v, 3) if isinstance(v, float) else v for k, v in latency.items()}
                         if latency is not None else None),
        "cpus": os.cpu_count(),
    }
    print(json.dumps(result))
    return 0
