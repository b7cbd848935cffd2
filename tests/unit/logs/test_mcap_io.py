"""The MCAP writer/reader: round trip, schemas, stamps, tolerant reading of damaged files, disk errors."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from schemas import Goal, OccupancyGrid, Pose, Scan, Truth
from services.logs.mcap_io import (LogError, LogWriter, format_summary, iter_log, peek, read_all, summarize,
                                   summary_json)


def _scan(i: int) -> Scan:
    rng = np.random.default_rng(i)
    angles = np.linspace(-np.pi, np.pi, 540, endpoint=False)
    return Scan.from_polar(angles, rng.uniform(0.2, 7.0, angles.size), stamp=1.7e9 + i / 7.0, seq=i,
                           scan_time=1 / 7.0)


def _write_run(path, n=60, flush_every=10):
    sent = []
    with LogWriter(path, "lab/r1") as w:
        for i in range(n):
            s = _scan(i)
            t = int((s.stamp + 0.004) * 1e9)
            w.write("scan", s.encode(), t)
            sent.append(("scan", t, s.encode()))
            p = Pose(stamp=s.stamp, seq=i, x=0.01 * i, y=0.0, theta=0.0)
            w.write("pose", p.encode(), t + 1000)
            sent.append(("pose", t + 1000, p.encode()))
            if i % 20 == 0:
                w.write("goal/cancel", b"", t + 2000)
                sent.append(("goal/cancel", t + 2000, b""))
            if (i + 1) % flush_every == 0:
                w.flush()
    return sent


def test_round_trip_keeps_keys_payloads_times_and_types(tmp_path):
    path = tmp_path / "run.mcap"
    sent = _write_run(path)
    msgs, report = read_all(path)
    assert report.complete and report.damage is None
    assert report.namespace == "lab/r1" and report.metadata["source"] == "record"
    assert [(m.key, m.log_time_ns, m.payload) for m in msgs] == sent
    scans = [m for m in msgs if m.key == "scan"]
    assert all(m.type_name == "Scan" for m in scans)
    # publish_time is the producer's stamp, log_time the receive time
    for m in scans:
        s = m.decode()
        assert abs(m.stamp_s - s.stamp) < 1e-6
        assert m.log_time_ns > m.publish_time_ns
    raw = [m for m in msgs if m.key == "goal/cancel"]
    assert raw and all(m.type_name == "" and m.publish_time_ns == m.log_time_ns for m in raw)


def test_one_schema_per_message_type_readable_by_the_mcap_package(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _write_run(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
    assert header.profile == "lasernav"
    names = sorted(s.name for s in summary.schemas.values())
    assert names == ["lasernav.Pose", "lasernav.Scan"]
    for s in summary.schemas.values():
        assert s.encoding == "lasernav-msgpack"
        body = json.loads(s.data)
        assert body["type"] == s.name.split(".")[1] and body["fields"]
    enc = {c.topic: (c.message_encoding, c.schema_id) for c in summary.channels.values()}
    assert enc["scan"][0] == "msgpack" and enc["goal/cancel"][1] == 0
    assert summary.statistics.message_count == 60 * 2 + 3


def test_write_message_uses_the_stamp_as_publish_and_log_time(tmp_path):
    path = tmp_path / "m.mcap"
    with LogWriter(path) as w:
        w.write_message("sim/truth", Truth(stamp=12.5, x=1, y=2, theta=0.3))
        w.write_message("goal", Goal(x=1.0, y=2.0))
    msgs, _ = read_all(path)
    assert msgs[0].log_time_ns == msgs[0].publish_time_ns == 12_500_000_000
    assert msgs[0].decode().x == 1
    assert msgs[1].type_name == "Goal" and msgs[1].decode().y == 2.0


def test_peek_reads_type_and_stamp_without_validating():
    assert peek(Pose(stamp=3.0, seq=1, x=0, y=0, theta=0).encode()) == ("Pose", 3.0)
    assert peek(b'{"x": 1}') == ("", None)
    assert peek(b"\xc1garbage") == ("", None)


@pytest.mark.parametrize("cut_frac", [0.05, 0.3, 0.5, 0.77, 0.99])
def test_truncated_file_reads_a_prefix_with_one_warning(tmp_path, cut_frac):
    path = tmp_path / "run.mcap"
    sent = _write_run(path, n=80, flush_every=8)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * cut_frac)])
    warnings: list[str] = []
    msgs, report = read_all(cut, warn=warnings.append)
    assert len(warnings) == 1 and "ends early" in warnings[0] and str(cut) in warnings[0]
    assert not report.complete and report.damage
    got = [(m.key, m.log_time_ns, m.payload) for m in msgs]
    assert got == sent[:len(got)]                # a prefix of what was written, nothing invented
    if cut_frac >= 0.3:
        assert len(got) > 0
    summary = summarize(cut, warn=lambda _w: None)
    assert summary.messages == len(got) and "NO" in format_summary(summary)


def test_corrupted_chunk_stops_at_the_damage(tmp_path):
    path = tmp_path / "run.mcap"
    sent = _write_run(path, n=80, flush_every=8)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    data[len(data) // 2 + 7] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    warnings: list[str] = []
    msgs, report = read_all(bad, warn=warnings.append)
    got = [(m.key, m.log_time_ns, m.payload) for m in msgs]
    assert got == sent[:len(got)]
    if report.damage:
        assert len(warnings) == 1 and len(got) < len(sent)
    else:                                        # the flips hit an index record, not data
        assert got == sent


def test_not_mcap_and_missing_files_are_one_clear_error(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not a log")
    with pytest.raises(LogError, match="not an MCAP file"):
        list(iter_log(junk))
    with pytest.raises(LogError, match="no such file"):
        list(iter_log(tmp_path / "missing.mcap"))


def test_unwritable_path_and_full_disk_are_log_errors(tmp_path):
    with pytest.raises(LogError, match="cannot create"):
        LogWriter(tmp_path / "no" / "such" / "dir" / "run.mcap")
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    with pytest.raises(LogError, match="disk full"):
        w = LogWriter("/dev/full")
        for i in range(50):
            w.write("scan", _scan(i).encode(), i)
        w.flush()


def test_summary_counts_rates_and_json(tmp_path):
    path = tmp_path / "run.mcap"
    _write_run(path, n=71)
    s = summarize(path)
    assert s.keys["scan"].count == 71 and s.keys["pose"].count == 71 and s.keys["goal/cancel"].count == 4
    assert s.keys["scan"].rate_hz == pytest.approx(7.0, rel=1e-3)
    assert s.duration_s == pytest.approx(70 / 7.0 + 2e-6, abs=1e-3)
    j = summary_json(s)
    assert j["complete"] and j["keys"]["scan"]["type"] == "Scan"
    text = format_summary(s)
    assert "scan" in text and "Scan" in text and "Closed cleanly:    yes" in text


def test_grid_payload_survives_compression(tmp_path):
    grid = OccupancyGrid(stamp=5.0, seq=1, resolution=0.05, width=300, height=200, origin_x=-1, origin_y=-2,
                         data=np.where(np.random.default_rng(1).random((200, 300)) < 0.5, -1, 100).astype(np.int8))
    path = tmp_path / "g.mcap"
    for comp in ("zstd", "lz4", "none"):
        with LogWriter(path, compression=comp) as w:
            w.write_message("map", grid)
        (m,), _ = read_all(path)
        assert np.array_equal(m.decode().data, grid.data)
