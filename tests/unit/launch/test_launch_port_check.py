"""`up`'s port check: TIME_WAIT leftovers of a stopped stack do not count as busy, a listener does."""

from __future__ import annotations

import socket

from services.launch.up import _port_free


def _time_wait_port() -> int:
    """A port whose listener is closed and whose accepted connection the server closed first
    (the server side goes to TIME_WAIT, as a router's does when a stack stops)."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    conn, _ = server.accept()
    conn.close()        # active close on the server's port: TIME_WAIT there
    client.recv(1)      # sees EOF
    client.close()
    server.close()
    return port


def test_port_with_connections_in_time_wait_is_free():
    port = _time_wait_port()
    plain = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:  # the old check (bind without SO_REUSEADDR) would have called this busy
        plain.bind(("127.0.0.1", port))
        plain_ok = True
    except OSError:
        plain_ok = False
    finally:
        plain.close()
    assert not plain_ok, "test setup: expected the port to be in TIME_WAIT"
    assert _port_free(port)


def test_port_with_a_listener_is_busy():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        assert not _port_free(server.getsockname()[1])
