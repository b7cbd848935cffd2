"""Pure keyboard teleop: key presses + clock -> robot-frame velocity commands.

Terminals report key *presses* (and auto-repeats) but no releases, so a press
drives for a short window that the terminal's key-repeat renews; when the
repeats stop (key released) the window runs out and one stop is sent.

Keys (teleop_twist_keyboard habits):
  up / down      forward / back (vx)
  left / right   strafe (vy, omnidirectional base) or turn (wz, differential)
  a / d          rotate left (CCW) / right
  space          stop now
  q / z          all speeds x1.1 / /1.1
  w / x          linear speed x1.1 / /1.1
  e / c          angular speed x1.1 / /1.1

Velocities are robot frame: vx forward, vy left [m/s], wz CCW [rad/s].
Time is any monotonic clock in seconds passed in by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple


class Velocity(NamedTuple):
    """Robot-frame command: vx, vy [m/s], wz [rad/s]."""

    vx: float
    vy: float
    wz: float

    @property
    def is_zero(self) -> bool:
        return self.vx == 0.0 and self.vy == 0.0 and self.wz == 0.0


STOP = Velocity(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TeleopOptions:
    """Teleop behaviour.

    kinematics: "omni" (left/right strafe) or "diff" (left/right turn).
    linear_mps, angular_radps: initial speeds [m/s], [rad/s].
    max_linear_mps, max_angular_radps, min_*: bounds for the speed keys.
    step_factor: multiplier per speed key press.
    hold_s: how long a key-repeat keeps a motion alive [s] (release -> stop within this).
    first_hold_s: window of the *first* press [s]; covers the terminal's
        key-repeat delay (typically 0.25-0.6 s) so holding a key never stutters.
    rate_hz: Twist publish rate while driving [Hz].
    """

    kinematics: str = "omni"
    linear_mps: float = 0.3
    angular_radps: float = 1.0
    max_linear_mps: float = 2.0
    max_angular_radps: float = 4.0
    min_linear_mps: float = 0.02
    min_angular_radps: float = 0.05
    step_factor: float = 1.1
    hold_s: float = 0.25
    first_hold_s: float = 0.5
    rate_hz: float = 15.0

    def __post_init__(self) -> None:
        if self.kinematics not in ("omni", "diff"):
            raise ValueError(f"kinematics must be 'omni' or 'diff', got {self.kinematics!r}")
        if not (0.0 < self.hold_s <= self.first_hold_s):
            raise ValueError("need 0 < hold_s <= first_hold_s")
        if not (1.0 <= self.rate_hz <= 100.0):
            raise ValueError("rate_hz must be in [1, 100]")


# motion name -> (linear x, linear y, angular) unit direction
_MOTIONS: dict[str, tuple[int, int, int]] = {
    "forward": (1, 0, 0),
    "back": (-1, 0, 0),
    "strafe_left": (0, 1, 0),
    "strafe_right": (0, -1, 0),
    "turn_left": (0, 0, 1),
    "turn_right": (0, 0, -1),
}
_OPPOSITE = {
    "forward": "back", "back": "forward",
    "strafe_left": "strafe_right", "strafe_right": "strafe_left",
    "turn_left": "turn_right", "turn_right": "turn_left",
}
# speed key -> (linear factor exponent, angular factor exponent)
SPEED_KEYS: dict[str, tuple[int, int]] = {
    "q": (1, 1), "z": (-1, -1),
    "w": (1, 0), "x": (-1, 0),
    "e": (0, 1), "c": (0, -1),
}
STOP_KEYS = ("space", "k")


def motion_keys(kinematics: str) -> dict[str, str]:
    """Key name (Textual's) -> motion name for a base type."""
    keys = {"up": "forward", "down": "back", "a": "turn_left", "d": "turn_right"}
    if kinematics == "omni":
        keys.update({"left": "strafe_left", "right": "strafe_right"})
    else:
        keys.update({"left": "turn_left", "right": "turn_right"})
    return keys


class Teleop:
    """Key-state machine. Feed ``press(key, now_s)``; call ``tick(now_s)`` at ``rate_hz``.

    Both return the Velocity to publish now, or None when nothing should be sent.
    While any motion is alive every tick returns the command; the first tick after
    the last motion expires returns STOP once; then ticks return None.
    """

    def __init__(self, options: TeleopOptions | None = None) -> None:
        self.options = options or TeleopOptions()
        self.linear_mps = self.options.linear_mps
        self.angular_radps = self.options.angular_radps
        self._deadline: dict[str, float] = {}
        self._keys = motion_keys(self.options.kinematics)
        self._sent_moving = False

    # --- queries
    def handles(self, key: str) -> bool:
        return key in self._keys or key in SPEED_KEYS or key in STOP_KEYS

    def active(self, now_s: float) -> bool:
        return any(t > now_s for t in self._deadline.values())

    def velocity(self, now_s: float) -> Velocity:
        """Sum of the live motions at the current speeds."""
        vx = vy = wz = 0.0
        for name, t in self._deadline.items():
            if t > now_s:
                dx, dy, dw = _MOTIONS[name]
                vx += dx * self.linear_mps
                vy += dy * self.linear_mps
                wz += dw * self.angular_radps
        return Velocity(vx, vy, wz)

    def set_kinematics(self, kinematics: str) -> None:
        self.options = replace(self.options, kinematics=kinematics)
        self._keys = motion_keys(kinematics)

    # --- inputs
    def press(self, key: str, now_s: float) -> Velocity | None:
        if key in STOP_KEYS:
            return self.stop()
        if key in SPEED_KEYS:
            self._change_speed(*SPEED_KEYS[key])
            return self._emit(now_s) if self.active(now_s) else None
        motion = self._keys.get(key)
        if motion is None:
            return None
        live = self._deadline.get(motion, -1.0) > now_s
        window = self.options.hold_s if live else self.options.first_hold_s
        self._deadline[motion] = max(self._deadline.get(motion, -1.0), now_s + window)
        self._deadline.pop(_OPPOSITE[motion], None)  # newest direction wins on an axis
        return self._emit(now_s)

    def stop(self) -> Velocity:
        """Drop every motion; the caller publishes the returned STOP."""
        self._deadline.clear()
        self._sent_moving = False
        return STOP

    def tick(self, now_s: float) -> Velocity | None:
        self._deadline = {k: t for k, t in self._deadline.items() if t > now_s}
        if self._deadline:
            return self._emit(now_s)
        if self._sent_moving:
            self._sent_moving = False
            return STOP
        return None

    def _emit(self, now_s: float) -> Velocity:
        v = self.velocity(now_s)
        self._sent_moving = True
        return v

    def _change_speed(self, lin_exp: int, ang_exp: int) -> None:
        o = self.options
        f = o.step_factor
        self.linear_mps = min(max(self.linear_mps * f**lin_exp, o.min_linear_mps), o.max_linear_mps)
        self.angular_radps = min(max(self.angular_radps * f**ang_exp, o.min_angular_radps), o.max_angular_radps)
