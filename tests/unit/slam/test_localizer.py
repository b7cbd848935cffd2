"""Localizer on the bundled generic map with the simulator's scans: global fixes are right or not
accepted, a teleport is noticed and recovered, a hand-set pose is verified, mapping is untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.maps.map_io import bundled_map_path, load_map
from services.sim.world import World
from services.slam.localizer import BeamModel, Localizer, LocalizerOptions
from services.slam.options import SlamOptions
from services.slam.persistence import grid_state_from_map
from services.slam.slam import Slam

MAP = load_map(bundled_map_path("generic"))


def localizer(**kw) -> Localizer:
    opts = SlamOptions(grow=False)
    slam = Slam(opts)
    slam.import_state(grid_state_from_map(MAP, opts))
    return Localizer(slam, "localizing", need_fix=True, **kw)


def feed(loc: Localizer, world: World, n: int, t0: float = 0.0):
    out = []
    for k in range(n):
        a, r, _q = world.scan()
        out.append(loc.update(a, r, t0 + k / 7.0))
    return out


def test_global_fixes_are_right_or_not_accepted():
    rng = np.random.default_rng(4)
    world = World(MAP, (6.5, 3.5, 2.0), seed=1)
    found = 0
    for _ in range(8):
        while True:
            x, y = rng.uniform(0.5, 19.5), rng.uniform(0.5, 14.5)
            if world.clearance_m(x, y) > 0.4:
                break
        pose = (x, y, rng.uniform(-math.pi, math.pi))
        world.set_pose(*pose)
        loc = localizer()
        p = feed(loc, world, 2)[-1]
        if p.status == "matched":
            found += 1
            assert math.hypot(p.x - x, p.y - y) < 0.06, (pose, p, loc.message)
            assert abs(math.remainder(p.theta - pose[2], 2 * math.pi)) < math.radians(2)
            assert loc.state == "tracking" and loc.last_fix.agreement >= 0.9
        else:
            assert p.status == "lost" and loc.state == "lost" and loc.message
    assert found >= 5


def test_teleport_is_noticed_and_recovered():
    world = World(MAP, (6.5, 3.5, 2.0), seed=2)
    loc = localizer()
    poses = feed(loc, world, 3)
    assert poses[-1].status == "matched" and math.hypot(poses[-1].x - 6.5, poses[-1].y - 3.5) < 0.03
    assert loc.slam.grid.updates == 0                     # localization never touches the map
    world.set_pose(15.0, 9.0, -1.0)
    statuses = [p.status for p in feed(loc, world, 8, 1.0)]
    assert "lost" in statuses                            # noticed (after lost_after misses) ...
    i = statuses.index("lost")
    assert statuses[i:].count("matched") >= 1          # ... and found again
    p = feed(loc, world, 2, 3.0)[-1]
    assert p.status == "matched" and math.hypot(p.x - 15.0, p.y - 9.0) < 0.03
    assert loc.slam.grid.updates == 0


def test_initial_pose_is_verified_around_the_hint():
    world = World(MAP, (4.0, 11.0, 0.5), seed=3)
    loc = localizer()
    loc.set_pose(4.3, 10.8, 0.4)
    assert loc.state == "relocalizing"
    p = feed(loc, world, 2)[-1]
    assert p.status == "matched" and math.hypot(p.x - 4.0, p.y - 11.0) < 0.03
    # a hint at a place that does not fit: no fix there; the search goes on (global)
    loc.set_pose(15.0, 2.0, 0.0)
    p = feed(loc, world, 1, 1.0)[-1]
    assert p.status == "lost" and "hint" in loc.message


def test_mapping_mode_initial_pose_before_the_first_scan():
    slam = Slam(SlamOptions())
    loc = Localizer(slam, "mapping")
    loc.set_pose(2.0, 3.0, 0.5)
    assert loc.state == "tracking" and slam.pose == (2.0, 3.0, 0.5)
    world = World(MAP, (2.0, 3.0, 0.5), seed=0)
    p = feed(loc, world, 1)[0]
    assert (p.x, p.y, p.theta) == pytest.approx((2.0, 3.0, 0.5)) and slam.grid.updates == 1


def test_beam_model_agreement():
    bm = BeamModel(MAP.occupied, ~MAP.unknown, MAP.resolution, MAP.origin_x, MAP.origin_y)
    world = World(MAP, (10.0, 7.0, 0.3), seed=0)
    a, r, _q = world.scan()
    agree, counted = bm.agreement(a, r, (10.0, 7.0, 0.3))
    assert agree > 0.97 and counted > 0.9 and bm.see_through() < 0.02
    agree2, _ = bm.agreement(a, r, (10.4, 7.0, 0.3))
    assert agree2 < 0.6 and bm.see_through() > 0.1


def test_options_are_validated():
    with pytest.raises(ValueError, match="min_agreement"):
        LocalizerOptions(min_agreement=1.5)
    with pytest.raises(ValueError, match="lost_after"):
        LocalizerOptions(lost_after=0)
    with pytest.raises(ValueError, match="mode"):
        Localizer(Slam(), "dancing")
