"""Large maps are downsampled above MAX_MAP_CELLS (origin kept, walls kept); malformed YAML is a
syntax error with its line, not "missing key(s)"."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from services.maps.map_io import (CLASS_FREE, CLASS_OCCUPIED, CLASS_UNKNOWN, MapError, downsample_classes,
                                  image_size, load_map)


def _png(tmp_path, image: np.ndarray, name: str = "m.png") -> str:
    import cv2

    path = str(tmp_path / name)
    cv2.imwrite(path, image)
    return path


def test_downsample_keeps_walls_and_unknown_is_safe():
    classes = np.full((4, 6), CLASS_FREE, np.uint8)
    classes[0, 0] = CLASS_OCCUPIED  # one wall pixel keeps its whole block occupied
    classes[3, 5] = CLASS_UNKNOWN
    out = downsample_classes(classes, 2)
    assert out.shape == (2, 3)
    assert out[0, 0] == CLASS_OCCUPIED and out[1, 2] == CLASS_UNKNOWN and out[0, 1] == CLASS_FREE
    odd = downsample_classes(np.full((5, 5), CLASS_FREE, np.uint8), 2)
    assert odd.shape == (3, 3) and odd[2, 2] == CLASS_UNKNOWN  # padding lands at the far rows/cols


def test_map_above_the_cell_limit_is_downsampled_with_one_log_line(tmp_path, caplog):
    image = np.full((300, 400), 254, np.uint8)  # free, 0.05 m/px: 20 m x 15 m
    image[-1, :] = 0  # a wall along the image's bottom row = the lowest y
    path = _png(tmp_path, image)
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\n")
    with caplog.at_level(logging.WARNING, logger="lasernav.maps"):
        small = load_map(str(tmp_path / "m.yaml"), max_cells=10_000)
    assert small.width * small.height <= 10_000
    factor = round(small.resolution / 0.05)
    assert factor >= 4 and small.width == -(-400 // factor)
    assert (small.origin_x, small.origin_y) == (-1.0, -2.0)
    assert small.occupied[0].all()  # the wall is still at the lowest y
    assert small.width_m == pytest.approx(400 * 0.05, abs=small.resolution)
    lines = [r.getMessage() for r in caplog.records if "downsampled" in r.getMessage()]
    assert len(lines) == 1 and "cell limit" in lines[0]
    assert load_map(path).resolution == 0.05  # under the default limit: untouched


def test_image_above_the_pixel_limit_is_refused_before_decoding(tmp_path):
    path = _png(tmp_path, np.full((100, 100), 254, np.uint8))
    assert image_size(open(path, "rb").read()) == (100, 100)
    with pytest.raises(MapError, match="above the 0 M px limit"):
        load_map(path, max_pixels=5_000)


@pytest.mark.parametrize("text, line", [
    ("image: m.png\nresolution: 0.05\norigin: [0, 0, 0.0\n", 3),
    ("image: 'm.png\nresolution: 0.05\norigin: [0, 0, 0]\n", 1),
    ("{image: m.png, resolution: 0.05, origin: [0, 0, 0]}\n", 1),
    ("image: m.png\n  resolution: 0.05\norigin: [0, 0, 0]\n", 2),
    ("image: m.png resolution: 0.05\norigin: [0, 0, 0]\n", 1),
    ("image: m.png\nresolution:0.05\norigin: [0, 0, 0]\n", 2),
    ("image: m.png\n\tresolution: 0.05\norigin: [0, 0, 0]\n", 2),
])
def test_malformed_yaml_is_a_syntax_error_with_its_line(tmp_path, text, line):
    _png(tmp_path, np.full((10, 10), 254, np.uint8))
    (tmp_path / "m.yaml").write_text(text)
    with pytest.raises(MapError) as info:
        load_map(str(tmp_path / "m.yaml"))
    assert f"YAML syntax error at line {line}" in str(info.value), str(info.value)
    assert "missing key" not in str(info.value)


def test_block_lists_and_comments_still_parse(tmp_path):
    _png(tmp_path, np.full((10, 10), 254, np.uint8))
    (tmp_path / "m.yaml").write_text("# a map\nimage: \"m.png\"  # next to it\nresolution: 0.05\norigin:\n"
                                     "  - 1.0\n  - 2.0\n  - 0.0\nnegate: 0\n")
    m = load_map(str(tmp_path / "m.yaml"))
    assert (m.origin_x, m.origin_y) == (1.0, 2.0)
