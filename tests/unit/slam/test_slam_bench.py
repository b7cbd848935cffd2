"""The reduced SLAM bench (``lasernav bench slam --quick``) runs and its accuracy holds (time is not asserted)."""

from __future__ import annotations

import argparse
import json

from services.slam import bench


def test_quick_bench_accuracy(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--quick", "--maps", "generic", "--rows", "fast,2/2/3/20/20/60", "--tour-m", "12"])
    assert bench.run(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert "thesis ms" in "\n".join(out)
    report = json.loads(out[-1])
    rows = {r["row"]: r for r in report["results"]}
    fast, thesis = rows["fast"], rows["2/2/3/20/20/60"]
    assert fast["length_m"] >= 11.0 and fast["scans"] > 100
    assert fast["ate_rmse_m"] <= 0.06 and fast["max_err_m"] <= 0.15
    assert fast["wall_recall"] >= 0.9 and fast["false_occupied"] <= 0.02
    assert thesis["thesis_ms"] == 80 and thesis["thesis_rel_err_pct"] == 0.18
    assert thesis["ate_rmse_m"] <= 0.15


def test_bench_rejects_bad_arguments(capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["--maps", "nowhere"])) == 2
    assert bench.run(parser.parse_args(["--rows", "1/2/3"])) == 2
    err = capsys.readouterr().err
    assert "unknown map" in err and "need 6 values" in err
