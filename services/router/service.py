"""``lasernav router``: a Zenoh router for compose, ``lasernav up`` and networks without multicast."""

from __future__ import annotations

import argparse
import logging

from services import runtime
from services.bus import BusError, open_session

log = logging.getLogger("lasernav.router")

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.set_defaults(router_defaults=True)


def run(args: argparse.Namespace) -> int:
    args.mode = "router"
    if not args.listen:
        args.listen = [DEFAULT_LISTEN]
    stop = runtime.stop_event()
    try:
        session = open_session(args, stop)
    except BusError as exc:
        log.error("%s (is another router already listening there? pick another port with --listen tcp/0.0.0.0:PORT)",
                  exc)
        return 2
    try:
        token = session.liveliness().declare_token(f"{args.namespace}/alive/router")
        log.info("Zenoh router %s listening on %s", session.zid(), ", ".join(args.listen))
        stop.wait()
        token.undeclare()
    finally:
        session.close()
    return 0
