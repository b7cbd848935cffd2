"""Pure render tests: known grids -> expected characters/colours; view transforms."""

from types import SimpleNamespace

import numpy as np
import pytest

from tui import render as R


def grid(data, resolution=0.1, origin=(0.0, 0.0), seq=1):
    return SimpleNamespace(data=np.asarray(data, dtype=np.int8), resolution=resolution,
                           origin_x=origin[0], origin_y=origin[1], seq=seq)


def test_classify_thresholds():
    c = R.classify_occupancy(np.array([[-1, 0, 25, 40, 65, 100]], dtype=np.int8))
    assert c.tolist() == [[R.UNKNOWN, R.FREE, R.FREE, R.UNCERTAIN, R.OCCUPIED, R.OCCUPIED]]


def test_known_grid_half_blocks_one_cell_per_pixel():
    # 4 rows x 3 cols, row 0 = lowest y. Top row (y highest) all occupied.
    data = [
        [0, 0, 0],       # row 0 (bottom)
        [-1, -1, -1],    # row 1
        [0, 100, 0],     # row 2
        [100, 100, 100]  # row 3 (top)
    ]
    layer = R.GridLayer.from_grid(grid(data))
    view = R.ViewTransform(0.15, 0.2, 0.1, 3, 2)  # 3 chars x 2 chars = 3 x 4 pixels
    cells = R.render_view(view, R.Scene(map=layer))
    # char row 0 = pixel rows 0 (map row 3) and 1 (map row 2)
    assert cells.lines() == ["▀ ▀", "▀▀▀"]
    assert cells.fg[0].tolist() == [R.OCCUPIED, R.OCCUPIED, R.OCCUPIED]
    assert cells.bg[0].tolist() == [R.FREE, R.OCCUPIED, R.FREE]
    # char row 1 = map row 1 (unknown) over map row 0 (free)
    assert cells.fg[1].tolist() == [R.UNKNOWN] * 3
    assert cells.bg[1].tolist() == [R.FREE] * 3


def test_outside_grid_is_outside():
    layer = R.GridLayer.from_grid(grid([[0]]))
    view = R.ViewTransform(0.05, 0.05, 0.1, 3, 1)  # the single cell is the middle column
    cells = R.render_view(view, R.Scene(map=layer))
    px = cells.pixels
    assert px[:, 0].tolist() == [R.OUTSIDE, R.OUTSIDE]
    assert px[1, 1] == R.FREE  # pixel row 1 centre y = 0.05 - 0.05 = 0.0 ... inside [0, 0.1)
    assert px[:, 2].tolist() == [R.OUTSIDE, R.OUTSIDE]


def test_zoomed_out_never_drops_thin_wall():
    rng = np.random.default_rng(3)
    data = np.zeros((1000, 1000), dtype=np.int8)
    wall_col = int(rng.integers(100, 900))
    data[:, wall_col] = 100  # one-cell vertical wall
    layer = R.GridLayer.from_grid(grid(data, resolution=0.05))
    for m_per_px in (0.05, 0.07, 0.13, 0.3, 0.41, 1.0):
        view = R.ViewTransform.fit(*layer.bounds, 200, 60).zoomed(1.0)
        view = R.ViewTransform(view.center_x_m, view.center_y_m, m_per_px, 200, 60)
        px = R.render_pixels(view, R.Scene(map=layer))
        x_wall = wall_col * 0.05 + 0.025
        u, _ = view.world_to_pixel(x_wall, 0.0)
        if 0 <= u < 200:
            col = int(np.floor(u))
            inside_rows = px[:, col] != R.OUTSIDE
            assert (px[inside_rows, col] == R.OCCUPIED).all(), m_per_px


def test_pyramid_priority_occupied_over_free_over_unknown():
    c = np.array([[R.UNKNOWN, R.FREE], [R.UNKNOWN, R.UNKNOWN]], dtype=np.uint8)
    assert R.max_pool_pyramid(c)[1].tolist() == [[R.FREE]]
    c[1, 1] = R.OCCUPIED
    assert R.max_pool_pyramid(c)[1].tolist() == [[R.OCCUPIED]]


@pytest.mark.parametrize("m_per_px", [0.01, 0.05, 0.137, 0.5, 2.0])
@pytest.mark.parametrize("size", [(80, 24), (120, 40), (200, 60), (7, 3)])
def test_pixel_world_roundtrip(m_per_px, size):
    rng = np.random.default_rng(7)
    view = R.ViewTransform(float(rng.uniform(-5, 5)), float(rng.uniform(-5, 5)), m_per_px, *size)
    cols = rng.integers(0, size[0], 50)
    rows = rng.integers(0, size[1], 50)
    x, y = view.char_to_world(cols, rows)
    c2, r2 = view.world_to_char(x, y)
    assert (c2 == cols).all() and (r2 == rows).all()
    u = rng.uniform(0, size[0], 50)
    v = rng.uniform(0, 2 * size[1], 50)
    x, y = view.pixel_to_world(u, v)
    u2, v2 = view.world_to_pixel(x, y)
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)


def test_transform_orientation_and_centre():
    view = R.ViewTransform(1.0, 2.0, 0.1, 10, 5)
    # the view centre is the corner between chars (4|5, 2) pixel boundary (u=5, v=5)
    u, v = view.world_to_pixel(1.0, 2.0)
    assert (float(u), float(v)) == (5.0, 5.0)
    # +x goes right, +y goes up (smaller row)
    c0, r0 = view.world_to_char(1.0, 2.0)
    c1, r1 = view.world_to_char(1.5, 2.5)
    assert c1 > c0 and r1 < r0
    # each character is 0.1 m wide and 0.2 m tall
    x0, y0 = view.char_to_world(0, 0)
    x1, y1 = view.char_to_world(1, 1)
    assert float(x1 - x0) == pytest.approx(0.1) and float(y0 - y1) == pytest.approx(0.2)


def test_zoom_at_keeps_point_under_cursor():
    view = R.ViewTransform(0.0, 0.0, 0.1, 80, 24)
    x, y = view.char_to_world(10, 5)
    for f in (2.0, 0.5, 1.5):
        z = view.zoomed_at(f, 10, 5)
        assert z.m_per_px == pytest.approx(0.1 / f)
        x2, y2 = z.char_to_world(10, 5)
        assert float(x2) == pytest.approx(float(x)) and float(y2) == pytest.approx(float(y))


def test_pan_moves_by_characters():
    view = R.ViewTransform(0.0, 0.0, 0.1, 80, 24)
    p = view.panned(3, -2)
    assert p.center_x_m == pytest.approx(0.3) and p.center_y_m == pytest.approx(0.4)


def test_fit_shows_whole_box():
    v = R.ViewTransform.fit(-1, -2, 9, 3, 80, 24)
    cx0, ry0 = v.world_to_char(-1, 3)
    cx1, ry1 = v.world_to_char(9 - 1e-6, -2 + 1e-6)
    assert 0 <= cx0 and cx1 < 80 and 0 <= ry0 and ry1 < 24


def test_robot_scan_path_goal_overlays():
    layer = R.GridLayer.from_grid(grid(np.zeros((40, 40)), resolution=0.1))
    view = R.ViewTransform(2.0, 2.0, 0.05, 80, 40)
    scene = R.Scene(
        map=layer,
        scan_xy=np.array([[3.0, 2.0], [np.nan, 1.0], [100.0, 100.0]]),
        path_xy=np.array([[1.0, 1.0], [1.0, 3.0]]),
        goal_xy=(1.0, 3.0),
        robot=(2.0, 2.0, np.pi / 2),
        robot_radius_m=0.2,
    )
    cells = R.render_view(view, scene)
    px = cells.pixels
    u, v = view.world_to_pixel(3.0, 2.0)
    assert px[int(v), int(u)] == R.SCAN
    u, v = view.world_to_pixel(1.0, 2.0)
    assert px[int(v), int(u)] == R.PATH
    col, row = view.world_to_char(2.0, 2.0)
    assert cells.glyph[row, col] == "↑"
    assert cells.bg[row, col] == R.ROBOT and cells.fg[row, col] == R.BLACK
    col, row = view.world_to_char(1.0, 3.0)
    assert cells.glyph[row, col] == R.GOAL_GLYPH
    assert (px == R.ROBOT).sum() > 4


def test_heading_arrow_directions():
    assert [R.heading_arrow(a) for a in np.arange(8) * np.pi / 4] == list(R.HEADING_ARROWS)
    assert R.heading_arrow(-np.pi / 2) == "↓"


def test_true_map_only_where_slam_has_no_wall():
    slam = R.GridLayer.from_grid(grid([[0, 100, 0]]))
    truth = R.GridLayer.from_grid(grid([[100, 100, 0]]))
    view = R.ViewTransform(0.15, 0.05, 0.1, 3, 1)
    px = R.render_pixels(view, R.Scene(map=slam, true_map=truth))
    assert px[1].tolist() == [R.TRUE_WALL, R.OCCUPIED, R.FREE]


def test_cell_overlay_tints_and_edges():
    layer = R.GridLayer.from_grid(grid(np.zeros((40, 40)), resolution=0.05))
    cg = R.CellLayer(0.5, 0.0, 0.0, np.array([[0, 1], [2, 0]], dtype=np.uint8))
    view = R.ViewTransform(0.5, 0.5, 0.05, 20, 10)
    px = R.render_pixels(view, R.Scene(map=layer, cells=cg))
    u, v = view.world_to_pixel(0.3, 0.2)
    assert px[int(v), int(u)] == R.CELL_FREE
    u, v = view.world_to_pixel(0.8, 0.2)
    assert px[int(v), int(u)] == R.CELL_OCCUPIED
    u, v = view.world_to_pixel(0.2, 0.7)
    assert px[int(v), int(u)] == R.CELL_UNKNOWN
    u, _ = view.world_to_pixel(0.5 + 0.01, 0.0)
    assert (px[:, int(u)] == R.CELL_EDGE).all()


def test_segments_reassemble_lines_and_colours():
    rng = np.random.default_rng(1)
    data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(60, 90))
    layer = R.GridLayer.from_grid(grid(data))
    view = R.ViewTransform.fit(*layer.bounds, 50, 20)
    cells = R.render_view(view, R.Scene(map=layer, robot=(4.5, 3.0, 0.3)))
    segs = R.cells_to_segments(cells)
    assert len(segs) == 20
    for r, line in enumerate(segs):
        assert "".join(s.text for s in line) == cells.lines()[r]
        c = 0
        for s in line:
            assert s.style.color.name == R.PALETTE[cells.fg[r, c]]
            assert s.style.bgcolor.name == R.PALETTE[cells.bg[r, c]]
            c += len(s.text)


def test_scan_to_map_xy():
    pts = R.scan_to_map_xy(np.array([0.0, np.pi / 2]), np.array([1.0, 2.0]), (1.0, 1.0, np.pi / 2))
    np.testing.assert_allclose(pts, [[1.0, 2.0], [-1.0, 1.0]], atol=1e-12)


def test_densify_polyline():
    pts = R.densify_polyline(np.array([[0, 0], [1, 0], [1, 1]]), 0.1)
    assert len(pts) == 21
    np.testing.assert_allclose(pts[-1], [1, 1])
