"""What the UI knows about the robot right now (UI thread only; no Textual, no Zenoh)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class UiState:
    """Latest messages and local settings shown by the side panel."""

    pose: Any = None  # schemas.Pose (SLAM)
    truth: Any = None  # schemas.Truth (simulator)
    nav: Any = None  # schemas.NavStatus
    device: Any = None  # schemas.DeviceStatus
    safety: Any = None  # schemas.SafetyStatus
    explore: Any = None  # schemas.ExploreStatus
    path: Any = None  # schemas.Path
    cmd: Any = None  # last schemas.Twist seen on cmd_vel (anyone's)
    teleop_cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # our last command (vx, vy, wz)
    kinematics: str = "omni"
    linear_mps: float = 0.3
    angular_radps: float = 1.0
    alive: set[str] = field(default_factory=set)
    gone: set[str] = field(default_factory=set)  # seen alive once, now missing
    measure_m: float | None = None
    mode: str = "goal"
    follow: bool = False
    m_per_px: float = 0.0
    overlays: tuple[str, ...] = ()
    last_warning: str = ""
    map_size: tuple[int, int] | None = None  # (width, height) cells
    map_resolution: float | None = None
    shared_keys: dict[str, int] = field(default_factory=dict)  # keys with > 1 publisher (name -> count)
    remaining_stale: bool = False  # nav.remaining_m is still the previous goal's value (not shown)


class RemainingWatch:
    """Tells when a NavStatus's remaining_m is the previous goal's leftover: the planner may report
    the old value for a new goal until its first control step (shown as '…', not as a distance)."""

    def __init__(self) -> None:
        self._goal: tuple[float, float] | None = None
        self._carried: float | None = None

    def stale(self, status: Any, previous: Any) -> bool:
        goal = status.goal
        key = (round(float(goal.get("x", 0.0)), 3), round(float(goal.get("y", 0.0)), 3)) if goal else None
        if key != self._goal:
            self._carried = previous.remaining_m if previous is not None and self._goal is not None else None
            self._goal = key
        if self._carried is not None and status.remaining_m != self._carried:
            self._carried = None
        return self._carried is not None
