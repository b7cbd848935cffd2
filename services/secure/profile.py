"""``lasernav secure init DIR``: one directory with everything the secure profile needs.

    DIR/credentials.txt     the router's usrpwd dictionary (``user:password`` per role), 0600
    DIR/router.json5        the router's Zenoh config: usrpwd auth, access control (acl.py), limits
    DIR/{role}.json5        one client config per role (base, nav, operator, viewer), 0600:
                            client mode, the router endpoint, the role's user and password
    DIR/tls/                with --tls: ca.pem (+ ca.key), router.pem/.key, {role}.pem/.key

Every lasernav service takes a client config with ``--zenoh-config DIR/{role}.json5``
(:data:`services.secure.acl.ROLE_OF_SERVICE` says which); ``lasernav up --secure DIR`` and
compose's ``secure`` profile do it for you. With --tls the links are TLS with client
certificates (mTLS), and each ACL subject requires both the role's password and a
certificate whose common name is the role.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from services.secure.acl import ROLE_OF_SERVICE, ROLES, router_acl

ROUTER_USER = "router"


class ProfileError(ValueError):
    """The profile directory cannot be created or used."""


@dataclass(frozen=True)
class ProfileOptions:
    """What ``secure init`` writes. Endpoints are Zenoh locators (``tcp/HOST:PORT``, ``tls/HOST:PORT``)."""

    namespace: str = "robot"
    listen: str = "tcp/0.0.0.0:7447"           # the router listens here
    connect: str = "tcp/127.0.0.1:7447"        # clients connect here
    tls: bool = False                          # mutual TLS (listen/connect become tls/...)
    hosts: tuple[str, ...] = ("localhost", "127.0.0.1")  # router certificate names (with --tls)
    max_message_bytes: int = 8 * 1024 * 1024   # larger messages are dropped on every link [bytes]


def role_config(directory: str | os.PathLike, role: str) -> Path:
    """Path of a role's client config (ProfileError if the profile has none)."""
    if role not in ROLES and role != "router":
        raise ProfileError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
    path = Path(directory) / f"{role}.json5"
    if not path.is_file():
        raise ProfileError(f"secure profile '{directory}': {path.name} missing; create it with "
                           f"`lasernav secure init {directory}`")
    return path


def tool_name(service: str) -> str:
    """The name roles are looked up by: ``cli/record-1234`` (a tool's liveliness name) -> ``record``,
    ``slam`` -> ``slam``; an unknown tool -> ``cli`` (operator)."""
    if service.startswith("cli/"):
        tool = service[4:].rsplit("-", 1)[0]
        return tool if tool in ROLE_OF_SERVICE else "cli"
    return service.split("/")[0]


def service_flags(directory: str | os.PathLike | None, service: str) -> list[str]:
    """``["--zenoh-config", DIR/{role}.json5]`` for a lasernav service (``[]`` without a profile)."""
    if not directory:
        return []
    role = "router" if service == "router" else ROLE_OF_SERVICE.get(tool_name(service), "operator")
    return ["--zenoh-config", str(role_config(directory, role).resolve())]


def _write(path: Path, text: str, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)


def _dump(comment: str, body: dict) -> str:
    return "".join(f"// {line}\n" for line in comment.splitlines()) + json.dumps(body, indent=2) + "\n"


def _tls_endpoint(endpoint: str) -> str:
    proto, _, rest = endpoint.partition("/")
    return f"tls/{rest}" if proto == "tcp" else endpoint


def init_profile(directory: str | os.PathLike, options: ProfileOptions = ProfileOptions(),
                 force: bool = False) -> list[Path]:
    """Write the profile; returns the files written. Refuses to overwrite unless ``force``."""
    from services.bus import payload_filter, validate_namespace

    validate_namespace(options.namespace)
    root = Path(directory)
    targets = [root / "credentials.txt", root / "router.json5", *(root / f"{r}.json5" for r in ROLES)]
    existing = [p.name for p in targets if p.exists()]
    if existing and not force:
        raise ProfileError(f"'{root}' already holds a secure profile ({', '.join(existing)}); "
                           "pass --force to replace it (every credential changes)")
    root.mkdir(parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    passwords = {name: secrets.token_urlsafe(18) for name in (ROUTER_USER, *ROLES)}
    written: list[Path] = []
    creds = root / "credentials.txt"
    _write(creds, "".join(f"{role}:{passwords[role]}\n" for role in ROLES), private=True)
    written.append(creds)

    listen, connect = options.listen, options.connect
    acl = router_acl(options.namespace)
    link: dict = {"rx": {"max_message_size": options.max_message_bytes}}
    router_link = dict(link)
    tls_paths: dict[str, tuple[Path, Path]] = {}
    if options.tls:
        from services.secure.tls import make_ca, make_cert

        listen, connect = _tls_endpoint(listen), _tls_endpoint(connect)
        tls_dir = root / "tls"
        tls_dir.mkdir(exist_ok=True)
        ca = make_ca(tls_dir)
        host = urlsplit("x://" + connect.partition("/")[2]).hostname
        hosts = tuple(dict.fromkeys([*options.hosts, *([host] if host else [])]))
        tls_paths["router"] = make_cert(tls_dir, "router", ca, hosts, server=True)
        for role in ROLES:
            tls_paths[role] = make_cert(tls_dir, role, ca)
        router_link["tls"] = {"root_ca_certificate": str(ca[0].resolve()), "enable_mtls": True,
                              "listen_certificate": str(tls_paths["router"][0].resolve()),
                              "listen_private_key": str(tls_paths["router"][1].resolve())}
        for subject in acl["subjects"]:
            subject["cert_common_names"] = [subject["id"]]
        written.extend(sorted(tls_dir.iterdir()))

    router = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": ROUTER_USER, "password": passwords[ROUTER_USER],
                                          "dictionary_file": str(creds.resolve())}},
                      "link": router_link},
        "access_control": acl,
        "low_pass_filter": payload_filter(options.max_message_bytes),
    }
    path = root / "router.json5"
    _write(path, _dump(f"lasernav secure profile: the router (namespace '{options.namespace}').\n"
                       "Start it with: lasernav router --zenoh-config " + str(path), router), private=True)
    written.append(path)
    for role in ROLES:
        client_link = dict(link)
        if options.tls:
            client_link["tls"] = {"root_ca_certificate": str(ca[0].resolve()), "enable_mtls": True,
                                  "connect_certificate": str(tls_paths[role][0].resolve()),
                                  "connect_private_key": str(tls_paths[role][1].resolve())}
        body = {
            "mode": "client",
            "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": role, "password": passwords[role]}}, "link": client_link},
            "low_pass_filter": payload_filter(options.max_message_bytes),
        }
        path = root / f"{role}.json5"
        _write(path, _dump(f"lasernav secure profile: role '{role}' (a Zenoh client of {connect}).\n"
                           f"Use it with: lasernav SERVICE --zenoh-config {path}", body), private=True)
        written.append(path)
    return written
