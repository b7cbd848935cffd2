"""`lasernav bench explore --quick` runs both strategies on a small plan and ends with one JSON line."""

from __future__ import annotations

import argparse
import json

from services.explore import bench


def test_quick_bench_prints_a_table_then_one_json_line(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--quick", "--workers", "1"])
    assert bench.run(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["bench"] == "explore" and figures["quick"] is True
    runs = figures["runs"]
    assert {r["strategy"] for r in runs} == {"tour", "nearest"}
    for r in runs:
        assert r["state"] == "done" and r["coverage"] >= 0.9 and r["collisions"] == 0 and r["reselected"] == 0
    s = figures["summary"]
    assert set(s["targets_met"]) == {"coverage", "wall_recall", "collisions", "no_oscillation", "saving_total"}
    assert any("distance saved" in line for line in lines)


def test_bad_door_widths_are_a_one_line_error(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["--quick", "--door-m", "0.8"])) == 2
    assert "--door-m" in capsys.readouterr().out
