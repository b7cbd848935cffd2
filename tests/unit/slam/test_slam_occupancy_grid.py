"""GridMap update semantics: free along rays, hit at the end, nothing from no-return samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam.occupancy_grid import GridMap


def cell(g: GridMap, x: float, y: float) -> tuple[int, int]:
    r, c = g.world_to_cell(x, y)
    return int(math.floor(r)), int(math.floor(c))


def test_ray_marks_free_cells_and_a_hit_at_its_end():
    g = GridMap(0.05, 0.0, 0.0, 10.0)
    g.integrate(0.0, 0.0, np.array([[2.0, 0.02]]))
    r, c = cell(g, 2.0, 0.02)
    assert g.value[r, c] > 0 and g.known[r, c]                 # hit
    for x in np.arange(0.1, 1.85, 0.1):                       # free up to free_stop before the hit
        rr, cc = cell(g, x, 0.02 * x / 2.0)
        assert g.value[rr, cc] < 0 and g.known[rr, cc], x
    rb, cb = cell(g, 2.5, 0.02)                                # beyond the hit: untouched
    assert g.value[rb, cb] == 0 and not g.known[rb, cb]
    ro, co = cell(g, 0.0, 1.0)                                 # off the ray: untouched
    assert not g.known[ro, co]


def test_free_stop_keeps_the_near_face_of_a_wall():
    g = GridMap(0.05, 0.0, 0.0, 10.0)
    g.integrate(0.0, 0.0, np.array([[2.02, 0.0]]), free_stop_m=0.1)
    r, c = cell(g, 1.96, 0.0)
    assert not g.known[r, c]          # within free_stop of the return: no miss
    r, c = cell(g, 1.8, 0.0)
    assert g.value[r, c] < 0


def test_no_return_beams_only_mark_free_space_when_asked():
    g = GridMap(0.05, 0.0, 0.0, 10.0)
    g.integrate(0.0, 0.0, np.zeros((0, 2)), None)
    assert g.known.sum() == 0 and g.known_bbox() is None
    g.integrate(0.0, 0.0, np.zeros((0, 2)), np.array([[0.0, 1.0]]))
    r, c = cell(g, 0.0, 0.5)
    assert g.value[r, c] < 0 and g.known[r, c]
    assert (g.value > 0).sum() == 0   # no hit anywhere


def test_logodds_accumulate_and_clamp():
    g = GridMap(0.05, 0.0, 0.0, 10.0, hit_prob=0.7, clamp=2.0)
    for _ in range(10):
        g.integrate(0.0, 0.0, np.array([[1.0, 0.0]]))
    r, c = cell(g, 1.0, 0.0)
    assert g.value[r, c] == pytest.approx(2.0)
    rr, cc = cell(g, 0.5, 0.0)
    assert g.value[rr, cc] == pytest.approx(-2.0)


def test_weighted_update_follows_the_thesis_formula():
    w = 0.6
    g = GridMap(0.05, 0.0, 0.0, 10.0, mode="weighted", w=w)
    g.integrate(0.0, 0.0, np.array([[1.0, 0.0]]))
    r, c = cell(g, 1.0, 0.0)
    rr, cc = cell(g, 0.5, 0.0)
    assert g.value[r, c] == pytest.approx(w * 0.5 + (1 - w) * 1.0)
    assert g.value[rr, cc] == pytest.approx(w * 0.5)
    g.integrate(0.0, 0.0, np.array([[1.0, 0.0]]))
    assert g.value[r, c] == pytest.approx(w * (w * 0.5 + (1 - w)) + (1 - w))


def test_grid_grows_and_keeps_its_content():
    g = GridMap(0.05, 0.0, 0.0, 4.0, grow_step_m=2.0)
    g.integrate(0.0, 0.0, np.array([[1.0, 0.5]]))
    before = g.to_message(0.0)
    assert g.ensure_contains(-5.0, -1.0, 1.0, 1.0)
    assert g.width > 80 and g.generation == 1
    after = g.to_message(0.0)
    assert (after.origin_x, after.origin_y, after.width, after.height) == pytest.approx(
        (before.origin_x, before.origin_y, before.width, before.height))
    assert np.array_equal(after.data, before.data)
    assert not g.ensure_contains(-1.0, -1.0, 1.0, 1.0)
    fixed = GridMap(0.05, 0.0, 0.0, 4.0, grow=False)
    assert not fixed.ensure_contains(-50, -50, 50, 50) and fixed.width == 80
    fixed.integrate(0.0, 0.0, np.array([[10.0, 0.0], [1.0, 0.0]]))   # outside hit dropped, no error
    assert (fixed.value > 0).sum() == 1


def test_message_is_the_known_bounding_box_with_margin():
    g = GridMap(0.05, 0.0, 0.0, 20.0)
    g.integrate(0.01, 0.01, np.array([[1.01, 0.01], [0.01, 1.01]]))
    msg = g.to_message(3.0, seq=4, margin_cells=5)
    assert msg.stamp == 3.0 and msg.seq == 4 and msg.resolution == 0.05
    assert 25 <= msg.width <= 40 and 25 <= msg.height <= 40       # not the 400 x 400 allocation
    assert msg.data.dtype == np.int8 and set(np.unique(msg.data)) <= set(range(-1, 101))
    r, c = msg.world_to_cell(1.01, 0.01)
    assert msg.data[int(r), int(c)] > 50
    r, c = msg.world_to_cell(0.5, 0.01)
    assert 0 <= msg.data[int(r), int(c)] < 50
    r, c = msg.world_to_cell(0.8, 0.8)
    assert msg.data[int(r), int(c)] == -1


@pytest.mark.parametrize("mode", ["logodds", "weighted"])
def test_compiled_update_is_bit_identical_to_the_opencv_path(mode):
    pytest.importorskip("numba")
    from services.slam import occupancy_grid

    occupancy_grid.warm_up()
    assert occupancy_grid._ready
    rng = np.random.default_rng(3)
    grids = [GridMap(0.05, 0.0, 0.0, 12.0, mode=mode, clamp=1.0) for _ in range(2)]
    grids[0].compiled, grids[1].compiled = False, True
    for g in grids:                        # cells the rays leave alone keep their bits, the tables' +0 / x1 do
        g.value[100:110, 100:200] = -0.0   # not: -0 becomes +0 and (log-odds) values beyond the clamp are clamped
        g.value[150:160, 100:200] = 3.0
    for k in range(40):                    # repeated hits on the same walls (running means, clamp) + free rays
        x, y, t = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)
        a = np.linspace(-math.pi, math.pi, 300, endpoint=False)
        r = rng.uniform(0.3, 4.0, a.size)
        r[::7] = 3.0 / np.maximum(np.abs(np.cos(a[::7])), 0.2)     # a wall seen from many poses
        hits = np.column_stack([x + r * np.cos(a + t), y + r * np.sin(a + t)])
        free = np.column_stack([x + 2 * np.cos(a[:20]), y + 2 * np.sin(a[:20])]) if k % 3 == 0 else None
        if k == 6:
            hits = hits[:0]                 # no-return beams only
        for g in grids:
            g.integrate(x, y, hits, free, free_stop_m=0.1 if k % 2 else 0.0)
    a, b = grids
    for name in ("value", "known", "hit_x", "hit_y", "hit_n"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.value.view(np.uint32), b.value.view(np.uint32))     # -0 vs +0 too
    assert a.known_bbox() == b.known_bbox() and a.updates == b.updates
    assert (b.hit_n > 1).sum() > 50                         # running means exercised
    if mode == "logodds":
        assert (b.value == 1.0).any() and (b.value == -1.0).any()   # both clamps reached


def test_compiled_stable_argsort_equals_numpy_stable():
    """The grouping's sort (insertion-sorted runs, then merges) gives np.argsort(kind="stable")'s
    indices: sizes around the run length, many ties, runs as in scan order, any order."""
    pytest.importorskip("numba")
    from services.slam import occupancy_grid as og

    og._apply_fn()
    sort = og._stable_argsort_nb
    assert sort is not og._stable_argsort
    rng = np.random.default_rng(3)
    for n in [0, 1, 2, 15, 16, 17, 31, 32, 33, 47, 600, 1025]:
        for top in (2, 40, 10**12):
            k = rng.integers(0, top, n).astype(np.int64)
            np.testing.assert_array_equal(sort(k), np.argsort(k, kind="stable"))
        runs = np.concatenate([np.sort(rng.integers(0, 50, 23))[::s] for s in (1, -1, 1)]).astype(np.int64)
        np.testing.assert_array_equal(sort(runs), np.argsort(runs, kind="stable"))
