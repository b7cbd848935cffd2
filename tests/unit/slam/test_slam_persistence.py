"""State files, safe map saves, autosave generations: round trips, damage, atomicity, unsafe names."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from services.maps.map_io import bundled_map_path, load_map
from services.slam import persistence as ps
from services.slam import synthetic as syn
from services.slam.options import SlamOptions
from services.slam.slam import Slam

ROOM = syn.room(10.0, 8.0, seed=3)
ANGLES = syn.a1m8_angles(600, seed=1)
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def mapped_slam(scans: int = 12) -> Slam:
    rng = np.random.default_rng(0)
    slam = Slam(SlamOptions(initial_x_m=2.0, initial_y_m=2.0))
    for k in range(scans):
        pose = (2.0 + 0.05 * k, 2.0 + 0.02 * k, 0.03 * k)
        slam.update(ANGLES, syn.noisy_scan(ROOM, pose, ANGLES, rng), stamp=k / 7.0)
    return slam


def test_state_round_trip_restores_grid_pose_and_trajectory(tmp_path):
    slam = mapped_slam()
    data = ps.encode_state(slam.export_state())
    state = ps.decode_state(data)
    other = Slam(SlamOptions(resolution_m=0.05))
    other.import_state(state)
    a, b = slam.occupancy_grid(1.0), other.occupancy_grid(1.0)
    assert (a.width, a.height, a.origin_x, a.origin_y) == (b.width, b.height, b.origin_x, b.origin_y)
    assert np.array_equal(a.data, b.data)
    assert np.array_equal(slam.grid.hit_x, other.grid.hit_x) and np.array_equal(slam.grid.value, other.grid.value)
    assert other.pose == pytest.approx(slam.pose, abs=1e-12)
    assert len(other.trajectory) == len(slam.trajectory) == 12
    assert other.scans == slam.scans and other.seq == slam.seq
    # continues in the same frame: the next scan matches where it is
    rng = np.random.default_rng(5)
    truth = (2.0 + 0.05 * 12, 2.0 + 0.02 * 12, 0.03 * 12)
    p = other.update(ANGLES, syn.noisy_scan(ROOM, truth, ANGLES, rng), stamp=2.0)
    assert math.hypot(p.x - truth[0], p.y - truth[1]) < 0.03


def test_grid_options_come_from_the_state():
    slam = mapped_slam(3)
    other = Slam(SlamOptions(resolution_m=0.1, search_linear_m=0.4))
    other.import_state(slam.export_state())
    assert other.options.resolution_m == 0.05 and other.options.search_linear_m == 0.4


@pytest.mark.parametrize("damage", ["truncate", "flip", "magic", "empty"])
def test_damaged_state_is_one_line_error(tmp_path, damage):
    data = bytearray(ps.encode_state(mapped_slam(2).export_state()))
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 2] ^= 0x40
    elif damage == "magic":
        data[:8] = b"NOTMAGIC"
    else:
        data = bytearray()
    path = tmp_path / "x.slam"
    path.write_bytes(bytes(data))
    with pytest.raises(ps.StateError) as exc:
        ps.read_state(str(path))
    msg = str(exc.value)
    assert "\n" not in msg and "x.slam" in msg


def test_import_rejects_inconsistent_state():
    state = mapped_slam(2).export_state()
    state["grid"]["value"] = state["grid"]["value"][:-1]
    with pytest.raises(ps.StateError, match="value"):
        Slam().import_state(state)
    state = mapped_slam(2).export_state()
    state["pose"] = [1.0, float("nan"), 0.0]
    with pytest.raises(ps.StateError, match="pose"):
        Slam().import_state(state)


def test_autosave_generations_and_fallback(tmp_path):
    store = ps.AutosaveStore(str(tmp_path / "st"))
    assert store.load() == (None, None, [])
    slam = mapped_slam(3)
    store.save(slam.export_state())
    first_pose = slam.pose
    slam.pose = (5.0, 5.0, 1.0)
    store.save(slam.export_state())
    state, path, problems = store.load()
    assert path == store.path and state["pose"] == [5.0, 5.0, 1.0] and problems == []
    # the newest generation damaged: one line, the previous generation is used
    with open(store.path, "r+b") as handle:
        handle.truncate(100)
    state, path, problems = store.load()
    assert path == store.prev_path and state["pose"] == pytest.approx(list(first_pose))
    assert len(problems) == 1 and "truncated" in problems[0] and "\n" not in problems[0]
    assert not [f for f in os.listdir(store.directory) if f.endswith(".tmp")]


def test_a_failed_replace_leaves_the_previous_files(tmp_path, monkeypatch):
    slam = mapped_slam(3)
    grid = slam.occupancy_grid(0.0)
    saved = ps.save_map_files(str(tmp_path), "mine", grid, slam.export_state())
    before = {p: open(p, "rb").read() for p in (saved.pgm, saved.yaml, saved.state)}

    def crash(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ps.os, "replace", crash)
    slam.pose = (9.0, 9.0, 0.0)
    with pytest.raises(ps.SaveError, match="No space left"):
        ps.save_map_files(str(tmp_path), "mine", grid, slam.export_state(), overwrite=True)
    for p, content in before.items():
        assert open(p, "rb").read() == content
    assert sorted(os.listdir(tmp_path)) == ["mine.pgm", "mine.slam", "mine.yaml"]


SAVER = textwrap.dedent("""
    import sys, numpy as np
    from services.slam import persistence as ps
    from schemas import OccupancyGrid
    store = ps.AutosaveStore(sys.argv[1])
    k = 0
    print("ready", flush=True)
    while True:
        k += 1
        big = np.full((1200, 1200), k, np.float32)        # a ~6 MB generation, numbered k
        data = np.full((400, 500), k % 100, np.int8)
        grid = OccupancyGrid(stamp=0.0, seq=k, resolution=0.05, width=500, height=400, origin_x=float(k),
                             origin_y=0.0, data=data)
        store.save({"k": k, "big": big})
        ps.save_map_files(sys.argv[2], "mine", grid, {"k": k}, overwrite=True)
""")


def test_kill_during_saves_leaves_intact_files(tmp_path):
    """SIGKILL a process that saves in a loop, at arbitrary moments: every file still loads and
    the autosave and the map files each hold one complete generation."""
    st, maps = tmp_path / "st", tmp_path / "maps"
    env = dict(os.environ, PYTHONPATH=REPO)
    for delay in (0.35, 0.6, 0.9, 1.3, 1.7):
        p = subprocess.Popen([sys.executable, "-c", SAVER, str(st), str(maps)], env=env, cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        assert p.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 60
        while not (maps / "mine.yaml").exists() and time.monotonic() < deadline:   # at least one save
            time.sleep(0.02)
        time.sleep(delay)          # the kill moment, not synchronisation
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        state, path, problems = ps.AutosaveStore(str(st)).load()
        assert state is not None and problems == [], problems
        assert np.all(state["big"] == state["k"])
        assert ps.read_state(str(maps / "mine.slam"))["k"] >= 1
        img = load_map(str(maps / "mine.yaml"))
        assert img.occupied.shape == (400, 500)


@pytest.mark.parametrize("name", ["..", "../x", "a/../../b", "/etc/passwd", "sub/mine", "~/mine", "", "  ",
                                  ".hidden", "a b", "C:\\x", None, 3])
def test_unsafe_save_names_are_refused(tmp_path, name):
    with pytest.raises(ps.SaveError) as exc:
        ps.save_map_files(str(tmp_path / "maps"), name, mapped_slam(1).occupancy_grid(0.0))
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "maps").exists() or not os.listdir(tmp_path / "maps")


def test_save_lands_in_maps_dir_and_refuses_overwrite(tmp_path):
    slam = mapped_slam(3)
    grid = slam.occupancy_grid(0.0)
    maps = tmp_path / "maps"
    saved = ps.save_map_files(str(maps), "mine.yaml", grid, slam.export_state())
    assert saved.yaml == str(maps / "mine.yaml") and saved.state == str(maps / "mine.slam")
    img = load_map(saved.yaml)
    assert img.occupied.sum() > 50 and img.origin_x == pytest.approx(grid.origin_x)
    with pytest.raises(ps.SaveError, match="already exists"):
        ps.save_map_files(str(maps), "mine", grid)
    ps.save_map_files(str(maps), "mine", grid, overwrite=True)
    # load by name or path: the state wins over the image
    state, what = ps.load_map_state("mine", str(maps), SlamOptions())
    assert what.endswith("mine.slam") and "from_image" not in state
    state, what = ps.load_map_state(str(maps / "mine.yaml"), "/nonexistent", SlamOptions())
    assert what.endswith("mine.slam")
    with pytest.raises(ps.StateError, match="no .slam or .yaml"):
        ps.load_map_state("other", str(maps), SlamOptions())


def test_a_map_image_becomes_a_fixed_grid():
    img = load_map(bundled_map_path("generic"))
    opts = SlamOptions(grow=False)
    slam = Slam(opts)
    slam.import_state(ps.grid_state_from_map(img, opts))
    g = slam.occupancy_grid(0.0)
    data = g.data.reshape(g.height, g.width)
    r0 = int(round((img.origin_y - g.origin_y) / g.resolution))
    c0 = int(round((img.origin_x - g.origin_x) / g.resolution))
    crop = data[r0:r0 + img.height, c0:c0 + img.width]
    occ = crop > 50
    assert not (occ & ~img.occupied).any()                      # only obstacle cells are occupied ...
    free = ~img.occupied & ~img.unknown
    near_free = np.zeros_like(free)
    near_free[1:] |= free[:-1]; near_free[:-1] |= free[1:]; near_free[:, 1:] |= free[:, :-1]; near_free[:, :-1] |= free[:, 1:]
    assert np.array_equal(occ, img.occupied & near_free)         # ... the ones a lidar can see
    assert np.array_equal((crop >= 0) & (crop < 50), free)       # free stays free
    assert not (img.unknown & (crop >= 0)).any()
