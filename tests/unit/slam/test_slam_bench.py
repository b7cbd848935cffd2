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


def test_se2_alignment_and_trajectory_errors():
    import math

    import numpy as np

    from services.slam.bench_dataset import align_se2, trajectory_errors

    rng = np.random.default_rng(0)
    ref = np.column_stack([rng.uniform(0, 10, 50), rng.uniform(0, 5, 50), rng.uniform(-3, 3, 50)])
    a = 0.7
    c, s = math.cos(a), math.sin(a)
    est = ref.copy()
    est[:, 0], est[:, 1] = c * ref[:, 0] - s * ref[:, 1] + 3.0, s * ref[:, 0] + c * ref[:, 1] - 2.0
    est[:, 2] = ref[:, 2] + a
    assert np.allclose(align_se2(est, ref)[:, :2], ref[:, :2], atol=1e-9)
    e = trajectory_errors(est, ref)
    assert e["ate_rmse_m"] < 1e-6 and e["rpe_trans_rmse_m"] < 1e-6 and e["rpe_rot_rmse_deg"] < 1e-6
    est[10, :2] += (0.3, 0.0)
    assert trajectory_errors(est, ref)["ate_max_m"] > 0.2


def test_dataset_bench_on_a_small_written_carmen_log(tmp_path, capsys):
    """A CARMEN log written from a synthetic room (FLASER, 181 beams, 0.3 m steps) runs through
    ``bench slam --dataset`` in every mode; with the log's odometry the trajectory is recovered."""
    import math

    import numpy as np

    from services.slam import synthetic as syn

    room = syn.room(10.0, 8.0, seed=3)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    rng = np.random.default_rng(0)
    lines = ["PARAM robot_front_laser_max 30.0 nohost 0"]
    x, y, th = 1.5, 4.0, 0.0
    for k in range(25):
        r = syn.cast(room, x, y, th, angles) + rng.normal(0, 0.005, len(angles))
        r = np.where(np.isfinite(r), r, 30.0)
        pose = f"{x:.4f} {y:.4f} {th:.4f}"
        lines.append(f"FLASER {len(r)} " + " ".join(f"{v:.3f}" for v in r) + f" {pose} {pose} {k:.1f} h {k:.1f}")
        th += 0.05 * math.sin(k / 4)
        x += 0.3 * math.cos(th)
        y += 0.3 * math.sin(th) * 0.2
    f = tmp_path / "small.log"
    f.write_text("\n".join(lines) + "\n")
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["--dataset", str(f), "--closures", "on"])) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {r["mode"]: r for r in report["results"]}
    assert set(rows) == {"odom", "odom+noise", "none"}
    assert rows["odom"]["ate_rmse_m"] < 0.05 and rows["odom"]["scans"] == 25
    assert rows["odom"]["rss_built_mb"] > 0 and rows["odom"]["cpu_median_ms"] > 0
    assert bench.run(parser.parse_args(["--dataset", str(tmp_path / "none.log")])) == 2
