"""Ranges and units of every ``lasernav planner`` option: the one place they are declared.

The CLI checks flags, ``--config`` entries and ``LASERNAV_*`` variables against ``OPTIONS``;
the ``planner/config`` queryable validates bus patches with the same specs (``LIVE``).
Safety limits (speed limits, robot radius, stop distance) are ``read_only`` over the bus
unless the planner was started with ``--allow-limit-changes``.
"""

from __future__ import annotations

import math

from services.config import Param

OPTIONS: dict[str, Param] = {
    "kinematics": Param("omni", str, choices=("omni", "diff"), help="omni or diff controller"),
    "heuristic": Param("octile", str, choices=("manhattan", "euclidean", "octile"), help="A* heuristic"),
    "connectivity": Param(8, int, choices=(4, 8), help="A* moves"),
    "safety_distance_m": Param(0.20, float, min=0.05, max=1.0, unit="m", help="cell side"),
    "perc_occupancy": Param(25.0, float, min=0.0, max=100.0, unit="%",
                            help="share of blocked pixels that makes a cell occupied"),
    "robot_radius_m": Param(0.20, float, min=0.05, max=1.0, unit="m", read_only=True, help="robot radius"),
    "max_speed_mps": Param(0.40, float, min=0.01, max=2.0, unit="m/s", read_only=True, help="speed limit"),
    "max_wz_radps": Param(1.0, float, min=0.01, max=6.0, unit="rad/s", read_only=True, help="rotation limit"),
    "lookahead_m": Param(1.0, float, min=0.05, max=5.0, unit="m", help="look-ahead"),
    "goal_tolerance_m": Param(0.10, float, min=0.01, max=2.0, unit="m", help="goal tolerance"),
    "slow_down_m": Param(0.6, float, min=0.0, max=5.0, unit="m", help="slow down within this of the goal"),
    "stop_distance_m": Param(0.35, float, min=0.0, max=2.0, unit="m", read_only=True,
                             help="obstacle stop look-ahead (0 = off: lasernav safety alone stops for obstacles)"),
    "blocked_timeout_s": Param(6.0, float, min=0.5, max=600.0, unit="s", help="no-progress time before recovery"),
    "max_recoveries": Param(2, int, min=0, max=20, help="recoveries before blocked"),
    "outside_patience_m": Param(8.0, float, min=0.0, max=1000.0, unit="m",
                                help="a goal outside the map: no_path once the robot drove this far without the map "
                                     "growing towards it (0 = off)"),
    "planner": Param("costmap", str, choices=("costmap", "cells"), help="costmap (default) or the thesis's cells"),
    "unknown": Param("free", str, choices=("free", "lethal"), help="costmap: unknown space free or lethal"),
    "inflation_radius_m": Param(0.70, float, min=0.0, max=5.0, unit="m", help="inflation radius"),
    "cost_scaling_factor": Param(6.0, float, min=0.0, max=100.0, unit="1/m", help="inflation decay"),
    "cost_weight": Param(3.0, float, min=0.0, max=100.0, unit="1", help="inflation cost weight"),
    "lethal_margin_m": Param(0.01, float, min=0.0, max=0.5, unit="m", help="lethal beyond robot radius + this"),
    "pose_timeout_s": Param(0.25, float, min=0.05, max=5.0, unit="s", read_only=True, help="stale pose stop"),
    "rate_hz": Param(15.0, float, min=1.0, max=100.0, unit="Hz", help="control loop / cmd_vel rate"),
    "lidar_yaw_rad": Param(0.0, float, min=-math.pi, max=math.pi, unit="rad", help="lidar front vs robot +x, CCW"),
}

LIVE = ("safety_distance_m", "perc_occupancy", "heuristic", "connectivity", "robot_radius_m", "kinematics",
        "max_speed_mps", "max_wz_radps", "lookahead_m", "goal_tolerance_m", "slow_down_m", "stop_distance_m",
        "blocked_timeout_s", "max_recoveries", "outside_patience_m", "planner", "unknown", "inflation_radius_m", "cost_scaling_factor",
        "cost_weight", "lethal_margin_m", "pose_timeout_s")
"""Options settable at run time over ``{ns}/planner/config``."""
