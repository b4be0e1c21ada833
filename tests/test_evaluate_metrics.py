"""Metrics on hand-made cases with known TP / FP / FN and errors; optimal (not greedy) matching."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vinejax.errors import InputError
from vinejax.evaluate.metrics import evaluate_image, match_points, summarize
from vinejax.features import Grasp2D, TrussFeatures


def test_counts_simple():
    m = match_points(np.array([[0.0, 0.0], [100.0, 0.0], [50.0, 50.0]]),
                     np.array([[3.0, 4.0], [100.0, 2.0]]), 10.0)
    assert (m.tp, m.fp, m.fn) == (2, 1, 0)
    order = np.argsort(m.pred_index)
    assert np.allclose(m.distance[order], [5.0, 2.0])
    assert list(m.truth_index[order]) == [0, 1]


def test_empty_inputs():
    m = match_points(np.zeros((0, 2)), np.array([[1.0, 1.0]]), 5.0)
    assert (m.tp, m.fp, m.fn) == (0, 0, 1)
    m = match_points(np.array([[1.0, 1.0]]), np.zeros((0, 2)), 5.0)
    assert (m.tp, m.fp, m.fn) == (0, 1, 0)


@pytest.mark.parametrize("pred, truth, thr, message", [
    (np.zeros((3, 3)), np.zeros((2, 2)), 5.0, "shape"),
    (np.array([[np.nan, 0.0]]), np.zeros((2, 2)), 5.0, "NaN"),
    (np.zeros((1, 2)), np.zeros((2, 2)), -1.0, "positive"),
    (np.zeros((1, 2)), np.zeros((2, 2)), float("nan"), "positive"),
])
def test_bad_inputs_are_input_errors(pred, truth, thr, message):
    with pytest.raises(InputError, match=message):
        match_points(pred, truth, thr)


def test_threshold_is_inclusive_and_strict_beyond():
    t = np.array([[0.0, 0.0]])
    assert match_points(np.array([[6.0, 8.0]]), t, 10.0).tp == 1
    assert match_points(np.array([[6.0, 8.01]]), t, 10.0).tp == 0


def test_optimal_not_greedy_cardinality():
    # Greedy nearest-first pairs P1-T1 (3) and leaves P2-T2 at 13 > 6: one TP. Optimal: two TPs.
    pred = np.array([[0.0, 0.0], [8.0, 0.0]])
    truth = np.array([[3.0, 0.0], [-5.0, 0.0]])
    m = match_points(pred, truth, 6.0)
    assert (m.tp, m.fp, m.fn) == (2, 0, 0)
    pairs = dict(zip(m.pred_index.tolist(), m.truth_index.tolist()))
    assert pairs == {0: 1, 1: 0} and np.allclose(m.distance, 5.0)


def test_optimal_smallest_total_distance():
    m = match_points(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[9.0, 0.0], [1.0, 0.0]]), 10.0)
    pairs = dict(zip(m.pred_index.tolist(), m.truth_index.tolist()))
    assert pairs == {0: 1, 1: 0} and np.allclose(m.distance, 1.0)


def _brute_force(pred, truth, thr):
    """Best (most pairs, then smallest sum) one-to-one matching by enumeration."""
    d = np.linalg.norm(pred[:, None] - truth[None], axis=-1)
    best = (0, 0.0)
    for k in range(min(len(pred), len(truth)), 0, -1):
        for rows in itertools.combinations(range(len(pred)), k):
            for cols in itertools.permutations(range(len(truth)), k):
                ds = d[list(rows), list(cols)]
                if np.all(ds <= thr):
                    s = float(ds.sum())
                    if best[0] < k or s < best[1]:
                        best = (k, s)
        if best[0]:
            return best
    return best


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 5), st.integers(0, 5), st.integers(0, 10_000))
def test_matches_brute_force(n_pred, n_truth, seed):
    rng = np.random.default_rng(seed)
    pred = rng.uniform(0, 30, (n_pred, 2))
    truth = rng.uniform(0, 30, (n_truth, 2))
    m = match_points(pred, truth, 12.0)
    k, s = _brute_force(pred, truth, 12.0)
    assert m.tp == k and m.distance.sum() == pytest.approx(s, abs=1e-9)
    assert len(set(m.pred_index.tolist())) == m.tp == len(set(m.truth_index.tolist()))


def _truth() -> TrussFeatures:
    # px_per_mm = 2: 10 px = 5 mm.
    return TrussFeatures(
        px_per_mm=2.0,
        centers=np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0]]),
        radii=np.array([50.0, 60.0, 40.0]),
        junctions=np.array([[150.0, 50.0], [250.0, 50.0]]))


def test_image_metrics_hand_made():
    truth = _truth()
    pred = TrussFeatures(
        px_per_mm=1.0,                                  # ignored: mm use the label's scale
        centers=np.array([[106.0, 108.0],               # 10 px = 5 mm off tomato 0
                          [200.0, 90.0],                # 10 px = 5 mm off tomato 1
                          [600.0, 600.0]]),             # false tomato; tomato 2 missed
        radii=np.array([54.0, 56.0, 30.0]),             # |dr| = 4 px = 2 mm each
        junctions=np.array([[150.0, 56.0], [250.0, 100.0], [400.0, 50.0]]),  # 3 mm; 25 mm; far
        grasp=Grasp2D(True, np.array([175.0, 50.0]), 0.3))
    e = evaluate_image(pred, truth, "a")
    assert (e.tomatoes.tp, e.tomatoes.fp, e.tomatoes.fn) == (2, 1, 1)
    assert np.allclose(np.sort(e.center_error_mm), [5.0, 5.0])
    assert np.allclose(e.radius_error_mm, [2.0, 2.0])
    assert (e.junctions.tp, e.junctions.fp, e.junctions.fn) == (1, 2, 1)
    assert np.allclose(e.junction_error_mm, [3.0])
    w_p, w_t = pred.radii**3, truth.radii**3
    com_p = (w_p[:, None] * pred.centers).sum(0) / w_p.sum()
    com_t = (w_t[:, None] * truth.centers).sum(0) / w_t.sum()
    assert e.com_error_mm == pytest.approx(np.linalg.norm(com_p - com_t) / 2.0)
    assert e.grasp_found and e.status == "ok"


def test_summary_rates_and_missing():
    truth = _truth()
    perfect = TrussFeatures(px_per_mm=2.0, centers=truth.centers.copy(), radii=truth.radii.copy(),
                            junctions=truth.junctions.copy(), grasp=Grasp2D(True, np.zeros(2), 0.0))
    one_fp = TrussFeatures(px_per_mm=2.0, centers=np.vstack([truth.centers, [[700.0, 700.0]]]),
                           radii=np.append(truth.radii, 40.0), junctions=truth.junctions[:1])
    s = summarize([("a", perfect, truth), ("b", one_fp, truth), ("c", None, truth)])
    assert s.counts("tomatoes") == (6, 1, 3)
    assert s.tpr("tomatoes") == pytest.approx(6 / 9) and s.fdr("tomatoes") == pytest.approx(1 / 7)
    assert s.counts("junctions") == (3, 0, 3)
    assert s.tpr("junctions") == pytest.approx(0.5) and s.fdr("junctions") == 0.0
    assert s.missing == ["c"] and s.grasp_found_share == pytest.approx(1 / 3)
    errs = s.errors()
    assert len(errs["center"]) == 6 and np.allclose(errs["center"], 0.0)
    assert len(errs["com"]) == 2 and errs["com"][0] == 0.0 and errs["com"][1] > 0
    assert len(errs["junction"]) == 3


def test_no_predictions_gives_nan_fdr_not_crash():
    s = summarize([("a", TrussFeatures(px_per_mm=2.0), _truth())])
    assert s.counts("tomatoes") == (0, 0, 3) and np.isnan(s.fdr("tomatoes")) and s.tpr("tomatoes") == 0.0
    assert len(s.errors()["com"]) == 0


def test_real_label_against_itself_and_shifted(real_dir):
    from vinejax.labelme import read_labelme

    truth = read_labelme(real_dir / "003.json")
    e = evaluate_image(truth, truth)
    assert (e.tomatoes.tp, e.tomatoes.fp, e.junctions.tp, e.junctions.fp) == (5, 0, 4, 0)
    shifted = read_labelme(real_dir / "003.json")
    shifted.centers = shifted.centers + np.array([3.0, 4.0]) * truth.px_per_mm   # 5 mm
    shifted.junctions = shifted.junctions + np.array([0.0, 30.0]) * truth.px_per_mm  # 30 mm: far from all
    e = evaluate_image(shifted, truth)
    assert e.tomatoes.tp == 5 and np.allclose(e.center_error_mm, 5.0) and e.com_error_mm == pytest.approx(5.0)
    assert (e.junctions.tp, e.junctions.fp, e.junctions.fn) == (0, 4, 4)
