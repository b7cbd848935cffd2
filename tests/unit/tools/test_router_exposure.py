"""The router's warning about listening beyond this machine without authentication."""

import zenoh

from services.router.service import exposure_warning


def test_loopback_and_unix_socket_listeners_are_not_exposed():
    conf = zenoh.Config()
    assert exposure_warning(["tcp/127.0.0.1:7447", "unixsock-stream//tmp/lasernav-up-sock-x/router.sock"], conf) is None
    warning = exposure_warning(["tcp/0.0.0.0:7447", "unixsock-stream//tmp/r.sock"], conf)
    assert warning is not None and "tcp/0.0.0.0:7447" in warning and "unixsock" not in warning
