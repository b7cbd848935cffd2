"""`lasernav up` keeps its stack to itself: a stranger's peer-mode `lasernav sim` on the same host,
scouting by multicast with the same namespace, does not join it (one scan publisher)."""

from __future__ import annotations

import argparse
import json
import subprocess

import pytest

from schemas import Scan, keys
from tests.conftest import REPO, _env, lasernav_cmd, start_process
from tests.helpers import Collector, free_port, wait_for

pytestmark = pytest.mark.integration


def _peer_bus(name: str):
    from services.bus import Bus

    args = argparse.Namespace(mode="peer", connect=None, listen=None, namespace="robot", zenoh_config=None,
                              no_multicast_scouting=False, connect_wait_s=0.0)
    return Bus.open(args, name)


def test_a_strangers_multicast_peer_does_not_join_up(tmp_path, log_dir):
    port = free_port()
    log_path = tmp_path / "up.log"
    with open(log_path, "wb") as handle:
        up = subprocess.Popen(lasernav_cmd("up", "--headless", "--port", str(port), "--log-dir", str(tmp_path / "logs")),
                              stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO, env=_env())
    stranger = None
    watcher = None
    try:
        wait_for(lambda: "all up" in log_path.read_text() or up.poll() is not None, 60.0, what="all up")
        assert up.poll() is None, log_path.read_text()
        # the stranger: default flags, i.e. peer mode with multicast scouting, same namespace
        stranger = start_process("sim", ["sim", "--map", "maze"], log_dir)
        watcher = _peer_bus("watcher")  # a peer of the stranger's kind: proves multicast works on this host
        heard = Collector(Scan)
        watcher.subscribe(keys.SCAN, Scan, heard)
        try:
            heard.wait(2, 20.0)
        except AssertionError:
            pytest.skip("multicast scouting does not work on this host: two default peers never met")
        out = subprocess.run(lasernav_cmd("status", "--json", "--window-s", "3", "--mode", "client", "--connect",
                                          f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"),
                             capture_output=True, text=True, timeout=60, cwd=REPO, env=_env())
        assert out.returncode == 0, out.stderr
        report = json.loads(out.stdout)
        assert report["publishers"].get("scan") == 1, report["publishers"]
        assert report["shared_keys"] == {}, report["shared_keys"]
    finally:
        if watcher is not None:
            watcher.close()
        if stranger is not None:
            stranger.stop()
        up.terminate()
        up.wait(30)
