"""Zenoh key names under the namespace (``{ns}/{name}``) and the message each one carries."""

from __future__ import annotations

from .messages import (CellGrid, DeviceStatus, Goal, Message, NavStatus, OccupancyGrid, Path, Pose, Scan,
                       Truth, Twist)

DEFAULT_NAMESPACE = "robot"

SCAN = "scan"
CMD_VEL = "cmd_vel"
POSE = "pose"
MAP = "map"
GOAL = "goal"
GOAL_CANCEL = "goal/cancel"
PATH = "path"
NAV_STATUS = "nav/status"
PLANNER_CELLS = "planner/cells"
SIM_TRUTH = "sim/truth"
A1M8_STATUS = "a1m8/status"
SLAM_SAVE = "slam/save"
SLAM_RESET = "slam/reset"
ALIVE = "alive"  # liveliness tokens: {ns}/alive/{service}

MESSAGE_FOR_KEY: dict[str, type[Message]] = {
    SCAN: Scan, CMD_VEL: Twist, POSE: Pose, MAP: OccupancyGrid, GOAL: Goal, PATH: Path,
    NAV_STATUS: NavStatus, PLANNER_CELLS: CellGrid, SIM_TRUTH: Truth, A1M8_STATUS: DeviceStatus,
}

LATCHED_KEYS = (MAP, PATH, NAV_STATUS, PLANNER_CELLS, A1M8_STATUS)


def config_key(service: str) -> str:
    """Name of a service's config queryable (``{service}/config``)."""
    return f"{service}/config"


def alive_key(service: str) -> str:
    return f"{ALIVE}/{service}"
