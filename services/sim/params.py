"""Ranges and units of every ``lasernav sim`` option: the one place they are declared.

The CLI checks flags, ``--config`` entries and ``LASERNAV_*`` variables against ``OPTIONS``
(services/config.py ``check_options``); the ``sim/config`` queryable validates bus patches
with the same specs (``LIVE``: the ones settable at run time). Safety limits (speed limits,
deadman, robot radius) are ``read_only`` over the bus unless ``--allow-limit-changes``.
"""

from __future__ import annotations

import math

from services.config import Param
from services.sim.kinematics import KINEMATICS

OPTIONS: dict[str, Param] = {
    "speed": Param(1.0, float, min=0.01, max=50.0, unit="x", help="sim time / wall time"),
    "rate_hz": Param(7.0, float, min=0.1, max=20.0, unit="Hz", help="scan rate, sim time (below 5 Hz: a failing lidar)"),
    "truth_hz": Param(30.0, float, min=20.0, max=200.0, unit="Hz", help="truth rate, sim time"),
    "seed": Param(0, int, min=0, max=2**32 - 1, help="random seed of the scan model"),
    "kinematics": Param("omni", str, choices=KINEMATICS, help="omni or diff base"),
    "robot_radius_m": Param(0.2, float, min=0.05, max=1.0, unit="m", read_only=True, help="collision radius"),
    "max_vx_mps": Param(0.5, float, min=0.0, max=2.0, unit="m/s", read_only=True, help="|vx| limit"),
    "max_vy_mps": Param(0.5, float, min=0.0, max=2.0, unit="m/s", read_only=True, help="|vy| limit (omni)"),
    "max_wz_radps": Param(1.5, float, min=0.0, max=6.0, unit="rad/s", read_only=True, help="|wz| limit"),
    "deadman_s": Param(0.5, float, min=0.05, max=2.0, unit="s", read_only=True,
                       help="stop after this long without cmd_vel, sim time"),
    "physics_hz": Param(50.0, float, min=50.0, max=1000.0, unit="Hz", help="integration rate, sim time"),
    "noise_std_m": Param(0.005, float, min=0.0, max=0.2, unit="m", help="range noise std, constant part"),
    "noise_std_frac": Param(0.005, float, min=0.0, max=0.1, unit="1", help="range noise std, fraction of range"),
    "dropout_prob": Param(0.0, float, min=0.0, max=1.0, unit="1", help="chance a hit is dropped"),
    "lidar_yaw_rad": Param(0.0, float, min=-math.pi, max=math.pi, unit="rad", help="lidar front vs robot +x, CCW"),
}

LIVE = ("speed", "rate_hz", "truth_hz", "kinematics", "robot_radius_m", "max_vx_mps", "max_vy_mps", "max_wz_radps",
        "deadman_s", "noise_std_m", "noise_std_frac", "dropout_prob")
"""Options settable at run time over ``{ns}/sim/config``."""
