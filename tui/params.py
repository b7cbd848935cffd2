"""Ranges and units of every ``lasernav tui`` option (the CLI checks flags, ``--config``
entries and ``LASERNAV_*`` variables against ``OPTIONS``; services/config.py ``Param``)."""

from __future__ import annotations

from services.config import Param

OPTIONS: dict[str, Param] = {
    "kinematics": Param("auto", str, choices=("auto", "omni", "diff"), help="base type"),
    "linear_mps": Param(0.3, float, min=0.02, max=2.0, unit="m/s", help="initial linear speed"),
    "angular_radps": Param(1.0, float, min=0.05, max=4.0, unit="rad/s", help="initial angular speed"),
    "max_linear_mps": Param(2.0, float, min=0.02, max=2.0, unit="m/s", help="cap of the speed keys"),
    "max_angular_radps": Param(4.0, float, min=0.05, max=6.0, unit="rad/s", help="cap of the speed keys"),
    "hold_s": Param(0.25, float, min=0.05, max=2.0, unit="s", help="a key-repeat keeps driving this long"),
    "first_hold_s": Param(0.5, float, min=0.05, max=3.0, unit="s", help="window of a first key press"),
    "teleop_rate_hz": Param(15.0, float, min=1.0, max=50.0, unit="Hz", help="Twist rate while driving"),
    "robot_radius_m": Param(0.18, float, min=0.01, max=2.0, unit="m", help="drawn robot radius"),
    "max_fps": Param(15.0, float, min=1.0, max=60.0, unit="Hz", help="map redraw cap"),
}
