"""The free start pose used by the simulator and the A1M8 emulator, whatever form the map is given in."""

from __future__ import annotations

import numpy as np
import pytest

from services.a1m8.emulator import _resolve_map, scan_model_source
from services.maps.map_io import MAPS_DIR, bundled_map_info, load_map
from services.maps.start_pose import free_start_pose


@pytest.mark.parametrize("form", ["{name}", "maps/{name}.yaml", "maps/{name}.png", "{dir}/{name}.yaml"])
@pytest.mark.parametrize("name", ["generic", "maze", "complex"])
def test_every_form_of_a_bundled_map_starts_at_its_free_start(monkeypatch, name, form):
    monkeypatch.chdir(MAPS_DIR + "/..")
    path, pose = _resolve_map(form.format(name=name, dir=MAPS_DIR))
    assert pose == pytest.approx(bundled_map_info(name)["start"])
    assert load_map(path).is_free_at(pose[0], pose[1])


def test_emulator_scans_from_the_yaml_path_are_mostly_valid(monkeypatch):
    """The README's `a1m8-emulator --map maps/maze.yaml` used to sit in a wall: 0 valid samples."""
    monkeypatch.chdir(MAPS_DIR + "/..")
    path, pose = _resolve_map("maps/maze.yaml")
    _deg, dist_mm, _quality = scan_model_source(path, pose, 7.0, 0)()
    assert np.mean(dist_mm > 0) > 0.5


def test_own_map_starts_at_the_free_point_farthest_from_walls(tmp_path):
    import cv2

    image = np.zeros((60, 100), np.uint8)            # all occupied (black) ...
    image[10:50, 60:90] = 254                         # ... but one free room on the right
    cv2.imwrite(str(tmp_path / "room.png"), image)
    path = str(tmp_path / "room.png")
    x, y, theta = free_start_pose(load_map(path), path)
    # room: columns 60..89, rows 10..49 of a top-down image; its centre, 0.05 m/px, origin 0,0
    assert x == pytest.approx(75 * 0.05, abs=0.1) and theta == 0.0
    assert load_map(path).is_free_at(x, y)
