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
