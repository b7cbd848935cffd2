"""services.bus.zenoh_config: the stack's Zenoh defaults, and a user's config file / environment winning."""

from __future__ import annotations

import argparse
import json

import pytest

from services import bus
from services.bus import SHM_THRESHOLD_BYTES, SHM_THRESHOLD_KEY, ZENOH_RUNTIME, zenoh_config


def _args(path=None) -> argparse.Namespace:
    return argparse.Namespace(mode="peer", connect=None, listen=None, zenoh_config=str(path) if path else None,
                              no_multicast_scouting=True)


def _threshold(conf) -> int:
    return json.loads(conf.get_json(SHM_THRESHOLD_KEY))


def test_defaults_without_a_file(monkeypatch):
    for name in ("ZENOH_RUNTIME", "LASERNAV_ZENOH_RUNTIME_DEFAULT"):
        monkeypatch.setenv(name, "()")  # so that monkeypatch restores the caller's value afterwards
        monkeypatch.delenv(name)
    conf = zenoh_config(_args())
    assert _threshold(conf) == SHM_THRESHOLD_BYTES
    assert bus.os.environ["ZENOH_RUNTIME"] == ZENOH_RUNTIME


def test_the_users_zenoh_runtime_wins(monkeypatch):
    monkeypatch.setenv("ZENOH_RUNTIME", "()")
    zenoh_config(_args())
    assert bus.os.environ["ZENOH_RUNTIME"] == "()"


@pytest.mark.parametrize("body, expect", [
    ({"mode": "client", "connect": {"endpoints": ["tcp/127.0.0.1:7447"]}}, SHM_THRESHOLD_BYTES),  # states none
    ({"transport": {"shared_memory": {"transport_optimization": {"message_size_threshold": 10000}}}}, 10000),
])
def test_a_config_file_gets_our_shm_threshold_unless_it_sets_its_own(tmp_path, body, expect):
    path = tmp_path / "z.json5"
    path.write_text("// a user's file\n" + json.dumps(body))
    assert _threshold(zenoh_config(_args(path))) == expect


def test_a_secure_profile_gets_our_shm_threshold(tmp_path):
    from services.secure.profile import init_profile, role_config

    init_profile(tmp_path / "p")
    conf = zenoh_config(_args(role_config(tmp_path / "p", "nav")))
    assert _threshold(conf) == SHM_THRESHOLD_BYTES
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "nav"  # the file's own settings stay


def test_a_router_keeps_zenohs_layout_and_drops_the_one_inherited_from_lasernav(monkeypatch):
    from services.bus import apply_runtime_default

    monkeypatch.setenv("ZENOH_RUNTIME", "()")
    monkeypatch.delenv("ZENOH_RUNTIME")
    monkeypatch.setenv("LASERNAV_ZENOH_RUNTIME_DEFAULT", "0")
    monkeypatch.delenv("LASERNAV_ZENOH_RUNTIME_DEFAULT")
    apply_runtime_default("router")
    assert "ZENOH_RUNTIME" not in bus.os.environ
    apply_runtime_default("client")  # e.g. `lasernav up`, whose children inherit it
    assert bus.os.environ["ZENOH_RUNTIME"] == ZENOH_RUNTIME
    apply_runtime_default("router")  # `lasernav router` started by it
    assert "ZENOH_RUNTIME" not in bus.os.environ
    monkeypatch.setenv("ZENOH_RUNTIME", ZENOH_RUNTIME)  # the user's own choice, the same text: kept
    apply_runtime_default("router")
    assert bus.os.environ["ZENOH_RUNTIME"] == ZENOH_RUNTIME
