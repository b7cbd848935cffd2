"""Ranges and units of every ``lasernav a1m8`` option: the one place they are declared.

``OPTIONS`` (flag destinations) are checked by the CLI for flags, ``--config`` entries and
``LASERNAV_*`` variables; ``LIVE`` (the ``a1m8/config`` names) validate bus patches. The
A1M8 measures 0.15-12 m; the range filter may be set up to 40 m (other RPLIDARs).
Kept free of heavy imports: the driver runs on a Raspberry Pi.
"""

from __future__ import annotations

from services.config import Param

A1M8_RANGE_MIN_M = 0.15
A1M8_RANGE_MAX_M = 12.0
"""The A1M8's specified measuring range [m] (datasheet: 0.15-12 m): the driver's default filter."""

OPTIONS: dict[str, Param] = {
    "scan_mode": Param("express", str, choices=("express", "standard"), help="scan protocol"),
    "baudrate": Param(115200, int, min=9600, max=2_000_000, unit="baud", help="serial speed"),
    "motor_pwm": Param(0, int, min=0, max=1023, unit="duty", help="SET_MOTOR_PWM duty (0 = not sent)"),
    "min_quality": Param(0, int, min=0, max=255, help="lower quality bytes become no return"),
    "range_min": Param(A1M8_RANGE_MIN_M, float, min=0.0, max=2.0, unit="m", help="closer samples become no return"),
    "range_max": Param(A1M8_RANGE_MAX_M, float, min=0.2, max=40.0, unit="m", help="farther samples become no return"),
    "data_timeout": Param(2.0, float, min=0.1, max=60.0, unit="s", help="no valid data this long restarts the scan"),
    "max_speed": Param(1.0, float, min=0.0, max=10.0, unit="m/s",
                       help="standard-mode scene check: fastest the lidar moves between two revolutions"),
    "max_turn": Param(3.0, float, min=0.0, max=20.0, unit="rad/s", help="standard-mode scene check: fastest it turns"),
}

LIVE: dict[str, Param] = {
    "min_quality": OPTIONS["min_quality"],
    "range_min_m": OPTIONS["range_min"],
    "range_max_m": OPTIONS["range_max"],
}
"""Options settable at run time over ``{ns}/a1m8/config`` (SI names)."""
