"""services.bus.zenoh_config: the stack's Zenoh defaults, and a user's config file / environment winning."""

from __future__ import annotations

import argparse
import json

import pytest

from services import bus
from services.bus import SHM_THRESHOLD_BYTES, SHM_THRESHOLD_KEY, zenoh_config


def _args(path=None) -> argparse.Namespace:
    return argparse.Namespace(mode="peer", connect=None, listen=None, zenoh_config=str(path) if path else None,
                              no_multicast_scouting=True)


def _threshold(conf) -> int:
    return json.loads(conf.get_json(SHM_THRESHOLD_KEY))


def test_defaults_without_a_file(monkeypatch):
    monkeypatch.setenv("ZENOH_RUNTIME", "()")  # so that monkeypatch restores the caller's value afterwards
    monkeypatch.delenv("ZENOH_RUNTIME")
    conf = zenoh_config(_args())
    assert _threshold(conf) == SHM_THRESHOLD_BYTES
    assert "ZENOH_RUNTIME" not in bus.os.environ  # Zenoh's own thread layout (services.bus.ZENOH_RUNTIME: measured only)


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
