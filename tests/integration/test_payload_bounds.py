"""Large payloads are bounded at the transport and in decoding: a flood of 10 MB puts from a
plain Zenoh client (no lasernav limits of its own) neither grows the router nor the
simulator without bound, and the simulator still obeys a valid Twist afterwards."""

from __future__ import annotations

import json
import os
import time

import pytest
import zenoh

from schemas import SchemaError, Truth, Twist, keys
from schemas.codec import MAX_PAYLOAD_BYTES, unpack
from services.secure.flood_bench import rss_mb
from tests.helpers import Collector, wait_for


def test_decoder_refuses_oversized_payload_before_unpacking():
    with pytest.raises(SchemaError, match="larger than"):
        unpack(b"\x80" + b"\x00" * MAX_PAYLOAD_BYTES, "robot/scan", "Scan")


def test_flood_of_10_mb_payloads_is_bounded(services, client, router):
    sim = services.start("sim")
    truths = Collector(Truth)
    client.bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    wait_for(lambda: "sim" in client.bus.alive_services(0.5) and truths.items, 30.0, what="sim up")
    time.sleep(1.0)
    before = {"router": rss_mb(router.proc.popen.pid), "sim": rss_mb(sim.popen.pid)}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([router.endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    junk = os.urandom(10_000_000)
    with zenoh.open(conf) as attacker:
        deadline = time.monotonic() + 3.0
        sent = 0
        while time.monotonic() < deadline:
            for key in ("robot/cmd_vel", "robot/goal", "robot/sim/config"):
                attacker.put(key, junk)
                sent += 1
    time.sleep(1.0)
    after = {"router": rss_mb(router.proc.popen.pid), "sim": rss_mb(sim.popen.pid)}
    assert sent > 10
    assert after["sim"] - before["sim"] < 20.0, (before, after)  # nothing reached it
    assert after["router"] - before["router"] < 80.0, (before, after)  # one reassembly per link at most
    start = truths.last
    wait_for(lambda: (client.bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.3, vy=0.0, wz=0.0,
                                                             source="teleop"))
                      or abs(truths.last.x - start.x) + abs(truths.last.y - start.y) > 0.02), 10.0,
             interval_s=0.1, what="sim obeys a Twist after the flood")
    assert sim.alive() and router.proc.alive()
