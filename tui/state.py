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
