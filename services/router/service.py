"""``lasernav router``: a Zenoh router (zenoh-python session in router mode).

    lasernav router                              # listens on tcp/0.0.0.0:7447
    lasernav router --listen tcp/127.0.0.1:7448  # any endpoint(s), repeatable

Stays up until SIGINT/SIGTERM. Logs its listen endpoints and its Zenoh id. An invalid or
busy endpoint -> one error line, exit 2. Declares the liveliness token ``{ns}/alive/router``.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import re

from services.runtime import stop_event

log = logging.getLogger("lasernav.router")

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The router has no options of its own: use --listen (default tcp/0.0.0.0:7447)."""
    parser.epilog = f"Without --listen the router listens on {DEFAULT_LISTEN}."


def _file_listens(path: str | None) -> bool:
    """True when a --zenoh-config file states listen endpoints (a secure profile's router.json5)."""
    if not path:
        return False
    import zenoh

    try:
        return bool(json.loads(zenoh.Config.from_file(path).get_json("listen/endpoints")))
    except Exception:  # unreadable: zenoh_config() reports it
        return False


def _loopback(endpoint: str) -> bool:
    """True for an endpoint only this machine can reach: loopback addresses and Unix sockets."""
    if endpoint.startswith(("unixsock-stream/", "unixpipe/")):
        return True
    host = endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]").split("#")[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(endpoints: list, conf) -> str | None:
    """One line when the router listens beyond loopback without authentication, else None."""
    from services.bus import _config_value

    exposed = [str(e) for e in endpoints if not _loopback(str(e))]
    if not exposed:
        return None
    usrpwd = _config_value(conf, "transport/auth/usrpwd/dictionary_file")
    mtls = _config_value(conf, "transport/link/tls/enable_mtls")
    if usrpwd or mtls:
        return None
    return (f"router listens on {', '.join(exposed)} WITHOUT authentication: anyone on that network can drive "
            "the robot; use `lasernav secure init DIR` and `--zenoh-config DIR/router.json5` (docs/security.md), "
            "or --listen tcp/127.0.0.1:7447")


def run(args: argparse.Namespace) -> int:
    import zenoh

    from services.bus import Bus, BusError, use_secure_profile, zenoh_config

    args.mode = "router"
    try:
        use_secure_profile(args, "router")
    except BusError as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    if not getattr(args, "listen", None) and not _file_listens(getattr(args, "zenoh_config", None)):
        args.listen = [DEFAULT_LISTEN]
    stop = stop_event()
    try:
        conf = zenoh_config(args)
    except BusError as exc:
        text = re.sub(r" at /\S+", "", str(exc)).replace("\n", " ")
        inner = re.search(r'msg: "(.*?)(?: at /\S+)?"', str(exc))
        if inner:
            text = f"invalid --listen endpoint ({inner.group(1)}); endpoints look like tcp/0.0.0.0:7447"
        log.error("%s", text)
        return EXIT_USAGE
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # zenoh.ZError: invalid endpoint, address in use, ...
        text = str(exc).split(" at /")[0].replace("\n", " ")
        log.error("cannot start the router on %s: %s (is another router already using that port? "
                  "pick another with --listen tcp/0.0.0.0:PORT)", ", ".join(args.listen), text)
        return EXIT_USAGE
    try:
        bus = Bus(session, args.namespace, "router")
    except BusError as exc:
        session.close()
        log.error("%s", exc)
        return EXIT_USAGE
    with bus:
        try:
            endpoints = json.loads(conf.get_json("listen/endpoints"))
        except Exception:  # older/newer config layouts: fall back to the flags
            endpoints = args.listen
        log.info("Zenoh router %s listening on %s", session.info.zid(), ", ".join(map(str, endpoints)))
        warning = exposure_warning(endpoints, conf)
        if warning:
            log.warning("%s", warning)
        stop.wait()
    log.info("router stopped")
    return 0
