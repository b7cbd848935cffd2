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



def test_beam_model_wall_slack_takes_returns_inside_a_thickened_wall():
    """A SLAM map's walls lie a cell or two inwards (grazing returns thicken them): at the true pose
    the beams return inside the mapped wall, past its first cell. With ``wall_slack_m`` such returns
    agree; a wrong pose still disagrees and sees through walls."""
    import cv2

    thick = cv2.dilate(MAP.occupied.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)   # 2 cells inwards
    known = ~MAP.unknown | thick
    world = World(MAP, (10.0, 7.0, 0.3), seed=0)
    a, r, _q = world.scan()
    strict = BeamModel(thick, known, MAP.resolution, MAP.origin_x, MAP.origin_y)
    agree0, _ = strict.agreement(a, r, (10.0, 7.0, 0.3))
    through0 = strict.see_through()
    slack = BeamModel(thick, known, MAP.resolution, MAP.origin_x, MAP.origin_y, wall_slack_m=0.15)
    agree1, counted1 = slack.agreement(a, r, (10.0, 7.0, 0.3))
    assert through0 > 0.2 and agree0 < 0.8                  # 0.1 m past the mapped surface: "through"
    # (the dilation also closes a few gaps and doors the lidar sees through: those stay "through")
    assert agree1 > 0.9 and counted1 > 0.9 and slack.see_through() < through0 / 3
    agree2, _ = slack.agreement(a, r, (10.4, 7.0, 0.3))
    assert agree2 < 0.6 and slack.see_through() > 0.1


def test_beam_model_wall_slack_does_not_excuse_seeing_through():
    """A return beyond a thin wall (free space between) or deep inside a solid block sees through
    it, slack or not."""
    res = 0.05
    occ = np.zeros((80, 120), bool)                   # 6 m x 4 m, origin (0, 0)
    occ[:, 60] = True                                 # a one-cell wall at x = 3.0 .. 3.05
    occ[:, 62:] = True                                # and solid from x = 3.1 on
    known = np.ones_like(occ)
    a = np.radians(np.linspace(-20.0, 20.0, 41))
    bm = BeamModel(occ, known, res, 0.0, 0.0, wall_slack_m=0.15, clear=~occ)
    r = 1.0 / np.cos(a)                               # from (2, 2) facing +x: the thin wall's surface
    assert bm.agreement(a, r, (2.0, 2.0, 0.0))[0] > 0.95
    r_behind = 1.1 / np.cos(a)                        # the surface behind it (free cell x = 3.05 .. 3.1 between)
    assert bm.agreement(a, r_behind, (2.0, 2.0, 0.0))[0] < 0.1 and bm.see_through() > 0.9
    deep = np.zeros_like(occ)
    deep[:, 60:] = True                               # solid from x = 3.0: a return 0.5 m inside it
    bm = BeamModel(deep, known, res, 0.0, 0.0, wall_slack_m=0.15, clear=~deep)
    assert bm.agreement(a, 1.5 / np.cos(a), (2.0, 2.0, 0.0))[0] < 0.1 and bm.see_through() > 0.9
    assert bm.agreement(a, 1.08 / np.cos(a), (2.0, 2.0, 0.0))[0] > 0.95       # 8 cm inside: the surface


def test_beam_model_faint_edge_is_no_contradiction():
    """A return short of the wall a ray stops at, on cells with occupied evidence too faint to stop
    a ray (a SLAM map's weakly seen edge), agrees with ``wall_slack_m``; one in space seen free
    still contradicts the map."""
    res = 0.05
    occ = np.zeros((80, 120), bool)
    occ[:, 80] = True                                 # a wall at x = 4.0
    faint = np.zeros_like(occ)
    faint[:, 60] = True                               # faint evidence at x = 3.0 .. 3.05
    known = np.ones_like(occ)
    a = np.radians(np.linspace(-20.0, 20.0, 41))
    r = 1.02 / np.cos(a)                              # from (2, 2) facing +x: returns on the faint edge
    strict = BeamModel(occ, known, res, 0.0, 0.0, clear=~(occ | faint))
    slack = BeamModel(occ, known, res, 0.0, 0.0, wall_slack_m=0.15, clear=~(occ | faint))
    assert strict.agreement(a, r, (2.0, 2.0, 0.0))[0] < 0.1
    assert slack.agreement(a, r, (2.0, 2.0, 0.0))[0] > 0.95
    r_free = 0.6 / np.cos(a)                          # short returns in space seen free: contradiction
    agree, counted = slack.agreement(a, r_free, (2.0, 2.0, 0.0))
    assert agree < 0.1 and counted > 0.9

def test_options_are_validated():
    with pytest.raises(ValueError, match="min_agreement"):
        LocalizerOptions(min_agreement=1.5)
    with pytest.raises(ValueError, match="lost_after"):
        LocalizerOptions(lost_after=0)
    with pytest.raises(ValueError, match="wall_slack_m"):
        LocalizerOptions(wall_slack_m=-0.1)
    with pytest.raises(ValueError, match="mode"):
        Localizer(Slam(), "dancing")


# --- multi-hypothesis relocalization: a view that matches two places ------------------------------
def _symmetric_hall(clue: bool) -> "MapImage":
    """A 24 x 6 m hall whose two ends are the same under a half turn about its centre (pillars at
    (3, 2) and (21, 4)); with ``clue``, one pillar at (12, 1.2) (its mirror place (12, 4.8) is empty),
    out of the lidar's 8 m reach from the ends: only driving towards the middle tells them apart."""
    from services.maps.map_io import MapImage

    res = 0.05
    occ = np.zeros((120, 480), bool)
    occ[:2, :] = occ[-2:, :] = True
    occ[:, :2] = occ[:, -2:] = True

    def pillar(x, y, half=0.25):
        occ[int((y - half) / res):int((y + half) / res), int((x - half) / res):int((x + half) / res)] = True

    pillar(3.0, 2.0)
    pillar(21.0, 4.0)
    if clue:
        pillar(12.0, 1.2, half=0.4)
    return MapImage(occupied=occ, unknown=np.zeros_like(occ), resolution=res, name="hall")


def _drive(loc: Localizer, world: World, scans: int):
    """Drive +x at 0.3 m/s, one scan per 1/7 s; the statuses, the first fix (or None) and the truth then."""
    statuses = []
    for k in range(scans):
        a, r, _q = world.scan()
        p = loc.update(a, r, k / 7.0)
        statuses.append(p.status)
        if p.status == "matched":
            return statuses, p, world.pose
        world.command(0.3, 0.0, 0.0)
        world.step(1.0 / 7.0)
    return statuses, None, world.pose


def _hall_localizer(hall) -> Localizer:
    opts = SlamOptions(grow=False)
    slam = Slam(opts)
    slam.import_state(grid_state_from_map(hall, opts))
    return Localizer(slam, "localizing", need_fix=True)


def test_look_alike_places_are_told_apart_as_the_robot_moves():
    hall = _symmetric_hall(clue=True)
    world = World(hall, (3.5, 3.0, 0.0), seed=5)
    loc = _hall_localizer(hall)
    a, r, _q = world.scan()
    first = loc.update(a, r, 0.0)
    # one view fits both ends: refused, both kept as hypotheses
    assert first.status == "lost" and "ambiguous" in loc.message, loc.message
    assert len(loc._hyps) >= 2
    ends = sorted((h.x, h.y) for h in loc._hyps[:2])
    assert math.hypot(ends[0][0] - 3.5, ends[0][1] - 3.0) < 0.1, ends       # the truth ...
    assert math.hypot(ends[1][0] - 20.5, ends[1][1] - 3.0) < 0.1, ends      # ... and its mirror
    world.command(0.3, 0.0, 0.0)
    world.step(1.0 / 7.0)
    statuses, fix, truth = _drive(loc, world, 200)
    assert fix is not None, loc.message
    assert math.hypot(fix.x - truth[0], fix.y - truth[1]) < 0.05, (fix, truth)
    assert abs(math.remainder(fix.theta - truth[2], 2 * math.pi)) < math.radians(2)
    assert loc.state == "tracking" and loc.last_fix.tracked > 0
    assert truth[0] > 4.0                      # it took driving towards the clue


def test_a_perfect_look_alike_is_never_accepted():
    hall = _symmetric_hall(clue=False)
    world = World(hall, (3.5, 3.0, 0.0), seed=6)
    loc = _hall_localizer(hall)
    statuses, fix, truth = _drive(loc, world, 70)
    assert fix is None, (fix, truth, loc.message)     # both ends fit all along: no fix, not a guess
    assert set(statuses) == {"lost"} and loc.state == "lost"
    assert len(loc._hyps) >= 2 and "ambiguous" in loc.message, loc.message
    xs = sorted(h.x for h in loc._hyps[:2])
    # the truth and its mirror, tracked (as of the last scan used: one per hyp_period_s, 0.18 m of driving)
    lag = 0.3 * loc.options.hyp_period_s + 0.05
    assert abs(xs[0] - truth[0]) < lag and abs(xs[1] - (24.0 - truth[0])) < lag, (xs, truth)


def test_shared_field_equals_the_slams_own_local_field():
    """The one likelihood field of the whole map that every candidate and hypothesis match reads
    has the values a field built around one pose has (a cell depends only on walls within 3 sigma),
    covers the lidar's range beyond the map, is built once, and is not left in the Slam's cache."""
    from services.slam.likelihood import build_likelihood

    loc = localizer()
    s = loc.slam
    f = loc.field()
    assert loc.field() is f                              # built once per map version
    g = s.grid
    r0, r1, c0, c1 = g.known_bbox()
    reach = int(s.options.range_max_m / g.resolution)
    assert f.r0 <= r0 - reach and f.c0 <= c0 - reach
    assert f.r0 + f.data.shape[0] >= r1 + reach and f.c0 + f.data.shape[1] >= c1 + reach
    local = build_likelihood(g, 5.0, 3.0, 9.0, 6.0, s.options.likelihood_sigma_m)
    h, w = local.data.shape
    i, j = local.r0 - f.r0, local.c0 - f.c0
    m = int(math.ceil(3.0 * s.options.likelihood_sigma_m / g.resolution)) + 2   # the local patch's own border
    np.testing.assert_array_equal(f.data[i + m:i + h - m, j + m:j + w - m], local.data[m:h - m, m:w - m])
    # a candidate's refinement reads it and leaves the Slam's cache empty
    world = World(MAP, (6.5, 3.5, 2.0), seed=5)
    a, r, _q = world.scan()
    pts, _ = s._points(a, r)
    from services.slam.localizer import _Start

    pose, score = loc._refine(pts, _Start(6.55, 3.47, 2.02))
    assert s._lf is None
    assert math.hypot(pose[0] - 6.5, pose[1] - 3.5) < 0.03 and score > 0.5


def test_a_barely_mapped_place_is_not_ruled_out_for_lack_of_evidence():
    """A hypothesis whose beams mostly meet unknown space (a corner a SLAM tour left unmapped) is
    not dropped for its low refined score there, and a place elsewhere like that, contradicting the
    map no more than the fix, is a rival (dropping the true place there let a look-alike win); beams
    that disagree, see through walls, or a low score on mapped space still count against."""
    from services.slam.localizer import Hypothesis

    loc = localizer()
    o = loc.options
    assert loc._consistent(0.9, 0.95, 0.9, 0.02)
    assert loc._consistent(0.14, 0.9, 0.22, 0.05)               # mostly unknown: the score is no evidence
    assert not loc._consistent(0.14, 0.9, 0.8, 0.05)            # mapped and a low score: a miss
    assert not loc._consistent(0.9, o.hyp_min_agreement - 0.01, 0.9, 0.02)
    assert not loc._consistent(0.9, 0.95, 0.9, o.hyp_max_see_through + 0.01)
    # rivals of a fix agreeing 96 % along the path, contradicting 3 % of its valid beams
    def place(score, agreement, counted_share, total=1000.0):
        counted = counted_share * total
        return Hypothesis(0.0, 0.0, 0.0, score=score, good=agreement * counted, counted=counted, total=total)
    assert loc._is_rival(place(0.85, 0.95, 0.9), 0.96, 0.03)     # fits about as well
    assert loc._is_rival(place(0.14, 0.86, 0.22), 0.96, 0.03)    # barely mapped, not contradicted
    assert not loc._is_rival(place(0.85, 0.80, 0.9), 0.96, 0.03)  # contradicts 18 %
    assert not loc._is_rival(place(0.14, 0.86, o.rival_min_counted - 0.05), 0.96, 0.03)  # nothing mapped


def test_disagreement_counts_contradicted_beams_not_unknown_space():
    """A hypothesis's disagreement is the share of its valid beams that contradict mapped space:
    at the true pose on a map whose east half was never seen it is no larger than on the whole map
    (the beams into unknown space are no evidence), while a wrong pose accumulates it."""
    from dataclasses import replace as dc_replace

    from services.slam.localizer import _Start

    truth = (9.0, 7.5, 0.3)
    world = World(MAP, truth, seed=8)
    a, r, _q = world.scan()
    unknown = MAP.unknown.copy()
    occupied = MAP.occupied.copy()
    h, w = occupied.shape
    cols = int((10.0 - MAP.origin_x) / MAP.resolution)
    unknown[:, cols:] = True
    occupied[:, cols:] = False
    half = dc_replace(MAP, unknown=unknown, occupied=occupied)
    out = {}
    for name, image in (("whole", MAP), ("half", half)):
        opts = SlamOptions(grow=False)
        slam = Slam(opts)
        slam.import_state(grid_state_from_map(image, opts))
        loc = Localizer(slam, "localizing", need_fix=True)
        pts, _ = slam._points(a, r)
        scans = [(a, r, pts, (0.0, 0.0, 0.0))]
        out[name] = loc._hypothesis(pts, _Start(*truth), scans, 360)
        if name == "whole":
            out["wrong"] = loc._hypothesis(pts, _Start(truth[0] + 1.5, truth[1] - 1.0, truth[2] + 0.5), scans, 360)
    assert out["half"].counted_share < out["whole"].counted_share - 0.2
    assert out["half"].disagreement <= out["whole"].disagreement + 0.01
    assert out["whole"].disagreement < 0.05
    assert out["wrong"].disagreement > 0.2


def test_a_rival_elsewhere_must_not_be_beaten_by_the_tracking_rule():
    """For a tracked fix, a place found elsewhere is a rival only if, tracked since the search with
    its share of contradicted beams, it would not trail the fix by the margin that accepts a tracked
    fix (else it was added, dropped and found again on every scan, spending the budget)."""
    from services.slam.localizer import Hypothesis

    loc = localizer()
    o = loc.options

    def place(score, agreement, counted_share, total=1000.0):
        counted = counted_share * total
        return Hypothesis(0.0, 0.0, 0.0, score=score, good=agreement * counted, counted=counted, total=total)

    top = Hypothesis(0.0, 0.0, 0.0, scans=40, disagreement=0.4)
    close = place(0.85, 0.99, 0.9)           # contradicts 0.9 % of its beams: ~0.37 over 41 scans
    far = place(0.85, 0.95, 0.9)             # contradicts 4.5 %: ~1.8 over 41 scans, > 0.4 + 1 and > 2 x 0.4
    assert loc._is_rival(close, 0.96, 0.01, top)
    assert loc._is_rival(far, 0.96, 0.01)                    # a single view: no tracking to compare with
    assert not loc._is_rival(far, 0.96, 0.01, top)
    # a barely mapped place contradicting little stays a rival, as for a single view
    assert loc._is_rival(place(0.14, 0.86, 0.12), 0.96, 0.01, top)
    assert o.hyp_margin > 0


def test_older_scans_of_the_path_contradict_a_place_that_fits_only_lately():
    """The key scans from before are chained back from a place along the scratch map's motion (its
    own frame, drifting: 4 cm and 1 deg per key scan here, matched away) and ray-cast: at the truth
    they agree with the map, at a wrong place they contradict it."""
    from services.slam.slam import compose

    loc = localizer()
    world = World(MAP, (8.0, 7.0, 0.3), seed=9)
    frame = (-2.0, 1.0, 0.7)                 # the scratch map's own frame
    poses = [(8.0 + 0.5 * k, 7.0 + 0.1 * (k % 2), 0.3 + 0.1 * k) for k in range(6)]
    for k, (x, y, t) in enumerate(poses):
        assert world.clearance_m(x, y) > 0.3
        world.set_pose(x, y, t)
        a, r, _q = world.scan()
        pts, _ = loc.slam._points(a, r)
        loc._path.append((a, r, pts, compose(frame, (x + 0.04 * k, y - 0.03 * k, t + math.radians(1.0) * k))))
    loc._scratch_pose = loc._path[-1][3]
    recent = [loc._path[-1]]                 # the current scan: the caller ray-casts it itself
    g, n, tot, _th = loc._path_evidence(poses[-1], recent)
    assert tot > 0 and n / tot > 0.5 and (n - g) / tot < 0.05, (g, n, tot)
    g2, n2, tot2, _th = loc._path_evidence((poses[-1][0] + 1.5, poses[-1][1] - 2.0, poses[-1][2] + 1.0), recent)
    assert tot2 > 0 and (n2 - g2) / tot2 > 0.2, (g2, n2, tot2)
    # none kept, or none asked for: no evidence
    assert loc._path_evidence(poses[-1], loc._path) == (0.0, 0.0, 0.0, 0.0)


def test_a_look_alike_judged_on_few_mapped_beams_does_not_beat_the_truth():
    """Hypotheses are compared with the best at its worst case (its beams into unknown space taken as
    disagreeing at ``unmapped_weight``) and the others at their best: a barely mapped look-alike, ahead
    on contradicted beams only for lack of mapped ones, neither beats nor drops the truth, whose every
    mapped beam a SLAM map's small errors can cost (the wrong fix on the SLAM-made map: the truth at
    1.73 scans' worth of contradicted beams over 49 scans, the look-alike at 0.5 with 81 % of its beams
    unmapped, accepted as 1.2 ahead); a look-alike contradicted on mapped space still loses."""
    from services.slam.localizer import Hypothesis

    loc = localizer()
    o = loc.options
    assert o.unmapped_weight > 0

    def hyp(disagreement, unmapped, scans=49):
        return Hypothesis(0.0, 0.0, 0.0, scans=scans, disagreement=disagreement, unmapped=unmapped)

    truth = hyp(1.73, 1.5)                  # 97 % of its beams mapped, a SLAM map's 3.5 % contradicted
    barely = hyp(0.5, 0.81 * 50)            # 19 % mapped: little to contradict
    # the rule it replaced (unknown space neutral for the best too) would accept the look-alike
    assert barely.disagreement + o.hyp_margin <= truth.disagreement
    assert truth.disagreement >= o.hyp_margin_ratio * barely.disagreement
    kept, k = loc._rank([barely, truth])
    assert kept[0] is truth and k is barely                # the truth ranks first, the look-alike kept
    assert loc._holds_back(barely, truth)                  # ... and holds it back: no fix yet
    assert loc._holds_back(truth, barely)                  # nor the other way round
    # a look-alike far behind even at its best, with the truth well mapped, is dropped: the truth may win
    wrong = hyp(1.73 + o.hyp_drop_margin + 1.0, 1.5)
    kept, k = loc._rank([wrong, hyp(0.3, 1.0)])
    assert len(kept) == 1 and kept[0] is not wrong and k is None
    kept, k = loc._rank([hyp(0.3, 1.0), hyp(2.0, 1.0)])    # well mapped both: 1.5 ahead, x4 - a fix
    assert not loc._holds_back(k, kept[0])
    # nor is the truth dropped for trailing a barely mapped place by more than hyp_drop_margin at its best
    barely, truth = hyp(0.05, 40.0), hyp(o.hyp_drop_margin + 0.3, 1.0)
    kept, k = loc._rank([barely, truth])
    assert len(kept) == 2 and any(h is truth for h in kept)
    # (the rule it replaced dropped it: 2.25 behind the best at its best)
    assert truth.disagreement - barely.disagreement > o.hyp_drop_margin


def test_a_rival_elsewhere_is_judged_against_the_fixs_worst_case():
    """A place found elsewhere rivals a tracked fix whose beams partly meet unknown space when, tracked
    since the search, it would not trail the fix's worst case by the margin."""
    from services.slam.localizer import Hypothesis

    loc = localizer()
    counted = 0.9 * 1000.0
    far = Hypothesis(0.0, 0.0, 0.0, score=0.85, good=0.95 * counted, counted=counted, total=1000.0)  # ~1.8 over 41
    mapped = Hypothesis(0.0, 0.0, 0.0, scans=40, disagreement=0.4, unmapped=0.0)
    partly = Hypothesis(0.0, 0.0, 0.0, scans=40, disagreement=0.4, unmapped=0.3 * 41)
    assert not loc._is_rival(far, 0.96, 0.01, mapped)
    assert loc._is_rival(far, 0.96, 0.01, partly)



def test_a_fix_whose_path_runs_through_unmapped_space_is_not_accepted():
    """A lone fix judged on few mapped beams (< ``path_min_counted`` of them over its scans) needs its older
    key scans of the path, chained back from it, mapped: a place the map knows can look like one it
    barely saw (the truth, never a candidate there), and the path that led to the look-alike then runs
    through unmapped space (a fix 74 % mapped was turned 90 deg). The same path on the whole map
    passes, and so does the fix on the half map when its own beams are mostly mapped."""
    from dataclasses import replace as dc_replace

    from services.slam.localizer import Hypothesis
    from services.slam.slam import compose

    unknown = MAP.unknown.copy()
    occupied = MAP.occupied.copy()
    cols = int((10.5 - MAP.origin_x) / MAP.resolution)
    unknown[:, cols:] = True                  # the map never saw x > 10.5 m
    occupied[:, cols:] = False
    half = dc_replace(MAP, unknown=unknown, occupied=occupied)
    world = World(MAP, (8.0, 7.0, 3.1), seed=9)
    frame = (-2.0, 1.0, 0.7)                  # the scratch map's own frame
    poses = [(14.0 - 1.0 * k, 7.0 + 0.05 * (k % 2), 3.1) for k in range(7)]     # driving west, to x = 8 m
    whys = {}
    for name, image in (("whole", MAP), ("half", half)):
        opts = SlamOptions(grow=False)
        slam = Slam(opts)
        slam.import_state(grid_state_from_map(image, opts))
        loc = Localizer(slam, "localizing", need_fix=True)
        assert loc.options.path_min_counted > 0.5
        for x, y, t in poses:
            assert world.clearance_m(x, y) > 0.3
            world.set_pose(x, y, t)
            a, r, _q = world.scan()
            pts, _ = slam._points(a, r)
            loc._path.append((a, r, pts, compose(frame, (x, y, t))))
        loc._scratch_pose = loc._path[-1][3]
        a, r, pts, _p = loc._path[-1]
        scans = [(a, r, pts, (0.0, 0.0, 0.0))]
        loc._hyp_window = loc._window(loc.matcher(), None)
        top = loc._hypothesis(pts, Hypothesis(*poses[-1]), scans, 360)
        top.scans = 10
        loc._hyps = [top]
        whys[name] = loc._elsewhere(top, pts, loc._cloud(scans), scans, loc.matcher())
        if name == "half":
            assert top.counted_share < loc.options.path_min_counted
            # with another hypothesis compared (the worst-case rule holds a look-alike back) it is not needed
            whys["half, not lone"] = loc._elsewhere(top, pts, loc._cloud(scans), scans, loc.matcher(), lone=False)
            mapped = dc_replace(top, counted=top.total, good=top.total)
            loc._hyps = [mapped]
            whys["half, mapped view"] = loc._elsewhere(mapped, pts, loc._cloud(scans), scans, loc.matcher())
    assert "older scans" in whys["half"] and "mapped space" in whys["half"], whys
    assert "older scans" not in whys["whole"], whys
    assert "older scans" not in whys["half, mapped view"], whys
    assert "older scans" not in whys["half, not lone"], whys
