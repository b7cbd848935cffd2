"""The prior-respecting front end: deviation costs, the prior gate, Pose.status, skipped-scan
priors, the lidar mount pose, the FOV mask and the grid cap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam import synthetic as syn
from services.slam.options import SlamOptions
from services.slam.slam import Slam, SlamInputError, SlamMapFullError


def comb(shift_m: float = 0.0) -> np.ndarray:
    """A 20 m corridor (walls y = 0, y = 2) whose north wall carries 0.3 m fins every 0.4 m:
    along the corridor only the fins fix x (the end walls are beyond the 8 m range)."""
    segs = [(0.0, 0.0, 20.0, 0.0), (0.0, 2.0, 20.0, 2.0), (0.0, 0.0, 0.0, 2.0), (20.0, 0.0, 20.0, 2.0)]
    segs += [(x + shift_m, 2.0, x + shift_m, 1.7) for x in np.arange(2.0, 18.0, 0.4)]
    return np.array(segs, np.float64)


def _slam(**kw) -> Slam:
    return Slam(SlamOptions(initial_x_m=10.0, initial_y_m=1.0, loop_closure=False, **kw))


def _build_map(slam: Slam, rng) -> np.ndarray:
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    world = comb()
    for k, x in enumerate(np.arange(10.0, 10.61, 0.1)):        # exact odometry along the corridor
        slam.update(angles, syn.noisy_scan(world, (x, 1.0, 0.0), angles, rng, 0.003), k * 0.1,
                    motion_prior=(0.1, 0.0, 0.0) if k else None)
    return angles


def test_the_prior_weighted_matcher_rejects_a_confident_wrong_match_the_old_one_accepts():
    # The robot moves 0.1 m with exact odometry; the scan sees the fins shifted by half a period
    # (0.2 m; a changed environment / aliasing): the best map fit is 0.2 m off the prior, with a
    # high score. The round-one matcher (no deviation cost, no gate) jumps there; ours does not.
    results = {}
    for name, kw in {"old": dict(translation_delta_cost_weight=0.0, rotation_delta_cost_weight=0.0,
                                 refine_prior_weight=0.0, prior_gate_sigma=1e9),
                     "new": {}}.items():
        rng = np.random.default_rng(7)
        slam = _slam(**kw)
        angles = _build_map(slam, rng)
        truth = (10.7, 1.0, 0.0)
        p = slam.update(angles, syn.noisy_scan(comb(0.2), truth, angles, rng, 0.003), 1.0, motion_prior=(0.1, 0.0, 0.0))
        results[name] = p
    old, new = results["old"], results["new"]
    assert old.status == "matched" and old.score > SlamOptions().min_score
    assert abs(abs(old.x - 10.7) - 0.2) < 0.05, old            # confident and wrong: one half-period off
    assert abs(new.x - 10.7) < 0.05 and abs(new.y - 1.0) < 0.03, new   # stayed with the prior


def test_status_skipped_scan_priors_are_carried_and_predicted_pose():
    rng = np.random.default_rng(8)
    room = syn.room(10.0, 8.0, seed=3)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0, loop_closure=False))
    p = slam.update(angles, syn.noisy_scan(room, (2.0, 2.0, 0.0), angles, rng), 0.0)
    assert p.status == "matched"
    for k in range(3):          # three unusable scans, each with 0.15 m of odometry
        with pytest.raises(SlamInputError):
            slam.update(angles, np.zeros(600), 0.1 * (k + 1), motion_prior=(0.15, 0.0, 0.02))
        assert slam.status == "predicted"
    pred = slam.predicted_pose(0.35)
    assert pred.status == "predicted" and pred.x == pytest.approx(2.0 + 0.45, abs=0.02)
    # the next scan's prior is only its own step; the skipped ones are composed in
    truth = (2.6, 2.0 + 0.0, 0.08)
    p = slam.update(angles, syn.noisy_scan(room, truth, angles, rng), 0.4, motion_prior=(0.15, 0.0, 0.02))
    assert p.status == "matched" and math.hypot(p.x - 2.6, p.y - 2.0) < 0.03, p
    assert slam.skipped == 3


def test_rejected_then_lost_status():
    rng = np.random.default_rng(9)
    room = syn.room(10.0, 8.0, seed=3)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0, min_score=0.5, loop_closure=False, lost_after_rejects=2))
    slam.update(angles, syn.noisy_scan(room, (2.0, 2.0, 0.0), angles, rng), 0.0)
    other = syn.room(3.0, 3.0, seed=9, boxes=0) + 0.37
    st = [slam.update(angles, syn.noisy_scan(other, (1.5, 1.5, 0.0), angles, rng), 0.1 * (k + 1)).status
          for k in range(3)]
    assert st == ["rejected", "lost", "lost"]


def test_mount_pose_rays_start_at_the_sensor_and_points_land_right():
    # a lidar 0.3 m ahead and 0.1 m left of the robot centre, turned by 90 deg (it looks left)
    room = syn.room(10.0, 8.0, seed=3, boxes=0)
    mount = (0.3, 0.1, math.pi / 2)
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    robot = (4.0, 4.0, 0.2)
    c, s = math.cos(robot[2]), math.sin(robot[2])
    sensor = (robot[0] + c * mount[0] - s * mount[1], robot[1] + s * mount[0] + c * mount[1], robot[2] + mount[2])
    ranges = syn.cast(room, *sensor, angles)                   # sensor-frame beams, from the sensor
    slam = Slam(SlamOptions(initial_x_m=robot[0], initial_y_m=robot[1], initial_theta_rad=robot[2],
                            lidar_x_m=mount[0], lidar_y_m=mount[1], lidar_yaw_rad=mount[2], loop_closure=False))
    slam.update(angles, ranges, 0.0)
    g = slam.occupancy_grid(0.0)
    for wx, wy in ((10.0, 4.0), (5.0, 8.0), (0.0, 5.0), (6.0, 0.0)):   # the four walls are occupied
        r, cc = (int(v) for v in g.world_to_cell(wx, wy))
        assert g.data[r - 1:r + 2, cc - 1:cc + 2].max() > 50, (wx, wy)
    r, cc = (int(v) for v in g.world_to_cell(*sensor[:2]))
    assert 0 <= g.data[r, cc] < 50                              # the sensor's cell was crossed: free
    # a second scan from the same place matches in place (no offset from a mis-applied mount)
    p = slam.update(angles, ranges, 0.1)
    assert math.hypot(p.x - robot[0], p.y - robot[1]) < 0.01 and abs(p.theta - robot[2]) < 0.005


def test_fov_mask_drops_beams_outside_the_sector():
    slam = Slam(SlamOptions(fov_center_rad=0.0, fov_width_rad=math.radians(180), loop_closure=False))
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    pts, _ = slam._points(angles, np.full(360, 3.0))
    assert pts[:, 0].min() >= -1e-9 and 179 <= len(pts) <= 181


def test_grid_cap_is_a_clear_error_and_the_scan_is_skipped():
    rng = np.random.default_rng(10)
    room = syn.room(10.0, 8.0, seed=3)
    angles = syn.a1m8_angles(600)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0, initial_size_m=20.0, max_grid_cells=200_000,
                            loop_closure=False))
    slam.update(angles, syn.noisy_scan(room, (2.0, 2.0, 0.0), angles, rng), 0.0)
    with pytest.raises(SlamMapFullError, match="max_grid_cells"):     # a run diverging 30 m away
        slam.update(angles, syn.noisy_scan(room, (2.0, 2.0, 0.0), angles, rng), 0.1, motion_prior=(30.0, 0.0, 0.0))
    assert slam.grid.value.size <= 200_000 and slam.status == "lost"


def test_refinement_prior_holds_a_corridor_axis_not_its_width():
    """The LM prior weight matrix: along a featureless corridor's axis (no wall normal there) it
    carries the extra ``refine_prior_degenerate_weight``; across it, and in a room, ~the base."""
    slam = _slam(refine_prior_degenerate_weight=0.5)
    o = slam.options
    xs = np.arange(-6.0, 6.0, 0.1)
    corridor = np.concatenate([np.column_stack([xs, np.full_like(xs, -1.0)]), np.column_stack([xs, np.full_like(xs, 1.0)])])
    m = slam._wall_information(corridor)
    base = o.refine_prior_weight * 100 / 0.1 ** 2
    extra = o.refine_prior_degenerate_weight * 100 / 0.1 ** 2
    w = slam._prior_weights(m, 0.0, 100, 0.1, 0.05)
    assert w[0, 0] == pytest.approx(base + extra, rel=1e-3)      # along the axis (x, heading 0)
    assert base <= w[1, 1] < base + 0.01 * extra                 # across: the walls fix y
    w90 = slam._prior_weights(m, math.pi / 2, 100, 0.1, 0.05)     # heading 90 deg: the axis is map y
    assert w90[1, 1] == pytest.approx(base + extra, rel=1e-3) and base <= w90[0, 0] < base + 0.01 * extra
    assert w[2, 2] == pytest.approx(o.refine_prior_rotation_weight * 100 / 0.05 ** 2)
    ang = np.linspace(-math.pi, math.pi, 400, endpoint=False)
    room = syn.cast(syn.room(6.0, 4.0, seed=0, boxes=0), 3.0, 2.0, 0.0, ang)
    box = np.column_stack([room * np.cos(ang), room * np.sin(ang)])
    wr = slam._prior_weights(slam._wall_information(box), 0.0, 100, 0.1, 0.05)
    assert np.all(np.linalg.eigvalsh(wr[:2, :2]) < base + 0.02 * extra)   # walls every way: ~the base
    off = _slam()                    # the default: off, a diagonal (refine_lm's compiled loop takes it)
    assert off._prior_weights(m, 0.0, 100, 0.1, 0.05) == pytest.approx(
        [base, base, o.refine_prior_rotation_weight * 100 / 0.05 ** 2])
