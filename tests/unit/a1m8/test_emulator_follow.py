"""`a1m8-emulator --pose-key`: revolutions cast from the latest robot pose, not a fixed one."""

from __future__ import annotations

import math

import numpy as np

from schemas import Truth
from services.a1m8.emulator import PoseFollower, scan_model_source
from services.maps.map_io import bundled_map_info, bundled_map_path


def _difference_mm(a, b) -> float:
    """Median |range difference| [mm] between two revolutions, over the angles valid in both."""
    (deg_a, mm_a, _qa), (deg_b, mm_b, _qb) = a, b
    mm_b = np.interp(deg_a, deg_b, mm_b, period=360.0)
    ok = (mm_a > 0) & (mm_b > 0)
    assert ok.sum() > 100
    return float(np.median(np.abs(mm_a[ok] - mm_b[ok])))


def test_follower_starts_at_the_fallback_and_takes_each_new_truth():
    follow = PoseFollower((1.0, 2.0, 0.5))
    assert follow() == (1.0, 2.0, 0.5) and follow.count == 0
    follow.on_truth(Truth(stamp=1.0, x=3.0, y=4.0, theta=-1.0))
    assert follow() == (3.0, 4.0, -1.0) and follow.count == 1
    follow.on_truth(Truth(stamp=2.0, x=math.nan, y=4.0, theta=0.0))  # a broken pose is ignored
    assert follow() == (3.0, 4.0, -1.0) and follow.count == 1


def test_source_casts_each_revolution_from_the_followed_pose():
    path = bundled_map_path("generic")
    x, y, theta = bundled_map_info("generic")["start"]
    follow = PoseFollower((x, y, theta))
    source = scan_model_source(path, follow, 7.0, 0)
    at_start = scan_model_source(path, (x, y, theta), 7.0, 1)()
    assert _difference_mm(source(), at_start) < 20.0  # same pose: the same scene (range noise only)
    for moved in ((x + 0.6, y + 0.3, theta), (x, y, theta + math.pi / 2)):
        follow.on_truth(Truth(stamp=1.0, x=moved[0], y=moved[1], theta=moved[2]))
        scan = source()
        there = scan_model_source(path, moved, 7.0, 1)()
        assert _difference_mm(scan, there) < 20.0, moved  # cast from the new pose ...
        assert _difference_mm(scan, at_start) > 100.0, moved  # ... not from the start
