"""Winners-only planning (vinejax.geometry.winners): the same winners as the full scorer, which is
itself checked against the NumPy reference, on every truss and for any ``n_nearest``; the rescoring
path; reasons; no recompiles."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from jax_compiles import assert_no_recompile
from reference_grasp import reference_plan

from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.geometry import GripperParams, pack_features, plan_batch
from vinejax.geometry.batch import unpack_features
from vinejax.geometry.candidates import plan_batch_jit
from vinejax.geometry.toy import random_truss
from vinejax.geometry.winners import WINNER_FIELDS, nearest_first, plan_winners, score_winners_jit

GRIPPERS = [GripperParams.default(),
            GripperParams.default().with_(opening_mm=20.0, finger_depth_mm=4.0),
            GripperParams.default().with_(max_penetration_mm=0.0)]   # strict rule (c)


def _assert_same_winners(full, fast, rows=None):
    rows = np.arange(np.asarray(full.found).shape[0]) if rows is None else rows
    for f in WINNER_FIELDS:
        a, b = np.asarray(getattr(full, f))[rows], np.asarray(getattr(fast, f))[rows]
        if a.dtype.kind == "f":
            # float32 px at image coordinates ~1000: a few ulps (6e-5 px each) of rounding apart
            np.testing.assert_allclose(b, a, rtol=1e-6, atol=3e-4, err_msg=f)
        else:
            np.testing.assert_array_equal(b, a, err_msg=f)


@pytest.fixture(scope="module")
def trusses():
    return pack_features([random_truss(i) for i in range(300)])


@pytest.mark.parametrize("gi", range(len(GRIPPERS)))
@pytest.mark.parametrize("schedule", [(1,), (1, 2), (8, 32), (16,)])
def test_same_winners_as_the_full_scorer(trusses, gi, schedule):
    g = GRIPPERS[gi]
    full = plan_batch(trusses, g)
    fast = plan_winners(trusses, g, schedule=schedule)
    _assert_same_winners(full, fast)
    assert np.asarray(full.found).mean() > 0.8
    if schedule == (1,):   # the full scorer ran, and was needed
        assert 0 < (~fast.resolved).sum() < 0.2 * trusses.size
    if schedule == (1, 2):  # the second pass settled some of what the first left
        first = score_winners_jit(trusses, g, n_nearest=1)
        assert fast.resolved.sum() > np.asarray(first.resolved).sum()
    assert all(isinstance(getattr(fast, f), np.ndarray) for f in WINNER_FIELDS)


def test_resolved_trusses_need_no_rescoring_with_penetration(trusses):
    # With the graded penetration, trusses whose every candidate was scored settle their
    # least-obstructed fallback without the full scorer; what is resolved is already exact.
    gv = GRIPPERS[0]
    full = plan_batch_jit(trusses, gv)
    for wp in (False, True):
        fast = score_winners_jit(trusses, gv, n_nearest=4, with_penetration=wp)
        rows = np.flatnonzero(np.asarray(fast.resolved))
        _assert_same_winners(full, fast, rows)
    plain = score_winners_jit(trusses, gv, n_nearest=4, with_penetration=False)
    graded = score_winners_jit(trusses, gv, n_nearest=4, with_penetration=True)
    assert np.asarray(graded.resolved).sum() > np.asarray(plain.resolved).sum()
    fallback = ~np.asarray(full.winner_clear) & np.asarray(full.found)
    assert fallback.any() and np.all(~np.asarray(plain.resolved)[fallback])


def test_agrees_with_the_numpy_reference():
    feats = [random_truss(500 + i) for i in range(8)]
    g = GRIPPERS[1]
    with jax.enable_x64(True):
        batch = pack_features(feats, dtype=np.float64)
        fast = plan_winners(batch, g)
        for i in range(batch.size):
            ref = reference_plan(batch.truss(i), g)
            assert bool(fast.found[i]) == ref["found"]
            if ref["found"]:
                assert int(fast.index[i]) == ref["index"]
                np.testing.assert_allclose(fast.xy[i], ref["xy"], atol=1e-5)
                assert abs(float(fast.angle[i]) - ref["angle"]) < 1e-5
                assert abs(float(fast.opening[i]) - ref["opening"]) < 1e-5
    assert fast.found.sum() >= 4


def _straight(gaps_mm, tomato_offsets, ppm=2.0):
    o, t = np.array([600.0, 360.0]), np.array([1.0, 0.0])
    n = np.array([0.0, 1.0])
    sj = 20.0 + np.concatenate([[0.0], np.cumsum(gaps_mm)])
    ped = o + np.linspace(0, sj[-1] + 20.0, 50)[:, None] * ppm * t
    centers = np.array([o + (s * t + d * n) * ppm for s, d in tomato_offsets])
    return TrussFeatures(ppm, centers, np.full(len(centers), 25.0 * ppm), ped, o + sj[:, None] * ppm * t)


def test_reasons_and_fallback_match():
    ok = _straight((30.0, 30.0), [(35.0, 120.0)])
    blocked = _straight((30.0,), [(35.0, 25.0), (35.0, -25.0)])   # no clear spot: fallback
    tight = _straight((2 * GRIPPERS[0].space_mm - 1.0,), [(25.0, 120.0)])   # no_space
    one = TrussFeatures(2.0, ok.centers, ok.radii, ok.peduncle, ok.junctions[:1])
    bare = TrussFeatures(2.0, ok.centers, ok.radii)
    batch = pack_features([ok, blocked, tight, one, bare])
    for g in GRIPPERS:
        full, fast = plan_batch(batch, g), plan_winners(batch, g)
        _assert_same_winners(full, fast)
    fast = plan_winners(batch)
    assert fast.found.tolist() == [True, True, False, False, False]
    assert fast.winner_clear.tolist() == [True, False, False, False, False]
    assert fast.reason.tolist() == [0, 0, 4, 3, 2]
    assert fast.penetration[1] > 0 and np.isfinite(fast.distance[:2]).all()
    assert np.isinf(fast.distance[2:]).all() and not np.isnan(fast.xy).any()


def test_nearest_first_orders_by_key_then_index():
    key = np.array([[3.0, 1.0, np.inf, 1.0, 0.5], [np.inf] * 5], np.float32)
    order = np.asarray(nearest_first(key, 4))
    assert order[0].tolist() == [4, 1, 3, 0]
    assert np.all(np.isinf(key[1, order[1]]))


def test_no_recompile_when_tomato_count_changes():
    g = GripperParams.default()
    sizes = {"N": 16, "J": 16, "S": 32}
    pack = lambda fs: pack_features(fs, min_sizes=sizes, n_candidates=128)  # noqa: E731
    score_winners_jit(pack([random_truss(0, n_tomatoes=3)] * 4), g).found.block_until_ready()
    with assert_no_recompile("a new tomato count or gripper"):
        for n in (4, 7, 10):
            score_winners_jit(pack([random_truss(n, n_tomatoes=n)] * 4), g).found.block_until_ready()
        score_winners_jit(pack([random_truss(1)] * 4), GRIPPERS[1]).found.block_until_ready()


def test_large_batches_run_in_chunks_with_the_same_winners(trusses, monkeypatch):
    import vinejax.geometry.winners as winners

    full = plan_batch(trusses)
    monkeypatch.setattr(winners, "CHUNK", 64)           # 300 trusses: 5 chunks of 64 (last padded)
    monkeypatch.setattr(winners, "CHUNK_QUANTUM", 16)
    monkeypatch.setattr(winners, "RESCORE_BUCKETS", (1, 8, 64))
    fast = winners.plan_winners(trusses, schedule=(1, 2))   # many re-scored, in chunks too
    assert fast.found.shape == (trusses.size,)
    _assert_same_winners(full, fast)


def test_bad_schedule_is_a_typed_error(trusses):
    for bad in ((), (0,), (8, -1)):
        with pytest.raises(InputError, match="schedule"):
            plan_winners(trusses, schedule=bad)


def test_rendered_synthetic_trusses_need_the_later_passes_and_get_the_same_winners(rendered):
    batch = rendered
    full = plan_batch(batch)
    first = jax.device_get(score_winners_jit(batch, GripperParams.default(), n_nearest=4))
    fast = plan_winners(batch)
    _assert_same_winners(full, fast)
    assert first.resolved.mean() < 0.95 and fast.resolved.mean() > first.resolved.mean()
    with jax.enable_x64(True):   # and the NumPy reference's winners, truss by truss (float64)
        feats = unpack_features(batch)[:8]
        b64 = pack_features(feats, dtype=np.float64)
        fast64 = plan_winners(b64)
        for i in range(b64.size):
            ref = reference_plan(b64.truss(i), GripperParams.default())
            assert bool(fast64.found[i]) == ref["found"]
            if ref["found"]:
                assert int(fast64.index[i]) == ref["index"] and abs(float(fast64.opening[i]) - ref["opening"]) < 1e-5


@pytest.fixture(scope="module")
def rendered():
    from vinejax.synth import generate_truss

    return pack_features([generate_truss(s).truth for s in range(24)])


def test_culled_obstacles_give_the_same_clearance(rendered):
    # Clearance against only the obstacles near the points equals clearance against all of
    # them, at the nearest candidates and at points spread along the stem.
    from vinejax.geometry.candidates import clearance, stem_tangent
    from vinejax.geometry.winners import near_obstacles

    g = GripperParams.default()
    full = plan_batch(rendered, g)
    s = np.asarray(full.cand_s)[:, ::9][:, :6]                                   # (B, 6) px
    xy = np.asarray(full.cand_xy)[:, ::9][:, :6]
    tan = stem_tangent(rendered, g, s)
    near, overflow = near_obstacles(rendered, g, xy, 8, 24)
    assert np.asarray(near.segment_mask).shape[1] == 24 and not np.asarray(overflow).all()
    for wp in (False, True):
        a, b = clearance(rendered, g, xy, *tan, with_penetration=wp), clearance(near, g, xy, *tan, with_penetration=wp)
        ok = ~np.asarray(overflow)
        for k in ("clear", "variant", "penetration", "angle"):
            np.testing.assert_array_equal(np.asarray(b[k])[ok], np.asarray(a[k])[ok], err_msg=k)
    assert np.asarray(a["clear"]).any() and not np.asarray(a["clear"]).all()


def test_overflowing_culls_are_rescored_with_the_same_winners(rendered, monkeypatch):
    import vinejax.geometry.winners as winners

    full = plan_batch(rendered)
    monkeypatch.setattr(winners, "NEAR_TOMATOES", 1)       # nearly every truss overflows
    jax.clear_caches()
    try:
        first = jax.device_get(winners.score_winners_jit(rendered, GripperParams.default(), n_nearest=4))
        overflowed = ~first.resolved & (first.ruled_out == 0)
        assert overflowed.mean() > 0.5
        fast = winners.plan_winners(rendered, schedule=(2, 6, 32))
    finally:
        monkeypatch.undo()
        jax.clear_caches()
    _assert_same_winners(full, fast)
    assert fast.resolved.mean() > 0.8


def test_a_schedule_must_increase(trusses):
    with pytest.raises(InputError, match="increasing"):
        plan_winners(trusses, schedule=(8, 4))


def test_host_packed_batch_plans_as_the_device_batch():
    """``pack_features(to_device=False)`` (the control loop's one-truss pack): the same arrays as
    NumPy, and the same winners, bit for bit, as the device-placed batch."""
    feats = [random_truss(300 + i) for i in range(12)]
    dev, host = pack_features(feats), pack_features(feats, to_device=False)
    assert all(isinstance(a, np.ndarray) for a in jax.tree.leaves(host))
    assert host.shapes == dev.shapes
    for a, b in zip(jax.tree.leaves(dev), jax.tree.leaves(host)):
        assert np.asarray(a).dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), b)
    w_dev, w_host = plan_winners(dev, rescore_full_size=True), plan_winners(host, rescore_full_size=True)
    assert w_dev.found.any()
    for f in (*WINNER_FIELDS, "resolved", "ruled_out"):
        np.testing.assert_array_equal(getattr(w_dev, f), getattr(w_host, f))


def test_first_k_matches_the_true_slots_in_order():
    # _first_k (a cumulative count and one scatter) against np.flatnonzero row by row.
    from vinejax.geometry.winners import _first_k

    rng = np.random.default_rng(5)
    relevant = rng.random((64, 40)) < rng.random((64, 1))          # rows from none to all True
    relevant[0], relevant[1] = False, True
    for k in (1, 7, 40):
        idx, real, over = (np.asarray(a) for a in _first_k(relevant, k))
        for r in range(relevant.shape[0]):
            want = np.flatnonzero(relevant[r])[:k]
            np.testing.assert_array_equal(idx[r][real[r]], want)
            assert real[r].sum() == want.size and not real[r][want.size:].any()
            assert over[r] == (relevant[r].sum() > k)


def test_first_pass_slots_and_needed_counts(rendered):
    from vinejax.geometry.candidates import candidate_positions, candidates_needed
    from vinejax.geometry.winners import WIDE_FRACTION, first_pass_slots

    g = GripperParams.default()
    need = np.asarray(candidates_needed(rendered, g))
    np.testing.assert_array_equal(need, np.asarray(candidate_positions(rendered, g)[3]))
    c = first_pass_slots(need, rendered.n_candidates)
    assert c <= rendered.n_candidates and np.mean(need > c) <= WIDE_FRACTION
    assert first_pass_slots(np.array([3] * 20 + [200]), 256) == 16      # 1 in 21 wide
    assert first_pass_slots(np.array([3] * 20 + [40, 200]), 256) == 64  # 2 in 22 past 16
    assert first_pass_slots(np.array([3, 200]), 256) == 256       # half of them wide: all slots
    assert first_pass_slots(np.array([3]), 16) == 16


def test_trusses_needing_more_slots_than_the_first_pass_get_the_same_winners(rendered, monkeypatch):
    # Many trusses past the first pass's slots (each runs it again with all of its own).
    import vinejax.geometry.winners as winners

    full = plan_batch(rendered)
    monkeypatch.setattr(winners, "WIDE_FRACTION", 0.9)
    need = np.asarray(full.needed)
    first_c = winners.first_pass_slots(need, rendered.n_candidates)
    assert 0.3 < np.mean(need > first_c) <= 0.9
    _assert_same_winners(full, winners.plan_winners(rendered))


def test_variants_side_by_side_give_the_same_clearance(rendered, monkeypatch):
    # Scoring the gripper variants side by side (small planes) or one at a time (large ones):
    # the same numbers, bit for bit, in both layouts (few points: trusses on the minor axis).
    import vinejax.geometry.candidates as cand

    g = GripperParams.default()
    full = plan_batch(rendered, g)
    for step, n in ((9, 6), (3, 24)):
        s = np.asarray(full.cand_s)[:, ::step][:, :n]
        xy = np.asarray(full.cand_xy)[:, ::step][:, :n]
        tan = cand.stem_tangent(rendered, g, s)
        side = [cand.clearance(rendered, g, xy, *tan, with_penetration=wp) for wp in (False, True)]
        monkeypatch.setattr(cand, "STACK_ELEMENTS", 0)
        alone = [cand.clearance(rendered, g, xy, *tan, with_penetration=wp) for wp in (False, True)]
        monkeypatch.undo()
        for a, b in zip(side, alone):
            for k in ("clear", "variant", "penetration", "angle"):
                np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
        assert np.asarray(side[0]["clear"]).any() and not np.asarray(side[0]["clear"]).all()


def test_full_size_passes_of_a_batch_packed_for_too_few_candidates(trusses):
    # rescore_full_size counts the candidates in its first pass: a batch packed with fewer slots
    # than its windows hold runs again with all of them, and gets the full scorer's winners.
    small = pack_features([random_truss(i) for i in range(40)], n_candidates=8)
    full = plan_batch(small)
    assert int(np.asarray(full.needed).max()) > 8
    fast = plan_winners(small, schedule=(32,), rescore_full_size=True)
    _assert_same_winners(full, fast)
    assert fast.found.any()
