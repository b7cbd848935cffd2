"""``lasernav secure init DIR``: credentials per role and an access-controlled router config.

    lasernav secure init ~/.lasernav/secure                       # usrpwd + ACL, router on tcp/0.0.0.0:7447
    lasernav secure init DIR --connect tcp/192.168.1.10:7447      # the address clients use
    lasernav secure init DIR --tls --host robot.local             # plus mutual TLS (openssl)

Then: ``lasernav router --zenoh-config DIR/router.json5`` and every service with
``--zenoh-config DIR/{role}.json5``, or ``lasernav up --secure DIR``. See docs/security.md.
"""

from __future__ import annotations

import argparse
import logging
import sys

log = logging.getLogger("lasernav.secure")
EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.secure.profile import ProfileOptions

    d = ProfileOptions()
    parser.add_argument("action", choices=("init",), help="init: create the profile directory")
    parser.add_argument("directory", help="where to write credentials and Zenoh configs (created, mode 0700)")
    parser.add_argument("--namespace", default=d.namespace, help="key prefix the ACL protects")
    parser.add_argument("--listen", default=d.listen, help="router listen endpoint (tls/... with --tls)")
    parser.add_argument("--connect", default=d.connect, help="router endpoint the clients connect to")
    parser.add_argument("--tls", action="store_true",
                        help="mutual TLS too: a private CA, a router certificate and one client certificate per role "
                             "(made with openssl)")
    parser.add_argument("--host", action="append", default=None,
                        help="a name or address of the router for its certificate (repeatable; "
                             "default localhost, 127.0.0.1 and the --connect host)")
    parser.add_argument("--max-message-bytes", type=int, default=d.max_message_bytes,
                        help="Zenoh transport limit of one message [bytes]")
    parser.add_argument("--force", action="store_true", help="replace an existing profile (new credentials)")


def run(args: argparse.Namespace) -> int:
    from services.bus import BusError
    from services.secure.profile import ProfileError, ProfileOptions, init_profile
    from services.secure.tls import TlsError

    if not 1024 <= args.max_message_bytes <= 1 << 30:
        log.error("--max-message-bytes %d: must be in 1024 .. %d", args.max_message_bytes, 1 << 30)
        return EXIT_USAGE
    options = ProfileOptions(namespace=args.namespace, listen=args.listen, connect=args.connect, tls=args.tls,
                             hosts=tuple(args.host) if args.host else ProfileOptions().hosts,
                             max_message_bytes=args.max_message_bytes)
    try:
        files = init_profile(args.directory, options, force=args.force)
    except (ProfileError, TlsError, BusError, OSError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    d = args.directory
    sys.stdout.write(f"secure profile in {d} ({len(files)} files, {'usrpwd + mTLS' if args.tls else 'usrpwd'}, "
                     f"namespace '{args.namespace}'):\n"
                     f"  router:   lasernav router --zenoh-config {d}/router.json5\n"
                     f"  base:     lasernav sim --zenoh-config {d}/base.json5   (sim, a1m8, safety)\n"
                     f"  nav:      lasernav slam --zenoh-config {d}/nav.json5   (slam, planner, explore)\n"
                     f"  operator: lasernav tui --zenoh-config {d}/operator.json5 (tui, goal, cancel, ...)\n"
                     f"  viewer:   lasernav tui --zenoh-config {d}/viewer.json5   (read-only)\n"
                     f"  or all at once: lasernav up --secure {d}\n")
    return 0
