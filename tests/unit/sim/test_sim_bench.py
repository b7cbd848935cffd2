"""`lasernav bench sim` runs and ends with one JSON line (no speed is asserted)."""

from __future__ import annotations

import argparse
import json

from services.sim import bench


def test_bench_prints_table_then_json(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["--poses", "2", "--reps", "1"])) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert result["bench"] == "sim" and set(result["maps"]) == {"generic", "maze", "complex"}
    assert all(m["scans_per_s"] > 0 and m["physics_steps_per_s"] > 0 for m in result["maps"].values())
    assert any("generic" in line for line in lines[:-1])


def test_bench_bad_flags_are_one_line_and_exit_2(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    for argv in (["--samples", "0"], ["--range-m", "-1"], ["--seed", "-3"]):
        assert bench.run(parser.parse_args([*argv, "--poses", "1", "--reps", "1"])) == 2
        err = capsys.readouterr().err
        assert err.startswith("lasernav bench sim: ") and err.count("\n") == 1
