"""Pure helpers of `lasernav sim`: --start parsing and the default start pose."""

from __future__ import annotations

import numpy as np
import pytest

from services.maps.map_io import MapImage, bundled_map_info, bundled_map_path, load_map
from services.sim.service import default_start, parse_pose


def test_parse_pose():
    assert parse_pose("1,2") == (1.0, 2.0, 0.0)
    assert parse_pose(" 1.5, -2 ,0.25") == (1.5, -2.0, 0.25)
    for bad in ("1", "1,2,3,4", "a,b", "1,nan", "1,inf,0"):
        with pytest.raises(ValueError, match="--start"):
            parse_pose(bad)


def test_default_start_bundled_and_user_maps(tmp_path):
    path = bundled_map_path("maze")
    assert default_start(load_map(path), path) == bundled_map_info("maze")["start"]
    occ = np.zeros((40, 100), bool)
    occ[:, 30:] = True  # free area: columns 0..29 -> the most open points are at x = 0.75, y in 0.75..1.25
    m = MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=0.05)
    x, y, theta = default_start(m, str(tmp_path / "user.png"))
    assert 0.6 <= x <= 0.9 and 0.7 <= y <= 1.3 and theta == 0.0
