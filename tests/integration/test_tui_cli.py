"""`lasernav tui` as a user runs it: a real process on a pseudo-terminal, keys as bytes."""

from __future__ import annotations

import fcntl
import os
import struct
import subprocess
import termios
import threading

from schemas import Truth, Twist, keys
from tests.conftest import REPO, _env, lasernav_cmd
from tests.helpers import Collector, wait_for


def _pty_process(args: list[str], cols: int = 80, rows: int = 24):
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    env = _env()
    env["TERM"] = "xterm-256color"
    proc = subprocess.Popen(lasernav_cmd(*args), stdin=slave, stdout=slave, stderr=slave, cwd=REPO, env=env,
                            start_new_session=True)
    os.close(slave)
    screen = bytearray()

    def drain() -> None:  # keep the pty from filling up; keep what was drawn
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                return
            if not chunk:
                return
            screen.extend(chunk)

    threading.Thread(target=drain, daemon=True).start()
    return proc, master, screen


def test_tui_process_drives_and_quits_on_ctrl_q(router, services, client, tmp_path):
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    twists = Collector(Twist)
    client.bus.subscribe(keys.cmd_vel_source_key("teleop"), Twist, twists)  # the TUI's own commands
    services.start("sim", "--map", "generic")
    wait_for(lambda: truths.items, 30.0, what="sim truth")
    proc, master, screen = _pty_process(["tui", "--mode", "client", "--connect", router.endpoint,
                                         "--no-multicast-scouting", "--log-file", str(tmp_path / "tui.log")])
    try:
        wait_for(lambda: "tui" in client.bus.alive_services(0.5), 30.0, interval_s=0.2, what="tui alive")
        wait_for(lambda: b"POSE" in screen or b"DRIVE" in screen, 20.0, what="the side panel drawn")
        for _ in range(10):
            os.write(master, b"\x1b[A")  # cursor up, as a terminal sends it
        twists.wait(1, 10.0, where=lambda t: t.vx > 0 and t.source == "teleop")
        twists.wait(1, 10.0, where=lambda t: t.vx == 0)  # released: one stop
        n = len(twists.items)
        os.write(master, b"\x1b[A\x1b[A")
        twists.wait(n + 1, 10.0)
        os.write(master, b"\x11")  # ctrl+q while driving
        assert proc.wait(15) == 0
        wait_for(lambda: twists.items[-1].vx == 0, 5.0, what="a stop sent on quit")
        wait_for(lambda: "tui" not in client.bus.alive_services(0.5), 10.0, interval_s=0.2, what="tui token gone")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        os.close(master)


def test_up_ends_in_the_tui_and_quitting_it_stops_the_stack(tmp_path):
    """`lasernav up` (no --headless) runs the TUI in front; ctrl+q there stops every child."""
    import argparse

    from services.bus import Bus
    from tests.helpers import free_port

    port = free_port()
    proc, master, screen = _pty_process(["up", "--port", str(port), "--log-dir", str(tmp_path / "logs")], 100, 30)
    args = argparse.Namespace(mode="client", connect=[f"tcp/127.0.0.1:{port}"], listen=None, namespace="robot",
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=30.0)
    try:
        bus = Bus.open(args, "test")
        try:
            wait_for(lambda: "tui" in bus.alive_services(0.5), 60.0, interval_s=0.3, what="the TUI of `up`")
            wait_for(lambda: b"ALIVE" in screen, 20.0, what="the TUI drawn")
            os.write(master, b"\x11")  # ctrl+q in the TUI
            assert proc.wait(30) == 0
        finally:
            bus.close()
        logs = tmp_path / "logs"
        for name in ("sim.log", "router.log"):
            assert (logs / name).exists()
        out = subprocess.run(["pgrep", "-f", f"tcp/127.0.0.1:{port}"], capture_output=True, text=True)
        assert out.stdout.strip() == "", f"children left running: {out.stdout}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        os.close(master)
