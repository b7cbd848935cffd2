"""Map loading (ROS map_server semantics), every bad-map case, and save/load round trips."""

from __future__ import annotations

import os
import struct
import zlib

import cv2
import numpy as np
import pytest

from services.maps.map_io import (
    BUNDLED_MAPS,
    MapError,
    MapImage,
    bundled_map_info,
    bundled_map_path,
    load_map,
    parse_map_yaml,
    resolve_map_argument,
    save_map,
)


def write_yaml(folder, name="m.yaml", **keys):
    body = {"image": "m.png", "resolution": 0.05, "origin": "[1.0, -2.0, 0.0]", "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196}
    body.update(keys)
    text = "".join(f"{k}: {v}\n" for k, v in body.items() if v is not None)
    path = os.path.join(folder, name)
    with open(path, "w") as fh:
        fh.write(text)
    return path


def sample_image():
    """8 x 6 image (row 0 = top): black top-left pixel, grey pixel, rest white."""
    img = np.full((6, 8), 254, np.uint8)
    img[0, 0] = 0  # top-left -> highest y, lowest x
    img[5, 7] = 205  # bottom-right -> unknown
    img[2, 3] = 100  # p = 0.61 -> unknown (between thresholds)
    img[3, 3] = 60  # p = 0.76 -> occupied
    return img


def test_yaml_parser_handles_map_server_subset():
    meta = parse_map_yaml("# comment\nimage: 'a b.pgm'  # trailing\nresolution: 0.025\norigin:\n  - -1.5\n  - 2\n"
                          "  - 0.0\nnegate: 0\nmode: trinary\n")
    assert meta == {"image": "a b.pgm", "resolution": 0.025, "origin": [-1.5, 2, 0.0], "negate": 0, "mode": "trinary"}


def test_load_yaml_semantics_and_flip(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), sample_image())
    m = load_map(write_yaml(tmp_path))
    assert (m.height, m.width) == (6, 8)
    assert m.resolution == 0.05 and (m.origin_x, m.origin_y) == (1.0, -2.0)
    assert m.occupied[5, 0]  # image row 0 is the highest y -> array row 5
    assert m.unknown[0, 7]
    assert m.unknown[3, 3] and not m.occupied[3, 3]  # image row 2 -> array row 3
    assert m.occupied[2, 3]
    assert m.occupied.sum() == 2 and m.unknown.sum() == 2
    x, y = m.pixel_to_world(5, 0)
    assert (x, y) == pytest.approx((1.025, -2.0 + 5.5 * 0.05))
    row, col = m.world_to_pixel(x, y)
    assert (int(np.floor(row)), int(np.floor(col))) == (5, 0)
    assert m.width_m == pytest.approx(0.4) and m.height_m == pytest.approx(0.3)


def test_negate_inverts(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), sample_image())
    m = load_map(write_yaml(tmp_path, negate=1))
    assert m.occupied[0, 0] and not m.occupied[5, 0]  # white is occupied when negated


def test_bare_image_defaults(tmp_path):
    path = tmp_path / "bare.pgm"
    cv2.imwrite(str(path), sample_image())
    m = load_map(str(path))
    assert m.resolution == 0.05 and (m.origin_x, m.origin_y) == (0.0, 0.0) and m.name == "bare"
    assert m.occupied[5, 0]


def test_colour_image_is_averaged(tmp_path):
    img = np.full((4, 4, 3), 254, np.uint8)
    img[0, 0] = (0, 0, 0)
    cv2.imwrite(str(tmp_path / "m.png"), img)
    assert load_map(write_yaml(tmp_path)).occupied[3, 0]


@pytest.mark.parametrize("case, expect", [
    ("missing_file", "file not found"),
    ("garbage_image", "not a readable image"),
    ("oversized_image", "above the 400 M px limit"),
    ("empty_image", "is empty"),
    ("missing_image", "not found next to it (looked in"),
    ("missing_key", "missing key(s) resolution"),
    ("bad_resolution", "resolution must be > 0"),
    ("text_resolution", "'resolution' must be a finite number"),
    ("thresholds_swapped", "0 <= free_thresh < occupied_thresh <= 1"),
    ("threshold_above_one", "0 <= free_thresh < occupied_thresh <= 1"),
    ("bad_origin", "'origin' must be a list"),
    ("bad_negate", "'negate' must be 0 or 1"),
    ("binary_yaml", "not a text YAML"),
    ("not_yaml", "expected 'key: value'"),
    ("directory", "is a directory"),
])
def test_bad_maps_raise_one_line_map_error(tmp_path, case, expect):
    cv2.imwrite(str(tmp_path / "m.png"), sample_image())
    if case == "missing_file":
        path = str(tmp_path / "nope.yaml")
    elif case == "garbage_image":
        (tmp_path / "junk.png").write_bytes(b"\x89PNG this is not an image" * 10)
        path = str(tmp_path / "junk.png")
    elif case == "oversized_image":  # a PNG header claiming 100000 x 100000 px: OpenCV raises cv2.error
        def chunk(kind, data):
            return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        header = struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0)
        (tmp_path / "big.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
                                           + chunk(b"IDAT", zlib.compress(b"\x00" * 10)) + chunk(b"IEND", b""))
        path = str(tmp_path / "big.png")
    elif case == "empty_image":
        (tmp_path / "m.png").write_bytes(b"")
        path = write_yaml(tmp_path)
    elif case == "missing_image":
        path = write_yaml(tmp_path, image="other.png")
    elif case == "missing_key":
        path = write_yaml(tmp_path, resolution=None)
    elif case == "bad_resolution":
        path = write_yaml(tmp_path, resolution=0)
    elif case == "text_resolution":
        path = write_yaml(tmp_path, resolution="fine")
    elif case == "thresholds_swapped":
        path = write_yaml(tmp_path, occupied_thresh=0.1, free_thresh=0.5)
    elif case == "threshold_above_one":
        path = write_yaml(tmp_path, occupied_thresh=1.5)
    elif case == "bad_origin":
        path = write_yaml(tmp_path, origin="3")
    elif case == "bad_negate":
        path = write_yaml(tmp_path, negate=2)
    elif case == "binary_yaml":
        (tmp_path / "b.yaml").write_bytes(b"\xff\xfe\x00garbage")
        path = str(tmp_path / "b.yaml")
    elif case == "not_yaml":
        (tmp_path / "n.yaml").write_text("just some words\n")
        path = str(tmp_path / "n.yaml")
    else:
        path = str(tmp_path)
    with pytest.raises(MapError) as info:
        load_map(path)
    message = str(info.value)
    assert expect in message
    assert "\n" not in message
    assert message.startswith("map '")


def test_missing_image_names_the_folder(tmp_path):
    path = write_yaml(tmp_path, image="maze.png")
    with pytest.raises(MapError, match=str(tmp_path)):
        load_map(path)


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(37, 53))
    src = MapImage(occupied=data == 100, unknown=data == -1, resolution=0.025, origin_x=-3.5, origin_y=1.25)
    grid = src.to_occupancy_grid(stamp=1.0)
    pgm, yaml = save_map(str(tmp_path / "out" / "saved"), grid)
    assert pgm.endswith("saved.pgm") and yaml.endswith("saved.yaml")
    back = load_map(yaml)
    assert np.array_equal(back.occupied, src.occupied)
    assert np.array_equal(back.unknown, src.unknown)
    assert back.resolution == pytest.approx(0.025)
    assert (back.origin_x, back.origin_y) == pytest.approx((-3.5, 1.25))
    assert np.array_equal(back.to_occupancy_grid().data, grid.data)
    raw = cv2.imread(pgm, cv2.IMREAD_UNCHANGED)
    assert set(np.unique(raw)) <= {0, 205, 254}
    assert raw[0, 0] == {100: 0, 0: 254, -1: 205}[int(data[-1, 0])]  # top row = highest y


def test_save_thresholds_intermediate_values(tmp_path):
    data = np.array([[0, 10, 25, 26, 64, 65, 90, 100, -1]] * 2, dtype=np.int8)
    grid = MapImage(occupied=np.zeros((2, 9), bool), unknown=np.zeros((2, 9), bool), resolution=0.05)
    grid = grid.to_occupancy_grid()
    grid.data[:] = data
    _pgm, yaml = save_map(str(tmp_path / "t"), grid)
    back = load_map(yaml).occupancy_data()[0].tolist()
    assert back == [0, 0, 0, -1, -1, 100, 100, 100, -1]


def test_bundled_maps_load():
    for name in BUNDLED_MAPS:
        m = load_map(bundled_map_path(name))
        assert m.resolution == 0.05
        assert 15.0 <= max(m.width_m, m.height_m) <= 25.0
        assert m.occupied[:2, :].all() and m.occupied[-2:, :].all()  # closed outer walls
        assert m.occupied[:, :2].all() and m.occupied[:, -2:].all()
        assert not m.unknown.any()
        info = bundled_map_info(name)
        assert len(info["start"]) == 3 and len(info["goal"]) == 2
    assert resolve_map_argument("maze") == bundled_map_path("maze")
    with pytest.raises(MapError, match="not a bundled map"):
        bundled_map_path("nowhere")
