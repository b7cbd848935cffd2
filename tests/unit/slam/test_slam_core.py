"""The Slam class: tracking on synthetic drives, bad scans skipped, any FOV, options, save/load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import OccupancyGrid, Pose
from services.slam import synthetic as syn
from services.slam.options import SlamOptions, SlamOptionsError, thesis_parameters
from services.slam.slam import Slam, SlamInputError

ROOM = syn.room(10.0, 8.0, seed=3)


def drive(n=60, start=(1.5, 4.0, 0.0)):
    """A smooth obstacle-free drive: (poses, stamps) at 7 Hz, ~0.3 m/s, ~20 deg/s."""
    poses, x, y, th = [], *start
    for k in range(n):
        poses.append((x, y, th))
        th += math.radians(20.0) / 7.0 * math.sin(k / 15.0)
        x += 0.3 / 7.0 * math.cos(th)
        y += 0.3 / 7.0 * math.sin(th)
    return poses, [k / 7.0 for k in range(n)]


def test_tracks_a_synthetic_drive_with_irregular_a1m8_angles():
    rng = np.random.default_rng(0)
    poses, stamps = drive()
    assert min(syn.cast(ROOM, *p, np.linspace(-3.14, 3.14, 90)).min() for p in poses) > 0.5
    slam = Slam(SlamOptions(initial_x_m=poses[0][0], initial_y_m=poses[0][1], initial_theta_rad=poses[0][2]))
    errs = []
    for k, (pose, t) in enumerate(zip(poses, stamps)):
        angles = syn.a1m8_angles(int(rng.integers(530, 631)), seed=k)
        p = slam.update(angles, syn.noisy_scan(ROOM, pose, angles, rng), t)
        assert isinstance(p, Pose) and 0.0 <= p.score <= 1.0 and p.update_ms > 0 and p.seq == k + 1
        errs.append(math.hypot(p.x - pose[0], p.y - pose[1]))
        assert abs(math.atan2(math.sin(p.theta - pose[2]), math.cos(p.theta - pose[2]))) < math.radians(1.0)
    assert max(errs) < 0.05 and float(np.sqrt(np.mean(np.square(errs)))) < 0.02
    grid = slam.occupancy_grid(1.0)
    assert isinstance(grid, OccupancyGrid) and grid.data.shape == (grid.height, grid.width)
    r, c = grid.world_to_cell(5.0, 7.99)           # the north wall is mapped as occupied
    assert grid.data[int(r), int(c)] > 50


@pytest.mark.parametrize("matcher", [{}, {"matcher": "bruteforce", "refine": "lm",
                                          **thesis_parameters("1/1/2/10/10/20")}])
def test_works_with_a_180_beam_180_degree_scan(matcher):
    rng = np.random.default_rng(1)
    poses, stamps = drive(25)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 180)
    slam = Slam(SlamOptions(**matcher, initial_x_m=poses[0][0], initial_y_m=poses[0][1],
                            initial_theta_rad=poses[0][2]))
    for pose, t in zip(poses, stamps):
        p = slam.update(angles, syn.noisy_scan(ROOM, pose, angles, rng), t)
        assert math.hypot(p.x - pose[0], p.y - pose[1]) < 0.05


@pytest.mark.parametrize("ranges", [np.zeros(600), np.full(600, np.nan), np.full(600, np.inf),
                                    np.r_[np.full(10, 2.0), np.zeros(590)], np.full(600, 0.05)])
def test_unusable_scans_are_skipped_without_touching_pose_or_map(ranges):
    rng = np.random.default_rng(2)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    slam.update(angles, syn.noisy_scan(ROOM, (2.0, 2.0, 0.0), angles, rng), 0.0)
    before_pose, before_map = slam.pose, slam.grid.value.copy()
    with pytest.raises(SlamInputError, match="valid returns"):
        slam.update(angles, ranges, 0.2)
    assert slam.pose == before_pose and np.array_equal(slam.grid.value, before_map)
    with pytest.raises(SlamInputError):
        slam.update(angles[:10], ranges, 0.3)


def test_no_return_and_nonfinite_samples_are_ignored_among_valid_ones():
    rng = np.random.default_rng(3)
    angles = syn.a1m8_angles(600)
    r = syn.noisy_scan(ROOM, (2.0, 2.0, 0.0), angles, rng)
    r[::7] = np.nan
    r[1::7] = np.inf
    a = angles.copy()
    a[2::11] = np.nan
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    slam.update(a, r, 0.0)
    p = slam.update(a, r, 0.1)
    assert math.hypot(p.x - 2.0, p.y - 2.0) < 0.02
    assert np.isfinite(slam.grid.value).all()


def test_ignore_human_sector_drops_the_samples_behind():
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.full(360, 3.0)
    slam = Slam(SlamOptions(ignore_human=True, ignore_human_width_rad=math.radians(90)))
    pts, _ = slam._points(angles, ranges)
    bearing = np.degrees(np.abs(np.arctan2(pts[:, 1], pts[:, 0])))
    assert bearing.max() <= 135.0 + 1e-6 and 268 <= len(pts) <= 271


def test_motion_prior_and_reset():
    rng = np.random.default_rng(4)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    slam.update(angles, syn.noisy_scan(ROOM, (2.0, 2.0, 0.0), angles, rng), 0.0)
    # a 0.4 m jump, beyond the 0.25 m search window: found thanks to the prior
    p = slam.update(angles, syn.noisy_scan(ROOM, (2.4, 2.0, 0.1), angles, rng), 0.5, motion_prior=(0.38, 0.0, 0.1))
    assert math.hypot(p.x - 2.4, p.y - 2.0) < 0.02
    with pytest.raises(SlamInputError, match="motion_prior"):
        slam.update(angles, syn.noisy_scan(ROOM, (2.4, 2.0, 0.1), angles, rng), 0.6, motion_prior=(0.0, math.nan, 0))
    slam.reset()
    assert slam.pose == (2.0, 2.0, 0.0) and slam.grid.known_bbox() is None and slam.scans == 0


def test_a_bad_match_is_rejected_and_the_map_left_alone():
    rng = np.random.default_rng(5)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0, min_score=0.5))
    slam.update(angles, syn.noisy_scan(ROOM, (2.0, 2.0, 0.0), angles, rng), 0.0)
    before = slam.grid.value.copy()
    other = syn.room(3.0, 3.0, seed=9, boxes=0) + 0.37         # a scan of a different place
    p = slam.update(angles, syn.noisy_scan(other, (1.5, 1.5, 0.0), angles, rng), 0.1)
    assert p.score < 0.5 and (p.x, p.y) == pytest.approx((2.0, 2.0)) and slam.rejected == 1
    assert np.array_equal(slam.grid.value, before)


def test_options_are_validated_and_thesis_notation_parses():
    assert thesis_parameters("2/2/3/20/20/60") == {"x_var_cells": 2, "y_var_cells": 2, "angle_var_deg": 3.0,
                                                   "range_x_cells": 20, "range_y_cells": 20, "range_angle_deg": 60.0}
    with pytest.raises(SlamOptionsError, match="x_var"):
        thesis_parameters("2/2/3")
    with pytest.raises(SlamOptionsError, match="w="):
        SlamOptions(w=1.5)
    with pytest.raises(SlamOptionsError, match="matcher"):
        SlamOptions(matcher="magic")
    with pytest.raises(SlamOptionsError, match="resolution_m"):
        SlamOptions(resolution_m=math.nan)
    assert SlamOptions().uses_refinement and not SlamOptions(matcher="bruteforce").uses_refinement
    assert SlamOptions(matcher="bruteforce", refine="lm").uses_refinement


def test_saved_map_loads_back_identically(tmp_path):
    from services.maps.map_io import load_map, save_map

    rng = np.random.default_rng(6)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    for k in range(3):
        slam.update(angles, syn.noisy_scan(ROOM, (2.0, 2.0, 0.0), angles, rng), k * 0.1)
    grid = slam.occupancy_grid(0.0)
    _pgm, yaml_path = save_map(str(tmp_path / "mine"), grid)
    img = load_map(yaml_path)
    assert img.resolution == pytest.approx(grid.resolution)
    assert (img.origin_x, img.origin_y) == pytest.approx((grid.origin_x, grid.origin_y))
    assert img.occupied.shape == grid.data.shape
    assert np.array_equal(img.occupied, grid.data >= 65)
    assert np.array_equal(img.unknown, (grid.data < 0) | ((grid.data > 25) & (grid.data < 65)))
