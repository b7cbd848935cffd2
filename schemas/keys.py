"""Zenoh key names under the namespace (``{ns}/{name}``) and the message each one carries."""

from __future__ import annotations

from .messages import (CellGrid, DeviceStatus, ExploreStatus, Goal, Message, NavStatus, OccupancyGrid, Odometry,
                       Path, Pose, SafetyStatus, Scan, SlamStatus, Truth, Twist)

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
LOG = "log"  # JSON {stamp, service, level, message}: every rate-limited bad-input line of a service
UP_STATUS = "up/status"  # queryable of `lasernav up`: JSON of its children (pid, running, restarts)

# second round (shared/DESIGN.md "Additions planned"); message classes land with their issues
ODOM = "odom"                      # Odometry from a base with encoders -> slam (optional)
INITIALPOSE = "initialpose"        # Pose (map frame) -> slam: set the pose by hand
SLAM_STATUS = "slam/status"        # SlamStatus, latched
SAFETY_STATUS = "safety/status"    # SafetyStatus, latched
SAFETY_LOCK = "safety/lock"        # any payload: the safety layer stops everything (see docs/safety.md)
EXPLORE_STATUS = "explore/status"  # ExploreStatus, latched
EXPLORE_START = "explore/start"    # queryable
EXPLORE_STOP = "explore/stop"      # queryable
REFERENCE_POSE = "reference/pose"  # Pose: a log's reference (ground-truth / corrected) poses (imports, logs)
CMD_VEL_SOURCES = ("teleop", "planner", "explore")  # known sources, highest priority first


def cmd_vel_source_key(source: str) -> str:
    """Key a command source publishes its Twist on (``cmd_vel/{source}``); only the safety
    layer publishes ``cmd_vel`` itself, the command the base obeys."""
    return f"{CMD_VEL}/{source}"

MESSAGE_FOR_KEY: dict[str, type[Message]] = {
    SCAN: Scan, CMD_VEL: Twist, POSE: Pose, MAP: OccupancyGrid, GOAL: Goal, PATH: Path,
    NAV_STATUS: NavStatus, PLANNER_CELLS: CellGrid, SIM_TRUTH: Truth, A1M8_STATUS: DeviceStatus,
    ODOM: Odometry, INITIALPOSE: Pose, SLAM_STATUS: SlamStatus, SAFETY_STATUS: SafetyStatus,
    EXPLORE_STATUS: ExploreStatus, REFERENCE_POSE: Pose,
    **{f"{CMD_VEL}/{source}": Twist for source in CMD_VEL_SOURCES},
}

LATCHED_KEYS = (MAP, PATH, NAV_STATUS, PLANNER_CELLS, A1M8_STATUS, SLAM_STATUS, SAFETY_STATUS, EXPLORE_STATUS)


def config_key(service: str) -> str:
    """Name of a service's config queryable (``{service}/config``)."""
    return f"{service}/config"


def alive_key(service: str) -> str:
    return f"{ALIVE}/{service}"
