"""`lasernav status` hints: nothing alive says what to do; a local router is named with the command."""

from __future__ import annotations

import socket

from services.tools.status import format_table, local_router_hint, up_line


def test_local_router_hint_only_when_one_listens_and_we_looked_elsewhere():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = server.getsockname()[1]
        hint = local_router_hint(None, port)
        assert hint and f"--connect tcp/127.0.0.1:{port}" in hint
        assert local_router_hint([f"tcp/127.0.0.1:{port}"], port) is None
    assert local_router_hint(None, port) is None  # closed now


def test_nothing_alive_table_says_what_to_do_and_up_line():
    text = format_table("robot", set(), {}, 2.0, how="--mode peer", local_hint="  a router answers on X")
    assert "no service answered on namespace 'robot' with --mode peer" in text and "a router answers on X" in text
    up = {"children": {"sim": {"running": True, "restarts": 2}, "slam": {"running": False, "restarts": 0}}}
    assert up_line(up) == "lasernav up: 2 children, restarts: sim 2 (restarting: slam)"
    assert up_line(None) is None
