"""Pose graph + loop closure: a simulated loop closes (trajectory and map error before/after),
injected false closures do not move the map, the worker thread, and the graph state round trip."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

pytest.importorskip("gtsam")

from services.slam import synthetic as syn  # noqa: E402
from services.slam.options import SlamOptions  # noqa: E402
from services.slam.pose_graph import Edge  # noqa: E402
from services.slam.slam import Slam, compose, relative  # noqa: E402

ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)


def ring(seed: int = 0) -> np.ndarray:
    """A 30 m x 10 m ring corridor (2 m wide) round a block; boxes on the south wall fix x there,
    the north corridor is featureless for ~14 m (its ends beyond the 8 m range)."""
    rng = np.random.default_rng(seed)
    s = [(0, 0, 30, 0), (30, 0, 30, 10), (30, 10, 0, 10), (0, 10, 0, 0),
         (2, 2, 28, 2), (28, 2, 28, 8), (28, 8, 2, 8), (2, 8, 2, 2)]
    for x in np.sort(rng.uniform(1, 27, 12)):
        w, d = rng.uniform(0.2, 0.5), rng.uniform(0.2, 0.4)
        s += [(x, 0, x, d), (x, d, x + w, d), (x + w, d, x + w, 0)]
    return np.array(s, float)


def ring_path(step: float = 0.15, turn: float = math.radians(10)) -> list:
    """Once round the ring and 4 m past the start, turning on the spot at the corners."""
    corners = [(4, 1), (29, 1), (29, 9), (1, 9), (1, 1), (8, 1)]
    out, th = [], 0.0
    for (ax, ay), (bx, by) in zip(corners[:-1], corners[1:]):
        h = math.atan2(by - ay, bx - ax)
        while out and abs(math.atan2(math.sin(h - th), math.cos(h - th))) > 1e-9:
            d = math.atan2(math.sin(h - th), math.cos(h - th))
            th += max(-turn, min(turn, d))
            out.append((ax, ay, th))
        th = h
        n = int(round(math.hypot(bx - ax, by - ay) / step))
        out += [(ax + (bx - ax) * k / n, ay + (by - ay) * k / n, h) for k in range(n)]
    return out


WORLD = ring()
PATH = ring_path()


def drive(loop_closure: bool, background: bool = False):
    """Odometry 6 % long (injected drift): the featureless corridor stretches; returns the slam
    and the final trajectory (each scan on its optimised key frame)."""
    rng = np.random.default_rng(1)
    slam = Slam(SlamOptions(initial_x_m=PATH[0][0], initial_y_m=PATH[0][1], loop_closure=loop_closure,
                            loop_background=background))
    link = []
    for k, p in enumerate(PATH):
        prior = None
        if k:
            d = relative(PATH[k - 1], p)
            prior = (d[0] * 1.06, d[1] * 1.06, d[2])
        out = slam.update(ANGLES, syn.noisy_scan(WORLD, p, ANGLES, rng, 0.01), k * 0.15, motion_prior=prior)
        pose = (out.x, out.y, out.theta)
        if slam.backend is not None:
            kf = len(slam.backend.graph) - 1
            link.append((kf, relative(tuple(slam.backend.graph.poses[kf]), pose)))
        else:
            link.append((-1, pose))
    if slam.backend is not None:
        for k in range(3):           # let the worker finish; each update takes a waiting result
            assert slam.backend.wait_idle(120.0)
            slam.update(ANGLES, syn.noisy_scan(WORLD, PATH[-1], ANGLES, rng, 0.01), (len(PATH) + k) * 0.15)
        gp = slam.backend.graph.poses
    est = np.array([compose(tuple(gp[kf]), r) if kf >= 0 else r for kf, r in link])
    return slam, est


def map_error_m(slam: Slam) -> float:
    """Mean distance [m] from the map's occupied cells to the true walls."""
    g = slam.occupancy_grid(0.0)
    occ = g.data > 50
    truth = np.zeros_like(occ, np.uint8)
    for x0, y0, x1, y1 in WORLD:
        r0, c0 = g.world_to_cell(x0, y0)
        r1, c1 = g.world_to_cell(x1, y1)
        cv2.line(truth, (int(c0), int(r0)), (int(c1), int(r1)), 1, 1)
    dist = cv2.distanceTransform(1 - truth, cv2.DIST_L2, 5)
    return float(dist[occ].mean()) * g.resolution


@pytest.fixture(scope="module")
def runs():
    return {"off": drive(False), "on": drive(True)}


def test_a_simulated_loop_closes(runs):
    truth = np.array(PATH)
    err = {k: np.hypot(*(est[:, :2] - truth[:, :2]).T) for k, (_, est) in runs.items()}
    slam_on = runs["on"][0]
    assert slam_on.loop_closures >= 1 and slam_on.backend.rerenders >= 1
    assert err["off"][-1] > 0.5                       # back at the start, 0.5 m+ off without closure
    assert err["on"][-1] < 0.05                       # ... closed
    ate = {k: float(np.sqrt((e ** 2).mean())) for k, e in err.items()}
    assert ate["on"] < 0.6 * ate["off"], ate
    m_off, m_on = map_error_m(runs["off"][0]), map_error_m(runs["on"][0])
    assert m_on < 0.75 * m_off, (m_off, m_on)        # the doubled walls at the start are gone


def test_injected_false_closures_do_not_move_the_map(runs):
    slam = runs["on"][0]
    g = slam.backend.graph
    clean = g.optimise()
    rng = np.random.default_rng(3)
    n = len(g)
    injected = 0
    for _ in range(12):              # false closures between far-apart nodes, 0.5-3 m and 5-40 deg off
        i, j = sorted(rng.choice(n, 2, replace=False))
        true_rel = relative(tuple(clean[i]), tuple(clean[j]))
        off = rng.uniform(0.5, 3.0) * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        dth = math.radians(rng.uniform(5, 40)) * rng.choice([-1, 1])
        g.add_edge(Edge(int(i), int(j), true_rel[0] + off[0], true_rel[1] + off[1], true_rel[2] + dth,
                        0.05, math.radians(1.0), "loop"))
        injected += 1
    before = g.rejected_loops
    moved = g.optimise()
    shift = np.hypot(moved[:, 0] - clean[:, 0], moved[:, 1] - clean[:, 1])
    assert shift.max() < 0.05, shift.max()
    assert g.rejected_loops - before >= injected


def test_loop_closure_runs_off_the_scan_thread():
    slam, est = drive(True, background=True)
    assert slam.backend._thread is not None and slam.loop_closures >= 1
    err = np.hypot(*(est[:, :2] - np.array(PATH)[:, :2]).T)
    assert err[-1] < 0.1
    slam.close()
    assert not slam.backend._thread.is_alive()


def test_graph_state_round_trip(runs):
    slam = runs["on"][0]
    state = slam.graph_state()
    other = Slam(SlamOptions(loop_background=False))
    other.load_graph_state(state)
    a, b = slam.backend.graph, other.backend.graph
    assert np.array_equal(a.poses, b.poses) and a.edges == b.edges and a.stamps == b.stamps
    assert all(np.array_equal(x.points, y.points) for x, y in zip(slam.backend.frames, other.backend.frames))
    assert other.loop_closures == slam.loop_closures


def test_export_state_carries_the_pose_graph_through_a_state_file(runs):
    from services.slam.persistence import decode_state, encode_state

    slam = runs["on"][0]
    data = encode_state(slam.export_state())
    other = Slam(SlamOptions(loop_background=False))
    other.import_state(decode_state(data))
    assert len(other.backend.graph) == len(slam.backend.graph) > 100
    assert np.allclose(other.backend.graph.poses, slam.backend.graph.poses)
    assert [e.kind for e in other.backend.graph.edges].count("loop") == [e.kind for e in slam.backend.graph.edges].count("loop")
    assert other._last_kf == pytest.approx(tuple(slam.backend.graph.poses[-1]))


def _scan_keyframe(world, pose, angles, rng, noise_std_m):
    """A key frame of the noisy scan of segment ``world`` from the true ``pose`` (8 m range)."""
    from services.slam.keyframes import KeyFrame

    r = syn.noisy_scan(world, pose, angles, rng, noise_std_m)
    v = (r > 0) & (r < 8.0)
    return KeyFrame(np.column_stack([r[v] * np.cos(angles[v]), r[v] * np.sin(angles[v])]).astype(np.float32),
                    angles[~v].astype(np.float32), (0.0, 0.0), 0.0)


def _partial_overlap_closure():
    """Key frames looking +x along y = 3.6 of a 16 m x 8 m room (x 2..5, 180 deg FOV, 8 m), a
    detour, then back looking -x to x = 7: the last key frame sees the room's west part, which the
    old key frames never saw (fewer than half its points land on their observed cells). Its
    estimate drifted 0.25 / -0.15 m, 3 deg. Returns (options, estimated poses, frames, graph,
    true poses)."""
    from services.slam.pose_graph import PoseGraph

    world = syn.room(16.0, 8.0, seed=3, boxes=12)
    fov = np.radians(np.arange(-90.0, 90.5, 1.0))
    rng = np.random.default_rng(0)

    truth = [(x, 3.6, 0.0) for x in np.arange(2.0, 5.01, 0.3)] + [(11.5, 3.8, math.pi / 2)]
    truth += [(x, 3.6, math.pi) for x in np.arange(10.0, 6.99, -0.5)]
    est = np.array(truth, float)
    est[-1] += (0.25, -0.15, math.radians(3.0))
    frames = [_scan_keyframe(world, p, fov, rng, 0.01) for p in truth]
    g = PoseGraph()
    for k, p in enumerate(est):
        g.add_node(p, float(k))
        if k:
            g.add_edge(Edge(k - 1, k, 0.0, 0.0, 0.0, 0.05, math.radians(1.0), "seq"))
    o = SlamOptions(range_max_m=8.0, loop_min_travel_m=3.0, loop_submap_keyframes=4)
    return o, est, frames, g, truth


def test_a_closure_is_scored_on_the_submaps_observed_cells():
    """A true closure whose scan half leaves the submap: its score over all points is below
    loop_min_score (the old rule refused it); over the points on observed cells it passes and
    the measured pose is the true one; a higher loop_min_overlap refuses it, saying why.
    (This world's boxes are zero-thickness segments: the closing scan sees 28 % of its observed
    points on faces the submap saw only from the far side, below loop_max_far_side.)"""
    from services.slam.keyframes import render
    from services.slam.likelihood import build_likelihood
    from services.slam.loop_closure import _seen, match_submap
    from services.slam.refine import score_at

    o, est, frames, g, truth = _partial_overlap_closure()
    n, cand = len(est) - 1, 4
    sub = render(o, est, frames, range(0, 9), size_m=20.0, cap=False)
    lf = build_likelihood(sub, -2.0, -4.0, 18.0, 12.0, o.likelihood_sigma_m)
    pts = frames[n].points.astype(np.float64)
    overlap = float(_seen(sub, pts, *truth[n]).mean())
    assert 0.4 <= overlap < 0.5 and score_at(lf, pts, *truth[n]) < o.loop_min_score
    why: list = []
    c = match_submap(o, est, frames, g, n, cand, 1.0, why=why)
    assert c is not None, why
    true_rel = relative(truth[cand], truth[n])
    assert math.hypot(c.edge.dx - true_rel[0], c.edge.dy - true_rel[1]) < 0.03
    assert abs(math.atan2(math.sin(c.edge.dth - true_rel[2]), math.cos(c.edge.dth - true_rel[2]))) < math.radians(1.0)
    why = []
    assert match_submap(o.with_changes(loop_min_overlap=0.9), est, frames, g, n, cand, 1.0, why=why) is None
    assert why and why[0].startswith("overlap")


def _two_rooms():
    """Rooms A (x 0..6) and B (x 6.2..16) of a 20 m deep building, split by a 0.2 m thick wall
    (faces x = 6.0 and 6.2). Key frames across room A (360 deg scans, 8 m range), then one in
    room B 1 m from the wall (it sees only the wall's east face), its estimate a wall's thickness
    west of the truth, where that face lands on the submap's west face. Returns (options,
    estimated poses, frames, graph, true poses)."""
    from services.slam.pose_graph import PoseGraph

    world = np.array([(0, 0, 16, 0), (16, 0, 16, 20), (16, 20, 0, 20), (0, 20, 0, 0),
                      (6.0, 0, 6.0, 20), (6.2, 0, 6.2, 20), (2.5, 8.0, 3.0, 8.0), (3.0, 8.0, 3.0, 8.4)], float)
    angles = np.radians(np.arange(-180.0, 180.0, 1.0))
    rng = np.random.default_rng(1)

    truth = [(x, 10.0, 0.0) for x in np.arange(1.0, 5.01, 0.3)] + [(7.2, 10.0, 0.0)]
    est = np.array(truth, float)
    est[-1] += (-0.2, 0.0, 0.0)
    frames = [_scan_keyframe(world, p, angles, rng, 0.005) for p in truth]
    g = PoseGraph()
    for k, p in enumerate(est):
        g.add_node(p, float(k))
        if k:
            g.add_edge(Edge(k - 1, k, *relative(est[k - 1], est[k]), 0.05, math.radians(1.0), "seq"))
    o = SlamOptions(range_max_m=8.0, loop_min_travel_m=3.0, loop_submap_keyframes=4)
    return o, est, frames, g, truth


def test_a_wall_seen_from_the_next_room_does_not_close_a_loop():
    """The scan from room B sees the dividing wall's east face; the submap saw only its west face,
    a wall's thickness away. Matched one face onto the other, over 90 % of the scan's points land
    on observed cells, scoring well: with loop_max_far_side off that passes as a closure 0.2 m
    off the truth (the maze's 0.19 m / 1.1 deg one folded a corridor by 0.35 m); by default it
    is refused, nearly all of those points lying on a surface the submap saw only from the far
    side. From room A itself no point is on a far side."""
    from services.slam.keyframes import render
    from services.slam.loop_closure import _seen, _seen_same_side, match_submap

    o, est, frames, g, truth = _two_rooms()
    n, cand = len(est) - 1, 4
    off = o.with_changes(loop_max_far_side=1.0)
    why: list = []
    c = match_submap(off, est, frames, g, n, cand, 0.1, why=why)
    assert c is not None, why                      # the failure mode, reproduced
    true_rel = relative(truth[cand], truth[n])
    assert math.hypot(c.edge.dx - true_rel[0], c.edge.dy - true_rel[1]) > 0.15
    why = []
    assert match_submap(o, est, frames, g, n, cand, 0.1, why=why) is None
    assert why and why[0].startswith("far side"), why
    sub = render(o, est, frames, range(0, 9), size_m=20.0, cap=False)
    pts = frames[11].points.astype(np.float64)   # a room-A scan at its true pose
    same, seen = _seen_same_side(sub, pts, *truth[11], (0.0, 0.0), 0.15), _seen(sub, pts, *truth[11])
    assert seen.mean() > 0.9 and same.mean() >= seen.mean() - 0.02


def test_candidates_up_to_loop_candidate_distance():
    """A key frame 10 m away is a candidate only with loop_candidate_distance_m >= 10 m; the
    search radius stays the travel-grown one (the window is around the new key frame)."""
    from services.slam.loop_closure import candidates

    # out along x for 30 m, then back up a parallel line 10 m north
    poses = np.array([(x, 0.0, 0.0) for x in np.arange(0.0, 30.01, 0.3)] +
                     [(30.0, y, math.pi / 2) for y in np.arange(0.3, 10.01, 0.3)] +
                     [(x, 10.0, math.pi) for x in np.arange(29.7, 14.99, -0.3)])
    n = len(poses) - 1
    o = SlamOptions()
    assert candidates(o, poses, n) == []                           # nothing within 4 m
    far = candidates(o.with_changes(loop_candidate_distance_m=15.0), poses, n)
    from services.slam.pose_graph import path_lengths

    first = [(i, r) for i, r in far if abs(poses[i, 1]) < 1e-9]      # the first leg, 10 m south
    assert first and math.hypot(*(poses[first[0][0], :2] - poses[n, :2])) == pytest.approx(10.0, abs=0.2)
    s = path_lengths(poses)
    for i, r in first:                   # the window: the travel-grown radius, not the distance
        assert r == pytest.approx(min(o.loop_search_radius_m + o.loop_search_growth * (s[n] - s[i]), o.loop_search_max_m))
