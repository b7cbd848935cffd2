"""Roles of the secure profile and the router's Zenoh access control list built from them.

Roles (DESIGN.md, "Additions planned"): **base** (sim, a1m8, the safety layer) puts
``scan``, ``sim/*``, ``a1m8/*``, ``safety/*`` and ``cmd_vel``; **nav** (slam, planner,
explore) puts ``pose``, ``map``, ``path``, ``nav/*``, ``slam/*``, ``explore/*``,
``cmd_vel/planner``, ``cmd_vel/explore``; **operator** (tui, CLI tools) puts
``cmd_vel/teleop``, ``goal``, ``goal/cancel``, ``initialpose`` and may patch configs;
**viewer** puts nothing. Two roles for the log tools: **recorder** (``lasernav record``,
``lasernav foxglove``) only reads, like viewer but with its own password, so a recording box
never holds operator credentials; **player** (``lasernav play``) puts the data keys a log
carries (:data:`PLAY_KEYS`: scans, odometry, poses, maps, paths, statuses, truth) and serves
the latched ones, but no command (``cmd_vel*``, ``goal``, ``initialpose``, ``safety/lock``)
and no config: a replayed log cannot drive the robot. Three additions, each needed by an existing key: nav also owns
``planner/*`` (``planner/cells``, ``planner/config``), operator also puts ``safety/lock``
(the stop button) and ``up/*`` (``lasernav up``'s status).

How Zenoh enforces it (zenoh 1.x ``access_control`` on the router, subjects matched by the
usrpwd username; explicit deny > explicit allow > ``default_permission``, which is deny):

- every role may subscribe to and receive everything under the namespace, and see
  liveliness (egress of every message type, ingress of subscriber declarations);
- ``put``/``delete``, ``declare_queryable`` and ``reply`` are allowed only on the role's
  own keys (a rogue queryable cannot answer gets on another role's latched keys);
- ``liveliness_token`` only on the role's own ``alive/{service}`` names;
- ``query`` (a Zenoh get) is allowed to every role on the read-only queryables (latched
  keys and ``*/config/describe``, which ignores any payload). Zenoh's ACL cannot tell a get
  with a payload from one without, so reading ``{service}/config`` is the same right as
  patching it: only operator may query ``*/config`` (and the command queryables
  ``sim/pose``, ``slam/save``, ``slam/reset``, ``explore/start``, ``explore/stop``), i.e.
  operator may query everything under the namespace. Others read parameters through
  ``config/describe``. Safety limits stay read-only even for operator unless a service was
  started with ``--allow-limit-changes`` (services/config.py).
"""

from __future__ import annotations

from typing import Any

ROLES = ("base", "nav", "operator", "viewer", "recorder", "player")

ROLE_OF_SERVICE = {"sim": "base", "a1m8": "base", "safety": "base",
                   "slam": "nav", "planner": "nav", "explore": "nav",
                   "tui": "operator", "up": "operator", "cli": "operator",
                   "record": "recorder", "foxglove": "recorder", "play": "player"}
"""The role whose credentials each lasernav service uses (the log tools their own roles, the other CLI
tools operator)."""

PLAY_KEYS = ("scan", "odom", "pose", "map", "path", "nav/status", "planner/cells", "sim/truth", "sim/map",
             "a1m8/status", "slam/status", "safety/status", "explore/status", "reference/pose", "log")
"""Keys ``lasernav play`` may republish under the secure profile: data and statuses, no command."""

LATCHED_PLAY_KEYS = ("map", "path", "nav/status", "planner/cells", "sim/map", "a1m8/status", "slam/status",
                     "safety/status", "explore/status")
"""The latched ones among them (play serves their last sample as a queryable, as the live publisher does)."""

PUTS: dict[str, tuple[str, ...]] = {
    "base": ("scan", "cmd_vel", "sim/**", "a1m8/**", "safety/**"),
    "nav": ("pose", "map", "path", "nav/**", "slam/**", "explore/**", "cmd_vel/planner", "cmd_vel/explore",
            "planner/**"),
    "operator": ("cmd_vel/teleop", "goal", "goal/cancel", "initialpose", "safety/lock", "up/**"),
    "viewer": (),
    "recorder": (),
    "player": PLAY_KEYS,
}
"""Keys each role may put on (and serve queryables / reply on), relative to the namespace."""

QUERYABLES: dict[str, tuple[str, ...]] = {
    "base": PUTS["base"],
    "nav": PUTS["nav"],
    "operator": ("tui/**", "up/**"),
    "viewer": (),
    "recorder": (),
    "player": LATCHED_PLAY_KEYS,
}

TOKENS: dict[str, tuple[str, ...]] = {
    "base": ("alive/sim", "alive/a1m8", "alive/safety"),
    "nav": ("alive/slam", "alive/planner", "alive/explore"),
    "operator": ("alive/tui", "alive/up", "alive/cli/**"),
    "viewer": ("alive/tui", "alive/cli/**"),
    "recorder": ("alive/cli/**",),
    "player": ("alive/cli/**",),
}
"""Liveliness tokens each role may declare (``alive/{service}``; CLI tools use ``alive/cli/...``)."""

READ_QUERIES = ("map", "path", "nav/status", "planner/cells", "a1m8/status", "slam/status", "safety/status",
                "explore/status", "sim/map", "up/status", "*/config/describe")
"""Read-only queryables (latched keys, parameter descriptions) every role may get."""

QUERIES: dict[str, tuple[str, ...]] = {
    "base": READ_QUERIES,
    "nav": READ_QUERIES,
    "operator": ("**",),  # configs and command queryables: the operator drives the robot
    "viewer": READ_QUERIES,
    "recorder": READ_QUERIES,
    "player": READ_QUERIES,
}

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


def _keys(namespace: str, names: tuple[str, ...]) -> list[str]:
    return [f"{namespace}/{name}" for name in names]


def router_acl(namespace: str = "robot") -> dict[str, Any]:
    """The router's ``access_control`` section for ``namespace`` (default deny)."""
    rules: list[dict[str, Any]] = [
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": ALL_MESSAGES,
         "key_exprs": [f"{namespace}/**"]},
        {"id": "observe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [f"{namespace}/**"]},
    ]
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["deliver", "observe"], "subjects": list(ROLES)}]
    for role in ROLES:
        own: list[str] = []
        for suffix, messages, names in (("put", ["put", "delete"], PUTS[role]),
                                        ("serve", ["declare_queryable", "reply"], QUERYABLES[role]),
                                        ("token", ["liveliness_token"], TOKENS[role]),
                                        ("query", ["query"], QUERIES[role])):
            if not names:
                continue
            rule_id = f"{role}_{suffix}"
            rules.append({"id": rule_id, "permission": "allow", "flows": ["ingress"], "messages": messages,
                          "key_exprs": _keys(namespace, names)})
            own.append(rule_id)
        policies.append({"id": f"{role}_policy", "rules": own, "subjects": [role]})
    subjects = [{"id": role, "usernames": [role]} for role in ROLES]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
