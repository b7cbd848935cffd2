"""``lasernav foxglove``: the live bus served over Foxglove's WebSocket protocol (foxglove-sdk's server).

    lasernav foxglove                       # ws://127.0.0.1:8765, every key of the namespace
    lasernav foxglove --host 0.0.0.0 --port 8765 -e tcp/robot:7447 --mode client

Open Foxglove, "Open connection", Foxglove WebSocket, ``ws://HOST:8765``: the scan, map,
pose, trajectory, path and goal appear in the 3D panel (frames ``map`` and ``base_link``).
Each sample on ``{ns}/**`` is decoded (bad payloads dropped, one rate-limited line) and logged
through the same conversion as ``lasernav export foxglove`` (services/logs/foxglove_convert.py).
Latched keys (map, path, ...) are fetched at start. Stops on Ctrl-C / SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

log = logging.getLogger("lasernav.foxglove")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("foxglove bridge options")
    g.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds (0.0.0.0: every interface)")
    g.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free port, printed at start)")
    g.add_argument("--lidar-yaw-rad", type=float, default=0.0, help="lidar front vs robot +x, CCW [rad]")


def run(args: argparse.Namespace) -> int:
    import foxglove

    from schemas import SchemaError
    from services.logs.foxglove_convert import FoxgloveConverter
    from services.logs.mcap_io import message_types, peek
    from services.logs.record import latched_to_query
    from services.runtime import stop_event
    from services.tools.common import open_tool_bus

    if not (0 <= args.port <= 65535):
        sys.stderr.write("lasernav foxglove: --port must be 0..65535\n")
        return 2
    stop = stop_event()
    ctx = foxglove.Context()
    try:
        server = foxglove.start_server(name="lasernav", host=args.host, port=args.port, context=ctx)
    except Exception as exc:  # address in use / not available
        sys.stderr.write(f"lasernav foxglove: cannot listen on {args.host}:{args.port}: {exc} "
                         f"(pick another --port)\n")
        return 1
    conv = FoxgloveConverter(ctx, lidar_yaw_rad=args.lidar_yaw_rad)
    types = message_types()
    prefix = args.namespace + "/"
    try:
        with open_tool_bus(args, "foxglove", stop) as bus:
            def on_sample(full_key: str, payload: bytes) -> None:
                key = full_key[len(prefix):] if full_key.startswith(prefix) else full_key
                cls = types.get(peek(payload)[0])
                if cls is None:
                    return
                try:
                    msg = cls.decode(payload, full_key)
                except SchemaError as exc:
                    bus.bad.warning(full_key, f"dropped bad payload on '{full_key}': {exc}")
                    return
                conv.handle(key, msg, time.time_ns())

            bus.subscribe_samples("**", on_sample)
            for name in latched_to_query(["**"]):
                for payload in bus.get(name, timeout_s=0.5):
                    on_sample(bus.key(name), payload)
            print(f"foxglove bridge: ws://{args.host}:{server.port} serving '{args.namespace}/**' "
                  f"(open it in Foxglove: Open connection > Foxglove WebSocket)", flush=True)
            stop.wait()
    finally:
        server.stop()
    log.info("foxglove bridge stopped: %s", ", ".join(f"{k} {v}" for k, v in sorted(conv.counts.items())) or "no data")
    return 0
