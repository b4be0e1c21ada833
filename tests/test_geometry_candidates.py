"""Hard grasp scoring: agreement with the NumPy reference, conditions (a)(b)(c) on every returned
grasp checked with shapely, the balance condition, reasons for infeasible trusses, no NaN."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax_compiles import assert_no_recompile
from reference_grasp import reference_plan

from vinejax.features import TrussFeatures
from vinejax.geometry import GripperParams, pack_features, plan_batch, plan_grasp
from vinejax.geometry.candidates import REASONS, plan_batch_jit
from vinejax.geometry.gripper import effective_tomato_radius
from vinejax.geometry.toy import random_truss

shapely = pytest.importorskip("shapely")
from shapely.geometry import LineString, Point, Polygon  # noqa: E402

#: One padded shape for all property tests: one compile.
SIZES = {"N": 16, "J": 16, "S": 64}
C = 256
GRIPPERS = [GripperParams.default(), GripperParams.default().with_(opening_mm=20.0, finger_depth_mm=4.0),
            GripperParams(finger_width_mm=6.0, finger_thickness_mm=8.0, opening_mm=25.0, space_mm=7.0,
                          stem_margin_mm=0.5, tomato_margin_mm=1.0, finger_depth_mm=10.0,
                          stem_width_mm=3.0, position_error_mm=4.0, angle_step_deg=15.0,
                          max_penetration_mm=0.0)]          # strict rule (c): no fallback


def _pack(features, **kw):
    return pack_features(features, min_sizes=SIZES, n_candidates=C, **kw)


def test_agrees_with_numpy_reference_float64():
    feats = [random_truss(i) for i in range(12)]
    g = GRIPPERS[1]
    with jax.enable_x64(True):
        batch = _pack(feats, dtype=np.float64)
        res = plan_batch_jit(batch, g)
        for i in range(batch.size):
            ref = reference_plan(batch.truss(i), g)
            for k in ("cand_valid", "caged", "spaced", "clear", "feasible"):
                np.testing.assert_array_equal(np.asarray(getattr(res, k)[i]), ref[k], err_msg=k)
            v = ref["cand_valid"]
            for k in ("cand_xy", "cand_s", "cand_angle", "cand_distance"):
                np.testing.assert_allclose(np.asarray(getattr(res, k)[i])[v], ref[k][v], atol=1e-5, err_msg=k)
            assert bool(res.found[i]) == ref["found"]
            assert int(res.needed[i]) == ref["needed"]
            assert REASONS[int(res.reason[i])] == ref["reason"]
            if ref["found"]:
                assert int(res.index[i]) == ref["index"]
                np.testing.assert_allclose(np.asarray(res.xy[i]), ref["xy"], atol=1e-5)
                assert abs(float(res.angle[i]) - ref["angle"]) < 1e-5
    assert any(REASONS[int(r)] == "" for r in np.asarray(res.reason))  # some grasps were found


def test_float32_matches_float64_winner():
    feats = [random_truss(100 + i) for i in range(30)]
    g = GRIPPERS[1]
    res32 = plan_batch(_pack(feats), g)
    with jax.enable_x64(True):
        res64 = plan_batch_jit(_pack(feats, dtype=np.float64), g)
        found64, xy64 = np.asarray(res64.found), np.asarray(res64.xy)
    found32 = np.asarray(res32.found)
    assert (found32 == found64).mean() >= 0.95
    both = found32 & found64
    assert both.sum() >= 10
    # float32 on ~1000 px coordinates: a winner may flip to a neighbour 1 mm away at a tie.
    err = np.linalg.norm(np.asarray(res32.xy)[both] - xy64[both], axis=1)
    assert np.median(err) < 1e-2 and err.max() < 2.5 * 2.2


def _shapely_check(f: TrussFeatures, batch, i, res, g: GripperParams):
    """Independent check of (a), (b), (c) and the balance condition for truss i."""
    t = batch.truss(i)
    ppm = t["px_per_mm"]
    xy, angle = np.asarray(res.xy[i], float), float(res.angle[i])
    line = LineString(t["peduncle"])
    assert line.distance(Point(xy)) < 1e-2                        # on the (resampled) peduncle
    s = line.project(Point(xy))
    sj = np.array([line.project(Point(p)) for p in _junction_points(t)])
    tol = 0.05 * ppm
    assert np.any(sj < s) and np.any(sj > s)                        # (a) caging
    assert np.min(np.abs(sj - s)) >= g.space_mm * ppm - tol         # (b) space
    # The closing direction is the stem normal (chord over the finger width) turned by the
    # reported approach-angle offset, at most two angle steps.
    ahead = np.asarray(line.interpolate(min(s + 0.5 * g.finger_width_mm * ppm, line.length)).coords[0])
    behind = np.asarray(line.interpolate(max(s - 0.5 * g.finger_width_mm * ppm, 0)).coords[0])
    chord = (ahead - behind) / np.linalg.norm(ahead - behind)
    offset, opening = float(res.offset[i]), float(res.opening[i])
    assert abs(offset) <= math.radians(2 * g.angle_step_deg) + 1e-5
    n_stem = np.array([-chord[1], chord[0]])
    n = np.array([math.cos(angle), math.sin(angle)])
    assert abs(abs(float(n_stem @ n)) - math.cos(offset)) < 2e-2
    assert g.min_opening_mm - 1e-4 <= opening <= g.opening_mm + 1e-4
    tan = np.array([-n[1], n[0]])
    hw, a = 0.5 * g.finger_width_mm * ppm, 0.5 * opening * ppm
    b = a + g.finger_thickness_mm * ppm
    fingers = [Polygon([xy + u * tan + sg * v * n for u, v in ((-hw, a), (hw, a), (hw, b), (-hw, b))])
               for sg in (1, -1)]
    worst = 0.0                                                     # deepest intrusion, px
    for c, r in zip(t["centers"], t["radii"]):                      # (c) tomatoes
        reach = effective_tomato_radius(r, g.finger_depth_mm * ppm) + g.tomato_margin_mm * ppm
        for fp in fingers:
            worst = max(worst, reach - fp.distance(Point(c)))
    swept = Polygon([xy + u * tan + v * n for u, v in ((-hw, -b), (hw, -b), (hw, b), (-hw, b))])
    for seg in t["segments"]:                  # (c) stem parts: not where the fingers sweep
        geom = LineString(seg) if np.any(seg[0] != seg[1]) else Point(seg[0])
        worst = max(worst, g.stem_margin_mm * ppm - swept.distance(geom))
    ref = reference_plan(t, g)
    com = ref["com"]
    d = np.linalg.norm(xy - com)
    if bool(res.winner_clear[i]):
        assert worst <= 1e-2                                        # (c) holds
        assert float(res.penetration[i]) == 0.0
        # Balance: no clear feasible candidate (independent reference) is closer to the CoM.
        assert np.all(ref["cand_distance"][ref["feasible"]] >= d - 1e-2)
    else:
        # A fallback only when the reference finds no clear candidate at all; it is obstructed
        # (sampled penetration <= the true one) and no usable candidate is less obstructed.
        assert not ref["feasible"].any()
        pen = float(res.penetration[i])
        assert worst > -1e-2 and pen <= worst / ppm + 1e-2
        usable = ref["caged"] & ref["spaced"]
        assert np.all(ref["cand_penetration"][usable] >= pen - 1e-3)
        assert pen <= g.max_penetration_mm


def _junction_points(t):
    from vinejax.geometry.batch import point_at
    return point_at(t["peduncle"], t["peduncle_step"], t["junction_s"])


@settings(max_examples=12, deadline=None)
@given(st.lists(st.integers(0, 10 ** 6), min_size=4, max_size=4), st.sampled_from(range(len(GRIPPERS))))
def test_every_returned_grasp_satisfies_the_conditions(seeds, gi):
    g = GRIPPERS[gi]
    feats = [random_truss(s) for s in seeds]
    batch = _pack(feats)
    res = plan_batch(batch, g)
    for arr in (res.xy, res.angle, res.cand_xy, res.cand_angle, res.com):
        assert np.all(np.isfinite(np.asarray(arr)))
    for i, f in enumerate(feats):
        if bool(res.found[i]):
            _shapely_check(f, batch, i, res, g)
        else:
            assert REASONS[int(res.reason[i])] in ("no_space", "no_clear_candidate")
            assert not np.any(np.asarray(res.feasible[i]))
            if g.max_penetration_mm > 0:     # the fallback takes any usable candidate
                assert REASONS[int(res.reason[i])] == "no_space"


def _straight(theta=0.3, gaps_mm=(30.0, 30.0), ppm=2.0, tomato_offsets=None, branches=()):
    """A straight stem at angle theta with junctions gaps_mm apart and far-away tomatoes."""
    t = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-t[1], t[0]])
    o = np.array([600.0, 360.0])
    sj = 20.0 + np.concatenate([[0.0], np.cumsum(gaps_mm)])
    length = sj[-1] + 20.0
    ped = o + np.linspace(0, length, 50)[:, None] * ppm * t
    offsets = tomato_offsets if tomato_offsets is not None else [(sj[0] + 0.5 * gaps_mm[0], 120.0)]
    centers = np.array([o + (s * t + d * n) * ppm for s, d in offsets])
    return TrussFeatures(px_per_mm=ppm, centers=centers, radii=np.full(len(centers), 25.0 * ppm),
                         peduncle=ped, junctions=o + sj[:, None] * ppm * t,
                         branches=[np.asarray(b) for b in branches])


def test_straight_stem_grasp_is_the_projection_of_the_com_and_closes_across():
    for theta in (0.0, 0.3, 1.2, -2.0, math.pi / 2):
        f = _straight(theta)
        g = plan_grasp(f)
        assert g.found
        com = f.com
        t = np.array([math.cos(theta), math.sin(theta)])
        foot = f.peduncle[0] + ((com - f.peduncle[0]) @ t) * t   # projection of the CoM on the stem
        assert np.linalg.norm(g.xy - foot) <= 0.5 * f.px_per_mm + 1e-3   # candidates 1 mm apart
        expected = math.atan2(t[0], -t[1])                       # stem + 90 degrees
        diff = (g.angle - expected + math.pi / 2) % math.pi - math.pi / 2
        assert abs(diff) < 1e-4 and -math.pi / 2 < g.angle <= math.pi / 2


def test_reasons_for_infeasible_trusses():
    gp = GripperParams.default()
    assert plan_grasp(TrussFeatures(px_per_mm=2.0)).reason == "no_tomatoes"
    f = _straight()
    assert plan_grasp(TrussFeatures(2.0, f.centers, f.radii)).reason == "no_peduncle"
    one = TrussFeatures(2.0, f.centers, f.radii, f.peduncle, f.junctions[:1])
    assert plan_grasp(one).reason == "no_junction_pair"
    tight = _straight(gaps_mm=(2 * gp.space_mm - 1.0,))
    g = plan_grasp(tight)
    assert not g.found and g.reason == "no_space" and g.xy.tolist() == [0.0, 0.0]
    # A tomato centred beside the only gap blocks every candidate (paper's rule would grasp):
    # the strict rule finds nothing, the default returns the least-obstructed grasp, flagged.
    blocked = _straight(gaps_mm=(30.0,), tomato_offsets=[(35.0, 25.0), (35.0, -25.0)])
    g = plan_grasp(blocked, gp.with_(max_penetration_mm=0.0))
    assert g.reason == "no_clear_candidate" and "fallback" in g.extra
    g = plan_grasp(blocked)
    assert g.found and g.extra["clear"] is False and g.reason == ""
    # the fingers sit in the 25 mm tomatoes' effective discs (centres 25 mm off the stem)
    reach = effective_tomato_radius(25.0, gp.finger_depth_mm)
    assert 0 < g.extra["penetration_mm"] <= reach + 1e-3
    assert plan_grasp(blocked, gp.with_(max_penetration_mm=0.5 * g.extra["penetration_mm"])).reason \
        == "no_clear_candidate"
    assert plan_grasp(TrussFeatures(2.0, f.centers, f.radii, f.peduncle, f.junctions)).found


def test_pedicel_across_the_finger_blocks_that_spot():
    f = _straight(theta=0.0, gaps_mm=(60.0,))
    free = plan_grasp(f)
    assert free.found
    # A pedicel crossing the finger footprints at the chosen spot moves the grasp away from it.
    x = free.xy[0]
    pedicel = np.array([[x, free.xy[1] - 60.0], [x, free.xy[1] + 60.0]])
    f2 = _straight(theta=0.0, gaps_mm=(60.0,), branches=[pedicel])
    moved = plan_grasp(f2)
    assert moved.found
    hw = 0.5 * GripperParams.default().finger_width_mm * f.px_per_mm
    assert abs(moved.xy[0] - x) > hw


def test_candidates_cover_every_space_window_1mm_apart_and_batch_independent():
    feats = [random_truss(i) for i in range(6)]
    batch = pack_features(feats)
    res = plan_batch(batch)
    g = GripperParams.default()
    for i, f in enumerate(feats):
        ppm = f.px_per_mm
        v = np.asarray(res.cand_valid[i])
        s = np.asarray(res.cand_s[i])[v] / ppm
        xy = np.asarray(res.cand_xy[i])[v]
        js = batch.truss(i)["junction_s"] / ppm
        # every point at least L from every junction, between the first and the last junction,
        # has a candidate within half a spacing (independent dense sampling, mm)
        dense = np.arange(js.min(), js.max(), 0.05)
        dense = dense[np.min(np.abs(dense[:, None] - js[None]), axis=1) >= g.space_mm]
        assert len(dense) and np.all(np.min(np.abs(dense[:, None] - s[None]), axis=1) <= 0.5 + 1e-3)
        # and every candidate is such a point; neighbours in one window are 1 mm apart
        assert np.all(np.min(np.abs(s[:, None] - js[None]), axis=1) >= g.space_mm)
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1) / ppm
        same_window = np.diff(s) < 1.0 + 1e-3
        assert np.all(step[same_window] <= 1.0 + 1e-3)
        alone = plan_grasp(f)
        assert alone.found == bool(res.found[i])
        if alone.found:
            np.testing.assert_allclose(alone.xy, np.asarray(res.xy[i]), atol=1e-3)


def test_no_recompile_when_tomato_count_changes():
    g = GripperParams.default()
    plan_batch_jit(_pack([random_truss(0, n_tomatoes=3)] * 2), g).found.block_until_ready()
    with assert_no_recompile("a new tomato count or gripper"):
        for n in (4, 7, 10):
            plan_batch_jit(_pack([random_truss(n, n_tomatoes=n)] * 2), g).found.block_until_ready()
        # a different gripper is data, not a new shape
        plan_batch_jit(_pack([random_truss(1)] * 2), GRIPPERS[2]).found.block_until_ready()


def test_large_padding_uses_the_scanned_loops_with_identical_results():
    feats = [random_truss(200 + i) for i in range(6)]
    small = plan_batch(pack_features(feats, n_candidates=C))                      # unrolled loops
    large = plan_batch(pack_features(feats, n_candidates=C, min_sizes={"N": 80, "J": 80, "S": 130}))
    for k in ("found", "reason", "index", "feasible", "clear", "caged", "spaced"):
        np.testing.assert_array_equal(np.asarray(getattr(small, k)), np.asarray(getattr(large, k)), err_msg=k)
    np.testing.assert_allclose(np.asarray(small.xy), np.asarray(large.xy), atol=1e-4)
