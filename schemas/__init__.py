"""lasernav message schemas: typed messages, msgpack encode/decode, Zenoh key names.

Pure Python + numpy + msgpack (no zenoh, no OpenCV): the Raspberry Pi driver imports it.
"""

from . import keys
from .codec import SCHEMA_VERSION, SchemaError
from .keys import MESSAGE_FOR_KEY
from .messages import (ALL_MESSAGES, DEVICE_STATES, EXPLORE_STATES, FLAG_START, NAV_STATES, POSE_STATUSES,
                       SAFETY_STATES, SLAM_MODES, SLAM_STATES, CellGrid, DeviceStatus, ExploreStatus, Goal,
                       Message, NavStatus, OccupancyGrid, Odometry, Path, Pose, SafetyStatus, Scan, SlamStatus,
                       Truth, Twist,
                       device_deg_to_robot_rad, robot_rad_to_device_deg, to_jsonable, wrap_angle)

__all__ = [
    "SCHEMA_VERSION", "SchemaError", "keys", "MESSAGE_FOR_KEY", "ALL_MESSAGES", "DEVICE_STATES", "FLAG_START",
    "NAV_STATES", "CellGrid", "DeviceStatus", "Goal", "Message", "NavStatus", "OccupancyGrid", "Path", "Pose",
    "Scan", "Truth", "Twist", "Odometry", "SlamStatus", "SafetyStatus", "ExploreStatus", "POSE_STATUSES",
    "SLAM_MODES", "SLAM_STATES", "SAFETY_STATES", "EXPLORE_STATES", "device_deg_to_robot_rad", "robot_rad_to_device_deg", "to_jsonable", "wrap_angle",
]
