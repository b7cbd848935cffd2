"""``lasernav teleop``: drive from the keyboard in any terminal, with teleop_twist_keyboard's keys.

    Moving around:            Holonomic (strafe), hold shift:
       u    i    o               U    I    O
       j    k    l               J    K    L
       m    ,    .               M    <    >
    i/,: forward/back   j/l: turn left/right   u/o/m/.: forward/back while turning
    k or any other key: stop       q/z: all speeds x1.1 / x0.9
    w/x: linear speed x1.1 / x0.9  e/c: angular speed x1.1 / x0.9      Ctrl-C: stop and quit

A key drives for ``--key-timeout-s`` (renewed by the terminal's key repeat, so holding a key
drives and releasing it stops), like teleop_twist_keyboard's ``key_timeout``. Commands go
out at ``--rate-hz`` as Twist (robot frame: vx forward, vy left [m/s], wz CCW [rad/s],
source ``teleop``) on ``cmd_vel/teleop`` when a ``safety`` service is alive (it muxes and
limits every command source and alone drives ``cmd_vel``), else on ``cmd_vel``; ``--key``
picks one. The simulator's deadman stops the robot if this process dies. Needs a terminal
(stdin a TTY).
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import sys
import time
from dataclasses import dataclass

from schemas import Twist, keys
from services import runtime
from services.tools.common import open_tool_bus, positive_float

log = logging.getLogger("lasernav.teleop")
EXIT_USAGE = 2
SAFETY_KEY = keys.cmd_vel_source_key("teleop")  # with a safety layer: it muxes and limits the sources

# teleop_twist_keyboard's moveBindings: key -> (x, y, th) unit directions (its z keys t/b: no z here)
MOVE_BINDINGS: dict[str, tuple[int, int, int]] = {
    "i": (1, 0, 0), "o": (1, 0, -1), "j": (0, 0, 1), "l": (0, 0, -1), "u": (1, 0, 1), ",": (-1, 0, 0),
    ".": (-1, 0, 1), "m": (-1, 0, -1),
    "O": (1, -1, 0), "I": (1, 0, 0), "J": (0, 1, 0), "L": (0, -1, 0), "U": (1, 1, 0), "<": (-1, 0, 0),
    ">": (-1, -1, 0), "M": (-1, 1, 0),
}
# speedBindings: key -> (linear factor, angular factor)
SPEED_BINDINGS: dict[str, tuple[float, float]] = {
    "q": (1.1, 1.1), "z": (0.9, 0.9), "w": (1.1, 1.0), "x": (0.9, 1.0), "e": (1.0, 1.1), "c": (1.0, 0.9),
}


@dataclass
class KeyboardTeleop:
    """Key presses + clock -> Twist components (pure). ``press`` then ``tick`` at the publish rate."""

    speed_mps: float = 0.5
    turn_radps: float = 1.0
    key_timeout_s: float = 0.6
    max_speed_mps: float = 2.0
    max_turn_radps: float = 4.0
    direction: tuple[int, int, int] = (0, 0, 0)
    until_s: float = -1.0
    moving_sent: bool = False

    def press(self, key: str, now_s: float) -> None:
        if key in MOVE_BINDINGS:
            self.direction = MOVE_BINDINGS[key]
            self.until_s = now_s + self.key_timeout_s
        elif key in SPEED_BINDINGS:
            lin, ang = SPEED_BINDINGS[key]
            self.speed_mps = min(self.speed_mps * lin, self.max_speed_mps)
            self.turn_radps = min(self.turn_radps * ang, self.max_turn_radps)
        else:  # teleop_twist_keyboard: anything else stops
            self.direction = (0, 0, 0)
            self.until_s = -1.0

    def command(self, now_s: float) -> tuple[float, float, float]:
        """(vx, vy, wz) to drive now [m/s, m/s, rad/s]."""
        if now_s >= self.until_s:
            return 0.0, 0.0, 0.0
        x, y, th = self.direction
        return x * self.speed_mps, y * self.speed_mps, th * self.turn_radps

    def tick(self, now_s: float) -> tuple[float, float, float] | None:
        """The command to publish now, or None (already stopped, nothing to send)."""
        vx, vy, wz = self.command(now_s)
        moving = bool(vx or vy or wz)
        if moving:
            self.moving_sent = True
            return vx, vy, wz
        if self.moving_sent:
            self.moving_sent = False
            return 0.0, 0.0, 0.0
        return None

    def status(self) -> str:
        return f"currently: speed {self.speed_mps:.2f} m/s  turn {self.turn_radps:.2f} rad/s"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speed-mps", type=positive_float, default=0.5, help="initial linear speed [m/s]")
    parser.add_argument("--turn-radps", type=positive_float, default=1.0, help="initial angular speed [rad/s]")
    parser.add_argument("--key-timeout-s", type=positive_float, default=0.6,
                        help="a key drives this long; the terminal's key repeat renews it [s]")
    parser.add_argument("--rate-hz", type=positive_float, default=10.0, help="publish rate while driving [Hz]")
    parser.add_argument("--key", default=None,
                        help=f"key the Twist goes on, under the namespace (default: {SAFETY_KEY} when a safety "
                             f"service is alive, else {keys.CMD_VEL})")


def run(args: argparse.Namespace) -> int:
    if not sys.stdin.isatty():
        sys.stderr.write("lasernav teleop: needs a terminal (stdin is not a TTY); to script commands use "
                         "`lasernav pub cmd_vel '{\"vx\": 0.2}' --rate-hz 10`\n")
        return EXIT_USAGE
    import termios
    import tty

    stop = runtime.stop_event()
    teleop = KeyboardTeleop(speed_mps=args.speed_mps, turn_radps=args.turn_radps, key_timeout_s=args.key_timeout_s)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    with open_tool_bus(args, "teleop", stop) as bus:
        if args.key is None:
            args.key = SAFETY_KEY if "safety" in bus.alive_services(timeout_s=1.0) else keys.CMD_VEL

        def send(v: tuple[float, float, float]) -> None:
            bus.publish(args.key, Twist(stamp=time.time(), vx=v[0], vy=v[1], wz=v[2], source="teleop"))

        print(__doc__.split("\n\n")[1].rstrip() + "\n", flush=True)
        print(f"publishing on {bus.key(args.key)}; {teleop.status()}", flush=True)
        try:
            tty.setcbreak(fd)  # one key at a time, no echo; Ctrl-C still raises SIGINT
            period = 1.0 / args.rate_hz
            while not stop.is_set():
                ready, _, _ = select.select([fd], [], [], period)
                now = time.monotonic()
                if ready:
                    data = os.read(fd, 64).decode("utf-8", "ignore")
                    if not data:
                        break  # terminal closed
                    for ch in data:
                        before = (teleop.speed_mps, teleop.turn_radps)
                        teleop.press(ch, now)
                        if (teleop.speed_mps, teleop.turn_radps) != before:
                            print(teleop.status(), flush=True)
                command = teleop.tick(now)
                if command is not None:
                    send(command)
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            send((0.0, 0.0, 0.0))
    return 0
