"""Property-based fuzzing (hypothesis) of every subscribed key and every config queryable of a
real stack: router + sim + slam + planner, each its own process.

Inputs: raw bytes, truncated/bit-flipped real messages, real messages with fields deleted,
retyped or set to extreme values (NaN, inf, 1e308, huge ints, long strings, nested lists),
JSON objects; config patches with real parameter names and hostile values, as JSON and as
msgpack. Afterwards: 0 crashes (every process alive, no traceback, no handler failure in any
log), 0 wedged services (the sim obeys a valid Twist, the planner answers a valid goal, SLAM
still publishes poses, every config queryable answers) and bounded memory.

Size: ``LASERNAV_FUZZ_SCALE`` (default 1: ~3000 inputs, about a minute on 2 cores; CI).
Deterministic: ``derandomize=True``, no example database.
"""

from __future__ import annotations

import json
import math
import os
import re
import time

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import Goal, NavStatus, Pose, Truth, Twist, keys
from services.secure.flood_bench import rss_mb
from tests.conftest import Router, Services, _port_open, open_client_bus, start_process
from tests.helpers import Collector, free_port, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.fuzz]

HANDLER_FAILURE = re.compile(r"(handler for|query on) '[^']*' failed")
"""services/bus.py's line when a callback raised: a bug, never an answer to bad input."""
SCALE = float(os.environ.get("LASERNAV_FUZZ_SCALE", "1"))
START = "2.0,2.0,0.0"
SUBSCRIBED = sorted({keys.SCAN, keys.CMD_VEL, keys.POSE, keys.MAP, keys.GOAL, keys.GOAL_CANCEL, keys.INITIALPOSE,
                     keys.ODOM, *(keys.cmd_vel_source_key(s) for s in keys.CMD_VEL_SOURCES), keys.SAFETY_LOCK})
"""Every key a service of this stack subscribes (and the second-round keys they will)."""
CONFIG_SERVICES = ("sim", "slam", "planner")
QUERYABLES = ("sim/pose", keys.SLAM_RESET)
"""Command queryables fuzzed besides the configs (slam/save writes files: see docs/security.md)."""


def _settings(examples: int):
    return settings(max_examples=max(1, int(examples * SCALE)), deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


class Stack:
    """Router + sim + slam + planner processes and a client bus, shared by the module's tests."""

    def __init__(self, log_dir):
        port = free_port()
        self.router_proc = start_process("router", ["router", "--listen", f"tcp/127.0.0.1:{port}",
                                                    "--no-multicast-scouting"], log_dir)
        wait_for(lambda: _port_open(port) or not self.router_proc.alive(), 15.0, what="router port")
        self.router = Router(port, self.router_proc)
        self.services = Services(self.router, log_dir)
        self.services.start("sim", "--map", "maze", "--start", START)
        self.services.start("slam", "--initial-pose", START)
        self.services.start("planner")
        self.bus = open_client_bus(self.router, name="cli/fuzz")
        wait_for(lambda: {"sim", "slam", "planner"} <= self.bus.alive_services(0.5), 60.0, what="stack up")
        self.templates = self._templates()
        self.params = {s: json.loads(self.bus.get(keys.config_key(s) + "/describe", timeout_s=5.0)[0])
                       for s in CONFIG_SERVICES}
        self.original = {s: {n: p["value"] for n, p in spec.items()} for s, spec in self.params.items()}
        self._warm_up()
        self.rss_before = self.rss()

    def _warm_up(self) -> None:
        """One valid goal first (the planner compiles its A* on the first plan), so the memory
        baseline is a working stack's."""
        status = Collector(NavStatus)
        self.bus.subscribe(keys.NAV_STATUS, NavStatus, status)
        self.bus.publish(keys.GOAL, Goal(x=2.6, y=2.0, stamp=time.time()))
        wait_for(lambda: status.last is not None and status.last.state in ("navigating", "reached", "no_path"),
                 60.0, what="warm-up goal")
        self.bus.publish(keys.GOAL_CANCEL, b"{}")
        time.sleep(1.0)

    def procs(self):
        return [self.router_proc, *self.services.procs]

    def rss(self) -> dict[str, float]:
        return {p.name: rss_mb(p.popen.pid) for p in self.procs()}

    def _templates(self) -> dict[str, dict]:
        """One real decoded message per key (captured from the stack, or built)."""
        seen: dict[str, bytes] = {}
        self.bus.subscribe_samples("**", lambda key, payload: seen.setdefault(key.split("/", 1)[1], payload))
        wait_for(lambda: {keys.SCAN, keys.POSE, keys.SIM_TRUTH} <= set(seen), 30.0, what="live messages")
        grid = self.bus.get(keys.MAP, timeout_s=5.0)
        out = {k: msgpack.unpackb(v, raw=False) for k, v in seen.items() if v[:1] != b"{"}
        if grid:
            out[keys.MAP] = msgpack.unpackb(grid[0], raw=False)
        now = time.time()
        twist = msgpack.unpackb(Twist(stamp=now, vx=0.1, vy=0.0, wz=0.0).encode(), raw=False)
        out.update({keys.GOAL: msgpack.unpackb(Goal(x=2.5, y=2.0, stamp=now).encode(), raw=False),
                    keys.INITIALPOSE: out[keys.POSE], keys.CMD_VEL: twist,
                    **{keys.cmd_vel_source_key(s): twist for s in keys.CMD_VEL_SOURCES}})
        return out

    def close(self):
        self.bus.close()
        self.services.stop_all()
        self.router_proc.stop(timeout_s=15.0)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("fuzz-logs")
    s = Stack(log_dir)
    yield s
    s.close()


# -- strategies -----------------------------------------------------------------------------------

LONG_TEXT = "x" * 5000
hostile_numbers = st.one_of(st.sampled_from([0, -1, 1, 2**31, -2**63, 2**64 - 1]),
                            st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0]),
                            st.integers(-2**63, 2**64 - 1), st.floats(allow_nan=True, allow_infinity=True))
"""Numbers msgpack can carry (its ints are 64-bit)."""
hostile_scalars = st.one_of(st.none(), st.booleans(), hostile_numbers, st.text(max_size=40),
                            st.binary(max_size=200), st.just(LONG_TEXT))
hostile_values = st.recursive(hostile_scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                                       st.dictionaries(st.text(max_size=8), inner,
                                                                                       max_size=5)),
                              max_leaves=12)


@st.composite
def mutated_message(draw, template: dict) -> bytes:
    """A real message with some fields deleted, retyped or extreme, or its bytes damaged."""
    body = dict(template)
    names = sorted(body)
    kind = draw(st.sampled_from(["fields", "fields", "delete", "bytes", "arrays"]))
    if kind == "fields":
        for name in draw(st.lists(st.sampled_from(names + ["zz_extra"]), min_size=1, max_size=4)):
            body[name] = draw(hostile_values)
    elif kind == "delete":
        for name in draw(st.lists(st.sampled_from(names), min_size=1, max_size=3)):
            body.pop(name, None)
    elif kind == "arrays":  # binary arrays of the wrong length / garbage
        for name in [n for n in names if isinstance(body[n], (bytes, bytearray))] or names[:1]:
            body[name] = draw(st.binary(max_size=3000))
    packed = msgpack.packb(body, use_bin_type=True)
    if kind == "bytes":
        cut = draw(st.integers(0, len(packed)))
        flips = draw(st.lists(st.integers(0, max(0, cut - 1)), max_size=8))
        damaged = bytearray(packed[:cut])
        for i in flips:
            if damaged:
                damaged[i] ^= 0xFF
        return bytes(damaged)
    return packed


def payloads_for(template: dict | None):
    options = [st.binary(max_size=512),
               st.dictionaries(st.sampled_from(["x", "y", "theta", "stamp", "vx", "wz"]), hostile_values,
                               max_size=4).map(lambda d: json.dumps(d, default=str).encode()),
               hostile_values.map(lambda v: msgpack.packb(v, use_bin_type=True))]
    if template is not None:
        options += [mutated_message(template)] * 3
    return st.one_of(*options)


def check_alive(stack: Stack) -> None:
    for proc in stack.procs():
        assert proc.alive(), f"{proc.name} died:\n{proc.log()[-3000:]}"


# -- the fuzz tests -------------------------------------------------------------------------------

@pytest.mark.parametrize("key", SUBSCRIBED)
def test_fuzz_subscribed_key(stack, key):
    template = stack.templates.get(key)

    @_settings(150)
    @given(payload=payloads_for(template))
    def fuzz(payload):
        stack.bus.publish(key, payload)

    fuzz()
    check_alive(stack)


@pytest.mark.parametrize("service", CONFIG_SERVICES)
def test_fuzz_config_queryable(stack, service):
    names = sorted(stack.params[service])
    patch = st.dictionaries(st.sampled_from(names + ["no_such_param"]), hostile_values, min_size=1, max_size=4)
    encoded = st.one_of(patch.map(lambda d: json.dumps(d, default=str).encode()),
                        patch.map(lambda d: msgpack.packb(d, use_bin_type=True)), st.binary(max_size=300))
    answered = []

    @_settings(200)
    @given(payload=encoded)
    def fuzz(payload):
        replies = stack.bus.query(keys.config_key(service), payload, timeout_s=5.0)
        answered.append(len(replies) == 1)

    fuzz()
    assert all(answered), f"{service}/config left {answered.count(False)} queries unanswered"
    # restore what the fuzz may have set (within range): the next checks need a sane stack
    reply = stack.bus.query(keys.config_key(service), json.dumps(stack.original[service]).encode(), timeout_s=5.0)
    assert reply and reply[0].ok, reply
    check_alive(stack)


@pytest.mark.parametrize("name", QUERYABLES)
def test_fuzz_command_queryable(stack, name):
    body = st.dictionaries(st.sampled_from(["x", "y", "theta", "path", "zz"]), hostile_values, max_size=4)
    encoded = st.one_of(body.map(lambda d: json.dumps(d, default=str).encode()),
                        body.map(lambda d: msgpack.packb(d, use_bin_type=True)), st.binary(max_size=200))

    @_settings(60)
    @given(payload=encoded)
    def fuzz(payload):
        assert len(stack.bus.query(name, payload, timeout_s=10.0)) == 1

    fuzz()
    check_alive(stack)


def test_zz_stack_still_serves_after_fuzzing(stack):
    """Runs last (name order): valid Twist and goal are obeyed, poses flow, memory bounded, clean logs."""
    check_alive(stack)
    bus = stack.bus
    # put the robot back where SLAM expects it
    assert bus.query("sim/pose", json.dumps({"x": 2.0, "y": 2.0, "theta": 0.0}).encode(), timeout_s=5.0)[0].ok
    assert bus.query(keys.SLAM_RESET, json.dumps({"x": 2.0, "y": 2.0, "theta": 0.0}).encode(), timeout_s=10.0)[0].ok
    truths, poses, status = Collector(Truth), Collector(Pose), Collector(NavStatus)
    bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    bus.subscribe(keys.POSE, Pose, poses)
    bus.subscribe(keys.NAV_STATUS, NavStatus, status)
    poses.wait(3, timeout_s=30.0)
    truths.wait(2, timeout_s=10.0)
    start = truths.last
    wait_for(lambda: (bus.publish(keys.CMD_VEL, Twist(stamp=time.time(), vx=0.2, vy=0.0, wz=0.0, source="teleop"))
                      or abs(truths.last.x - start.x) + abs(truths.last.y - start.y) > 0.02), 15.0,
             interval_s=0.1, what="sim obeys a valid Twist")
    time.sleep(1.0)  # the planner's teleop override window
    bus.publish(keys.GOAL, Goal(x=2.6, y=2.0, stamp=time.time()))
    wait_for(lambda: status.last is not None and status.last.state in ("navigating", "reached", "no_path", "blocked")
             and status.last.goal is not None, 30.0, what="planner answers a valid goal")
    for service in CONFIG_SERVICES:
        assert bus.get(keys.config_key(service), timeout_s=5.0), f"{service}/config unanswered"
    after = stack.rss()
    print("fuzz RSS before -> after [MB]:", {n: f"{stack.rss_before[n]:.0f} -> {after[n]:.0f}" for n in after})
    for name, before in stack.rss_before.items():
        assert after[name] - before < 150.0, f"{name} RSS {before:.0f} -> {after[name]:.0f} MB"
    for proc in stack.procs():
        text = proc.log()
        assert "Traceback" not in text, f"{proc.name}:\n{text[-3000:]}"
        failures = [line for line in text.splitlines() if HANDLER_FAILURE.search(line)]
        assert not failures, f"{proc.name}: a handler raised on fuzz input:\n" + "\n".join(failures[:20])
