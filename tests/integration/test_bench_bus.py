"""`lasernav bench bus` runs every transport for real (subscriber processes, a real router) and
reports a complete table; its figures are not asserted (speed is only measured in benchmarks)."""

from __future__ import annotations

import json
import subprocess

import pytest

from services.tools.bus_bench import CASES, codec_figures, sample_messages
from schemas import OccupancyGrid, Scan, Twist
from tests.conftest import _env, lasernav_cmd

pytestmark = pytest.mark.integration


def test_sample_messages_are_the_real_messages():
    msgs = sample_messages()
    assert len(Scan.decode(msgs["scan600"])) == 600
    assert Twist.decode(msgs["twist"]).source == "teleop"
    raw, packed = OccupancyGrid.decode(msgs["grid400"]), OccupancyGrid.decode(msgs["grid400_zlib"])
    assert (raw.width, raw.height) == (400, 400) and (raw.data == packed.data).all()
    assert len(msgs["grid400_zlib"]) < len(msgs["grid400"]) // 10


def test_codec_figures_cover_the_three_encodings():
    figs = codec_figures(repeats=3)
    assert set(figs) == {"twist", "scan600", "grid400", "grid400_zlib"}
    for row in figs.values():
        assert row["msgpack"] > 0 and row["json"] > 0 and row["raw_numpy"] > 0
    assert figs["scan600"]["json_bytes"] > figs["scan600"]["msgpack_bytes"]


def test_bench_bus_delivers_every_paced_message_on_every_reliable_transport(tmp_path):
    proc = subprocess.run(lasernav_cmd("bench", "bus", "--latency", "15", "--burst", "15", "--gap-ms", "1"),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(result["cases"]) == set(CASES)
    for case, figs in result["cases"].items():
        assert "error" not in figs, f"{case}: {figs.get('error')}"
        for name in ("twist", "scan600", "grid400", "grid400_zlib"):
            f = figs[name]
            if case != "peer-udp":  # best effort: UDP may lose a datagram
                assert f["received"] == f["sent"] == 15 and f["burst_received"] == 15, (case, name, f)
            assert f["median_us"] is None or f["median_us"] > 0
    assert result["cases"]["peer-shm"]["shm_samples"] > 0  # the payloads really went through shared memory
    assert result["cases"]["socket"]["shm_samples"] == 0
    assert "scan_router_median_us" in result["targets"]
    assert result["inprocess"]["direct_median_us"] > 0 and result["inprocess"]["thread_median_us"] > 0


def test_variants_parse_and_apply_to_the_right_cases():
    from services.tools.bus_bench import VARIANTS, parse_variant, variant_applies
    both = parse_variant("lowlatency+express")
    assert both["express"] is True
    assert both["config"] == {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}
    assert parse_variant("default") == {}
    with pytest.raises(ValueError):
        parse_variant("express+warp")
    assert variant_applies("socket", parse_variant("default")) and variant_applies("socket-relay", VARIANTS["thread"])
    assert not variant_applies("socket", VARIANTS["express"]) and not variant_applies("router-tcp", VARIANTS["thread"])
    assert variant_applies("router-tcp", parse_variant("stack+express"))


def test_variants_run_side_by_side_through_one_router(tmp_path):
    """Pairs sharing a router each hear only their own publisher (one key per pair)."""
    proc = subprocess.run(lasernav_cmd("bench", "bus", "--cases", "socket,socket-relay,router-tcp", "--messages",
                                       "twist,scan600", "--variants", "default,express,stack,channel,thread",
                                       "--latency", "12", "--burst", "12", "--gap-ms", "1"),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(result["cases"]) == {"socket", "socket/thread", "socket-relay", "socket-relay/thread", "router-tcp",
                                    "router-tcp/express", "router-tcp/stack", "router-tcp/channel"}
    for label, figs in result["cases"].items():
        assert "error" not in figs, f"{label}: {figs.get('error')}"
        assert set(figs) >= {"twist", "scan600"} and "grid400" not in figs
        for name in ("twist", "scan600"):
            assert figs[name]["received"] == figs[name]["sent"] == 12, (label, name, figs[name])
            assert figs[name]["burst_received"] == 12, (label, name, figs[name])
    assert "router-tcp/stack" in result["router_over_relay"]


def test_shared_memory_case_outlasts_its_pool():
    """More raw grids than the publisher's 64 MB shared-memory pool holds at once (the full default run
    hung here: freed chunks were never reclaimed)."""
    proc = subprocess.run(lasernav_cmd("bench", "bus", "--cases", "peer-shm", "--messages", "grid400",
                                       "--latency", "450", "--burst", "20", "--gap-ms", "0.3"),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    figs = json.loads(proc.stdout.strip().splitlines()[-1])["cases"]["peer-shm"]
    assert "error" not in figs, figs.get("error")
    assert figs["grid400"]["received"] == 450 and figs["shm_samples"] >= 470


def test_fanout_compares_subscribers_message_by_message():
    """--fanout: variants that differ only in the subscriber share one publisher, so each hears every
    message and is paired with its group's first; a '#tag' starts a second group (mirrored order)."""
    proc = subprocess.run(lasernav_cmd("bench", "bus", "--cases", "router-tcp", "--messages", "scan600", "--fanout",
                                       "--variants", "stack,stack+indirect,stack+indirect#2,stack#2",
                                       "--latency", "12", "--burst", "12", "--gap-ms", "1"),
                          capture_output=True, text=True, env=_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    cases = json.loads(proc.stdout.strip().splitlines()[-1])["cases"]
    assert set(cases) == {"router-tcp/stack", "router-tcp/stack+indirect", "router-tcp/stack+indirect#2",
                          "router-tcp/stack#2"}
    for label, figs in cases.items():
        assert "error" not in figs, f"{label}: {figs.get('error')}"
        scan = figs["scan600"]
        assert scan["received"] == 12 and scan["burst_received"] == 12, (label, scan)
    assert cases["router-tcp/stack+indirect"]["scan600"]["paired"]["vs"] == "router-tcp/stack"
    assert cases["router-tcp/stack#2"]["scan600"]["paired"]["vs"] == "router-tcp/stack+indirect#2"
    assert all(cases[f]["scan600"]["paired"]["n"] == 12 for f in ("router-tcp/stack+indirect", "router-tcp/stack#2"))
    assert "paired" not in cases["router-tcp/stack"]["scan600"]
