"""services.bus against a real router process: subscribe safety, latched topics, config, liveliness."""

from __future__ import annotations

import json
import re

import msgpack
import pytest

from schemas import Pose, Twist, keys
from services.config import Param, ServiceConfig
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for


def test_publish_subscribe_and_bad_payload_is_logged_and_dropped(router, client, caplog):
    other = open_client_bus(router, name="other")
    try:
        got = Collector(Twist)
        other.subscribe(keys.CMD_VEL, Twist, got)
        wait_for(lambda: (client.bus.publish(keys.CMD_VEL, Twist(1.0, 0.1)) or True) and got.items, 5.0,
                 what="first Twist")
        with caplog.at_level("WARNING"):
            client.bus.publish(keys.CMD_VEL, b"\x00garbage")
            client.bus.publish(keys.CMD_VEL, msgpack.packb({"v": 1, "stamp": 1.0, "vx": float("nan")}))
            client.bus.publish(keys.CMD_VEL, Twist(2.0, 0.5, source="planner"))
            got.wait(where=lambda m: m.source == "planner")
        warnings = [r.getMessage() for r in caplog.records if "dropped bad payload" in r.getMessage()]
        assert warnings and "robot/cmd_vel" in warnings[0]
        assert other.bad.counts["robot/cmd_vel"] == 2
        assert all(m.vx == m.vx for m in got.items)  # no NaN got through
    finally:
        other.close()


def test_latched_topic_answers_late_get(router, client):
    latched = client.bus.latched(keys.POSE)
    early = open_client_bus(router, name="early")
    try:
        assert early.get(keys.POSE, timeout_s=1.0) == []
    finally:
        early.close()
    latched.put(Pose(1.0, 7, 1.5, -2.0, 0.3))
    late = open_client_bus(router, name="late2")
    try:
        pose = late.get_latest(keys.POSE, Pose, timeout_s=2.0)
        assert pose is not None and pose.seq == 7 and pose.x == 1.5
    finally:
        late.close()


def test_config_queryable_get_patch_and_error(router, client):
    changes = []
    cfg = ServiceConfig({"speed": Param(1.0, float, min=0.1, max=20.0, help="sim speed factor"),
                         "heuristic": Param("octile", str, choices=("manhattan", "euclidean", "octile"))},
                        on_change=changes.append)
    client.bus.serve_config(cfg)
    other = open_client_bus(router, name="ui")
    try:
        name = keys.config_key("test")
        assert json.loads(other.get(name)[0]) == {"speed": 1.0, "heuristic": "octile"}
        assert json.loads(other.get(name, json.dumps({"speed": 4}).encode())[0])["speed"] == 4.0
        assert json.loads(other.get(name, msgpack.packb({"heuristic": "euclidean"}))[0])["heuristic"] == "euclidean"
        bad = other.query(name, json.dumps({"speed": 100}).encode())
        assert len(bad) == 1 and not bad[0].ok and "speed" in json.loads(bad[0].payload)["error"]
        unknown = other.query(name, b'{"warp": 1}')
        assert not unknown[0].ok and "warp" in json.loads(unknown[0].payload)["error"]
        assert cfg.get() == {"speed": 4.0, "heuristic": "euclidean"}
        assert len(changes) == 2
        described = json.loads(other.get(name + "/describe")[0])
        assert described["heuristic"]["choices"] == ["manhattan", "euclidean", "octile"]
    finally:
        other.close()


def test_int_param_rejects_non_finite_numbers_with_a_config_error():
    from services.config import ConfigError

    param = Param(2, int, min=0, max=20)
    for bad in (float("inf"), float("-inf"), float("nan"), 2.5):  # int(inf) alone raises OverflowError
        with pytest.raises(ConfigError, match="'n'"):
            param.validate("n", bad)
    assert param.validate("n", 3.0) == 3


def test_request_map_nested_too_deep_is_a_config_error():
    from services.bus import decode_map
    from services.config import ConfigError

    with pytest.raises(ConfigError, match="not valid JSON"):
        decode_map(b'{"speed": ' + b"[" * 100000)  # json raises RecursionError, not JSONDecodeError


def test_liveliness_tokens_appear_and_vanish(router, client):
    seen: dict[str, bool] = {}
    client.bus.watch_alive(lambda name, alive: seen.__setitem__(name, alive))
    other = open_client_bus(router, name="planner")
    wait_for(lambda: "planner" in client.bus.alive_services(), 5.0, what="planner token")
    wait_for(lambda: seen.get("planner") is True, 5.0, what="liveliness PUT")
    other.close()
    wait_for(lambda: seen.get("planner") is False, 5.0, what="liveliness DELETE")
    assert "planner" not in client.bus.alive_services()


def test_client_mode_without_router_fails_with_a_clear_message():
    import argparse

    from services.bus import Bus, BusError

    args = argparse.Namespace(mode="client", connect=["tcp/127.0.0.1:1"], listen=None, namespace="robot",
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=0.5)
    with pytest.raises(BusError, match="is a router running there"):
        Bus.open(args, "x")


def test_bad_namespace_rejected():
    from services.bus import BusError, validate_namespace

    for bad in ("", "/robot", "robot/", "ro*bot", "a//b"):
        with pytest.raises(BusError):
            validate_namespace(bad)
    assert validate_namespace("lab/robot1") == "lab/robot1"


def _native_thread_name() -> str:
    import threading

    with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
        return f.read().strip()


def test_callbacks_run_on_zenohs_receive_thread_and_refuse_queries(router, client):
    """Bus subscribers run on Zenoh's receive thread ('rx-N' / 'app-N': no hand-off to a Python thread); a query
    from there could only time out (its reply needs that thread), so it raises at once; with
    direct=False the callback has zenoh-python's own thread, and a query from it is answered."""
    from services.bus import BusError

    client.bus.latched("probe/latched").put(b"answer")
    other = open_client_bus(router, name="other")
    try:
        direct: list = []
        indirect: list = []

        def on_direct(_payload: bytes) -> None:
            try:
                answer = other.get("probe/latched", timeout_s=2.0)
            except BusError as exc:
                answer = exc
            direct.append((_native_thread_name(), answer))

        def on_indirect(_payload: bytes) -> None:
            indirect.append((_native_thread_name(), other.get("probe/latched", timeout_s=2.0)))

        other.subscribe_raw("probe/direct", on_direct)
        other.subscribe_raw("probe/indirect", on_indirect, direct=False)
        wait_for(lambda: (client.bus.publish("probe/direct", b"x") or True) and direct, 5.0, what="direct sample")
        wait_for(lambda: (client.bus.publish("probe/indirect", b"x") or True) and indirect, 10.0,
                 what="indirect sample")
        # Zenoh's receive workers: 'rx-N', or 'app-N' under services.bus.ZENOH_RUNTIME (rx on app's runtime)
        zenoh_worker = re.compile(r"(rx|app)-\d+")
        thread, answer = direct[0]
        assert zenoh_worker.fullmatch(thread), thread
        assert isinstance(answer, BusError) and "subscriber callback" in str(answer)
        thread, answer = indirect[0]
        assert not zenoh_worker.fullmatch(thread), thread
        assert answer == [b"answer"]
    finally:
        other.close()


def test_only_payloads_over_64_kb_go_through_shared_memory(router, client):
    """services.bus raises Zenoh's shared-memory threshold (3 kB) to SHM_THRESHOLD_BYTES: a Scan-sized
    payload crosses the socket, a raw-grid-sized one goes through shared memory (via the router; the
    pool is made lazily, so the first big ones may still be copied)."""
    from services.bus import SHM_THRESHOLD_BYTES

    other = open_client_bus(router, name="other")
    seen: list[tuple[int, bool]] = []
    try:
        sub = other.session.declare_subscriber(
            other.key("probe/shm"), lambda s: seen.append((len(s.payload), s.payload.as_shm() is not None)))
        small, big = 5000, SHM_THRESHOLD_BYTES + 40_000
        wait_for(lambda: (client.bus.publish("probe/shm", bytes(small)) or True) and len(seen) >= 20, 10.0,
                 what="20 small samples")
        wait_for(lambda: (client.bus.publish("probe/shm", bytes(big)) or True) and (big, True) in seen, 10.0,
                 what="a big sample through shared memory")
        assert {shm for size, shm in seen if size == small} == {False}
        sub.undeclare()
    finally:
        other.close()


def _open_service_bus(router, name: str, announce: bool):
    import argparse

    from services.bus import Bus

    args = argparse.Namespace(mode="client", connect=[router.endpoint], listen=None, namespace="robot",
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=10.0)
    return Bus.open(args, name, announce=announce)


def test_a_put_sent_the_moment_a_service_shows_alive_is_heard(router, client):
    """Services declare their liveliness token after their subscribers (announce=False, then
    announce()): a client that puts once, as soon as it sees the token, is heard every time
    (what `lasernav goal` does with the planner)."""
    rounds = 12
    heard = {i: Collector(Twist) for i in range(rounds)}

    def on_alive(service: str, alive: bool) -> None:
        if alive and service.startswith("probe-svc-"):
            client.bus.publish(f"probe/ready/{service}", Twist(1.0, 0.1))   # once, on the token

    client.bus.watch_alive(on_alive)
    for i in range(rounds):
        svc = _open_service_bus(router, f"probe-svc-{i}", announce=False)
        try:
            assert f"probe-svc-{i}" not in client.bus.alive_services(0.3)      # held back
            svc.subscribe(f"probe/ready/probe-svc-{i}", Twist, heard[i])
            svc.announce()
            svc.announce()                                                    # once only
            heard[i].wait(1, timeout_s=10.0)
        finally:
            svc.close()
