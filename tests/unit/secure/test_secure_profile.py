"""`lasernav secure init`: the files, their modes, and the ACL derived from DESIGN.md's roles."""

from __future__ import annotations

import json
import stat

import pytest

from services.secure.acl import PUTS, ROLE_OF_SERVICE, ROLES, router_acl
from services.secure.profile import ProfileError, ProfileOptions, init_profile, role_config, service_flags


def _json5(path):
    return json.loads("\n".join(line for line in path.read_text().splitlines() if not line.startswith("//")))


def test_init_writes_private_files_with_distinct_credentials(tmp_path):
    files = init_profile(tmp_path / "p", ProfileOptions(namespace="lab/r1", connect="tcp/10.0.0.5:7447"))
    root = tmp_path / "p"
    assert stat.S_IMODE(root.stat().st_mode) == 0o700
    for name in ("credentials.txt", "router.json5", *(f"{r}.json5" for r in ROLES)):
        assert root / name in files and stat.S_IMODE((root / name).stat().st_mode) == 0o600
    creds = dict(line.split(":", 1) for line in (root / "credentials.txt").read_text().split())
    assert set(creds) == set(ROLES) and len(set(creds.values())) == len(ROLES)
    for role in ROLES:
        body = _json5(role_config(root, role))
        assert body["mode"] == "client" and body["connect"]["endpoints"] == ["tcp/10.0.0.5:7447"]
        assert body["transport"]["auth"]["usrpwd"] == {"user": role, "password": creds[role]}
        assert body["low_pass_filter"][0]["size_limit"] == ProfileOptions().max_message_bytes
    router = _json5(root / "router.json5")
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == str((root / "credentials.txt").resolve())
    assert all(k.startswith("lab/r1/") for rule in router["access_control"]["rules"] for k in rule["key_exprs"])
    with pytest.raises(ProfileError, match="--force"):
        init_profile(root)
    init_profile(root, force=True)
    assert dict(line.split(":", 1) for line in (root / "credentials.txt").read_text().split()) != creds


def test_acl_follows_design_roles():
    acl = router_acl("robot")
    assert acl["default_permission"] == "deny" and acl["enabled"]
    rules = {r["id"]: r for r in acl["rules"]}
    puts = {role: set(rules[f"{role}_put"]["key_exprs"]) if f"{role}_put" in rules else set() for role in ROLES}
    assert puts["viewer"] == set()
    assert "robot/cmd_vel" in puts["base"] and "robot/cmd_vel" not in puts["nav"] | puts["operator"]
    assert {"robot/cmd_vel/planner", "robot/cmd_vel/explore", "robot/pose", "robot/map"} <= puts["nav"]
    assert {"robot/cmd_vel/teleop", "robot/goal", "robot/goal/cancel", "robot/initialpose"} <= puts["operator"]
    queries = {role: set(rules[f"{role}_query"]["key_exprs"]) for role in ROLES}
    assert queries["operator"] == {"robot/**"}  # configs: the operator only
    for role in ("base", "nav", "viewer"):
        assert "robot/*/config/describe" in queries[role] and not any(k.endswith("/config") for k in queries[role])
    for policy in acl["policies"]:
        assert all(rule in rules for rule in policy["rules"])
    assert set(ROLE_OF_SERVICE.values()) <= set(ROLES)
    assert set(PUTS) == set(ROLES)


def test_service_flags_pick_the_role_file(tmp_path):
    init_profile(tmp_path)
    assert service_flags(None, "sim") == []
    assert service_flags(tmp_path, "sim")[1].endswith("base.json5")
    assert service_flags(tmp_path, "planner")[1].endswith("nav.json5")
    assert service_flags(tmp_path, "tui")[1].endswith("operator.json5")
    assert service_flags(tmp_path, "router")[1].endswith("router.json5")
    with pytest.raises(ProfileError, match="secure init"):
        service_flags(tmp_path / "missing", "sim")


def test_log_tool_roles_read_only_or_data_only():
    acl = router_acl("robot")
    rules = {r["id"]: r for r in acl["rules"]}
    assert "recorder_put" not in rules and "recorder_serve" not in rules  # the recorder only reads
    played = set(rules["player_put"]["key_exprs"])
    assert {"robot/scan", "robot/pose", "robot/map", "robot/sim/truth", "robot/odom"} <= played
    for command in ("cmd_vel", "cmd_vel/teleop", "cmd_vel/planner", "cmd_vel/explore", "goal", "goal/cancel",
                    "initialpose", "safety/lock"):
        assert f"robot/{command}" not in played and not any(k.endswith("/**") for k in played)
    assert not any(k.endswith("/config") for k in rules["player_query"]["key_exprs"])
    assert (ROLE_OF_SERVICE["record"], ROLE_OF_SERVICE["foxglove"], ROLE_OF_SERVICE["play"]) == \
        ("recorder", "recorder", "player")
