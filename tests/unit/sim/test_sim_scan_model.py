"""A1M8 scan model statistics: sample counts, angle convention, quantisation, no-return, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import Scan
from services.maps.map_io import MapImage, bundled_map_info, bundled_map_path, load_map
from services.sim.scan_model import QUALITY_HIT, ScanModel, ScanModelOptions

RES = 0.05
NO_NOISE = ScanModelOptions(noise_std_m=0.0, noise_std_frac=0.0)


def empty_map(size_px=240):
    occ = np.zeros((size_px, size_px), bool)
    return occ


def make_map(occ):
    return MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=RES)


def pillar_map(cx_m, cy_m, r_m=0.15, size_px=240):
    occ = empty_map(size_px)
    rows, cols = np.mgrid[0:size_px, 0:size_px]
    occ[np.hypot((cols + 0.5) * RES - cx_m, (rows + 0.5) * RES - cy_m) <= r_m] = True
    return make_map(occ)


def device_deg(angles_rad, lidar_yaw_rad=0.0):
    return np.mod(np.degrees(lidar_yaw_rad - angles_rad), 360.0)


def test_sample_count_per_revolution_is_uniform_530_630():
    model = ScanModel(load_map(bundled_map_path("generic")), seed=1)
    counts = np.array([model.device_angles_deg().size for _ in range(400)])
    assert counts.min() >= 530 and counts.max() <= 630
    assert counts.min() < 545 and counts.max() > 615  # spread over the whole range
    assert abs(counts.mean() - 580) < 6


def test_angles_strictly_increase_clockwise_from_zero():
    model = ScanModel(load_map(bundled_map_path("complex")), seed=2)
    for _ in range(20):
        angles, ranges, quality = model.scan(*bundled_map_info("complex")["start"])
        dev = device_deg(angles)
        assert np.all(np.diff(dev) > 0)
        assert dev[0] < 360.0 / 530 and dev[-1] < 360.0
        scan = Scan.from_polar(angles, ranges, stamp=0.0, quality=quality)
        assert np.all(np.diff(scan.device_angles_deg()) > 0)
        assert scan.flag[0] == 1 and not scan.flag[1:].any()


@pytest.mark.parametrize("theta, pillar, expect_deg", [
    (0.0, (6.0, 8.5), 270.0),  # +y is the robot's left when facing +x
    (0.0, (6.0, 3.5), 90.0),  # right
    (0.0, (8.5, 6.0), 0.0),  # front
    (math.pi / 2, (3.5, 6.0), 270.0),  # facing +y, the left is -x
    (math.pi, (6.0, 3.5), 270.0),  # facing -x, the left is -y
])
def test_obstacle_on_the_left_is_at_device_270(theta, pillar, expect_deg):
    model = ScanModel(pillar_map(*pillar), NO_NOISE, seed=3)
    angles, ranges, quality = model.scan(6.0, 6.0, theta)
    hit = ranges > 0
    assert 5 <= hit.sum() <= 30  # a 0.3 m pillar at 2.5 m spans about 7 degrees
    dev = device_deg(angles[hit])
    offset = (dev - expect_deg + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(offset) < 5.0)
    assert np.min(ranges[hit]) == pytest.approx(2.5 - 0.15, abs=0.06)
    assert np.all(quality[hit] == QUALITY_HIT) and np.all(quality[~hit] == 0)


def test_lidar_yaw_offset_is_applied():
    opts = ScanModelOptions(noise_std_m=0.0, noise_std_frac=0.0, lidar_yaw_rad=math.pi / 2)
    model = ScanModel(pillar_map(6.0, 8.5), opts, seed=4)
    angles, ranges, _q = model.scan(6.0, 6.0, 0.0)
    hit = ranges > 0
    # robot-frame angle of the pillar is +90 deg; the lidar front points left, so device angle ~0
    assert np.all(np.abs(np.degrees(angles[hit]) - 90.0) < 5.0)
    dev = device_deg(angles[hit], opts.lidar_yaw_rad)
    assert np.all((dev < 5.0) | (dev > 355.0))


def test_nothing_in_range_is_no_return_zero():
    model = ScanModel(make_map(empty_map()), seed=5)
    angles, ranges, quality = model.scan(6.0, 6.0, 0.3)
    assert np.all(ranges == 0.0) and np.all(quality == 0)
    scan = Scan.from_polar(angles, ranges, stamp=1.0, quality=quality)
    assert np.all(scan.dist_mm_q2 == 0) and np.all(scan.quality == 0)
    assert scan.to_polar()[0].size == 0


def test_beyond_8_m_and_closer_than_15_cm_are_no_return():
    occ = np.zeros((60, 400), bool)
    occ[:, 390:] = True  # wall face at x = 19.5 m
    occ[:, :2] = True  # wall face at x = 0.1 m
    model = ScanModel(make_map(occ), NO_NOISE, seed=6)
    # at x = 0.2: the wall behind is 0.1 m away (too close), the one in front 19.3 m (too far)
    angles, ranges, _q = model.scan(0.2, 1.5, 0.0)
    front = np.abs(angles) < 0.2
    back = np.abs(np.abs(angles) - math.pi) < 0.2
    assert np.all(ranges[front] == 0.0) and np.all(ranges[back] == 0.0)
    angles, ranges, _q = model.scan(12.0, 1.5, 0.0)  # front wall at 7.5 m: seen
    front = np.abs(angles) < 0.05
    assert np.all(ranges[front] == pytest.approx(7.5, abs=0.01))


def test_ray_casting_is_sub_pixel_accurate():
    occ = empty_map()
    occ[170:, :] = True  # wall face at y = 8.5 m
    model = ScanModel(make_map(occ), NO_NOISE, seed=7)
    angles, ranges, _q = model.scan(6.0, 6.02, 0.0)
    sel = np.abs(angles - math.pi / 2) < math.radians(40)
    expect = (8.5 - 6.02) / np.sin(angles[sel])
    assert np.max(np.abs(ranges[sel] - expect)) < 0.003


def test_quantisation_via_scan_round_trip():
    model = ScanModel(load_map(bundled_map_path("maze")), seed=8)
    angles, ranges, quality = model.scan(*bundled_map_info("maze")["start"])
    scan = Scan.from_polar(angles, ranges, stamp=2.0, seq=3, scan_time=1 / 7, quality=quality)
    back = Scan.decode(scan.encode())
    assert len(back) == angles.size
    assert np.allclose(back.ranges_m(), np.rint(ranges * 4000.0) / 4000.0)
    assert np.max(np.abs(back.ranges_m() - ranges)) <= 0.000125 + 1e-12  # q2 mm: 0.25 mm steps
    dev_err = (back.device_angles_deg() - device_deg(angles) + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(dev_err)) <= 0.5 * 90.0 / 16384 + 1e-9  # q14: 0.0055 deg steps
    assert np.array_equal(back.quality, quality)


def test_noise_level_matches_options():
    occ = empty_map()
    occ[140:, :] = True  # wall face at y = 7.0 m, robot at y = 5.0 -> about 2 m
    opts = ScanModelOptions()
    model = ScanModel(make_map(occ), opts, seed=9)
    residuals = []
    for _ in range(30):
        angles, ranges, _q = model.scan(6.0, 5.0, 0.0)
        sel = (np.abs(angles - math.pi / 2) < math.radians(20)) & (ranges > 0)
        residuals.append(ranges[sel] - 2.0 / np.sin(angles[sel]))
    res = np.concatenate(residuals)
    expected_std = opts.noise_std_m + opts.noise_std_frac * 2.05
    assert abs(np.mean(res)) < 0.002
    assert 0.85 * expected_std < np.std(res) < 1.15 * expected_std


def test_same_seed_same_scans():
    m = load_map(bundled_map_path("generic"))
    a = ScanModel(m, seed=11).scan(2.0, 2.0, 0.0)
    b = ScanModel(m, seed=11).scan(2.0, 2.0, 0.0)
    c = ScanModel(m, seed=12).scan(2.0, 2.0, 0.0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert a[0].size != c[0].size or not np.array_equal(a[1], c[1])


def test_bundled_maps_give_mostly_hits_from_start():
    for name in ("generic", "maze", "complex"):
        m = load_map(bundled_map_path(name))
        angles, ranges, _q = ScanModel(m, seed=13).scan(*bundled_map_info(name)["start"])
        assert (ranges > 0).mean() > 0.5


def test_bad_options_rejected():
    with pytest.raises(ValueError):
        ScanModelOptions(samples_min=700, samples_max=600)
    with pytest.raises(ValueError):
        ScanModelOptions(range_min_m=9.0)
    with pytest.raises(ValueError):
        ScanModelOptions(rate_hz=0.0)
    with pytest.raises(ValueError, match="lidar_yaw_rad"):
        ScanModelOptions(lidar_yaw_rad=math.nan)  # `--lidar-yaw-rad nan` would crash the first scan


def test_dda_is_exact_and_agrees_with_marching():
    from services.sim.scan_model import RayCaster

    occ = empty_map()
    occ[170:, :] = True  # wall face at y = 8.5 m
    caster = RayCaster(make_map(occ))
    ang = np.linspace(0.4, math.pi - 0.4, 301)  # all within 8 m
    ranges = caster.cast(6.0, 6.02, ang, 8.0)
    assert np.allclose(ranges, (8.5 - 6.02) / np.sin(ang), atol=1e-9)
    m = load_map(bundled_map_path("complex"))
    dda, march = RayCaster(m, method="dda"), RayCaster(m, method="march")
    rng = np.random.default_rng(14)
    agree = total = 0
    for x, y in ((1.5, 1.5), (10.0, 5.0), (18.0, 12.0), (4.0, 14.0)):
        ang = rng.uniform(-math.pi, math.pi, 600)
        a, b = dda.cast(x, y, ang, 8.0), march.cast(x, y, ang, 8.0)
        a, b = np.where(np.isinf(a), 99.0, a), np.where(np.isinf(b), 99.0, b)
        same = np.abs(a - b) < 0.005
        agree += same.sum()
        total += ang.size
    assert agree / total > 0.99
