"""Bad input: a clear InputError or found=False with a reason, never a NaN; packing round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vinejax import polyline
from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.geometry import GripperParams, pack_features, pack_json, plan_grasp, unpack_features
from vinejax.geometry.batch import BRANCH_SEGMENT_MM, MAX_SEGMENTS_PER_BRANCH, branch_to_segments, bucket
from vinejax.geometry.toy import random_truss


def _good():
    return random_truss(3)


@pytest.mark.parametrize("field,value,match", [
    ("centers", lambda f: np.where(np.arange(f.centers.size).reshape(f.centers.shape) == 0, np.nan, f.centers), "NaN"),
    ("radii", lambda f: -f.radii, "positive"),
    ("radii", lambda f: np.zeros_like(f.radii), "positive"),
    ("peduncle", lambda f: np.vstack([f.peduncle, [[np.inf, 0.0]]]), "NaN or infinity"),
    ("junctions", lambda f: f.junctions * np.nan, "NaN"),
    ("radii", lambda f: f.radii[:-1], "radii"),
])
def test_bad_arrays_raise_input_error(field, value, match):
    f = _good()
    setattr(f, field, value(f))
    with pytest.raises(InputError, match=match):
        plan_grasp(f)


@pytest.mark.parametrize("ppm", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_scale_raises(ppm):
    f = _good()
    f.px_per_mm = ppm
    with pytest.raises(InputError, match="px_per_mm"):
        plan_grasp(f)


def test_degenerate_trusses_return_reasons():
    f = _good()
    cases = {
        "no_tomatoes": TrussFeatures(2.0, peduncle=f.peduncle, junctions=f.junctions),
        "no_peduncle": TrussFeatures(2.0, f.centers, f.radii, peduncle=f.peduncle[:1], junctions=f.junctions),
        "no_peduncle ": TrussFeatures(2.0, f.centers, f.radii, peduncle=np.repeat(f.peduncle[:1], 5, 0),
                                      junctions=f.junctions),
        "no_junction_pair": TrussFeatures(2.0, f.centers, f.radii, f.peduncle),
    }
    for reason, feat in cases.items():
        g = plan_grasp(feat)
        assert not g.found and g.reason == reason.strip()
        assert np.all(np.isfinite(g.xy)) and math.isfinite(g.angle)
        assert json.loads(json.dumps(g.to_json()))["reason"] == reason.strip()


@settings(max_examples=20, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=0, max_size=6),
       st.lists(st.floats(0.1, 300), min_size=0, max_size=6), st.integers(0, 5))
def test_arbitrary_finite_input_never_gives_nan(points, radii, n_junctions):
    n = min(len(points), len(radii))
    pts = np.array(points, float).reshape(-1, 2)
    f = TrussFeatures(10.0, centers=pts[:n], radii=np.array(radii[:n], float), peduncle=pts,
                      junctions=pts[:n_junctions], branches=[pts])
    g = plan_grasp(f)
    assert np.all(np.isfinite(g.xy)) and math.isfinite(g.angle)
    assert g.found or g.reason


def test_gripper_validation():
    with pytest.raises(InputError, match="must exceed"):
        GripperParams(space_mm=5.0, finger_width_mm=8.0)
    with pytest.raises(InputError, match="positive"):
        GripperParams(opening_mm=-1.0)
    with pytest.raises(InputError, match="finite"):
        GripperParams(finger_width_mm=float("nan"))
    g = GripperParams.default()
    assert g.space_mm > g.finger_width_mm
    assert 30.0 <= g.opening_mm + g.finger_thickness_mm <= 74.0   # carriage centres within range


def test_pack_round_trip_and_buckets():
    feats = [random_truss(i) for i in range(5)]
    batch = pack_json([f.to_json() for f in feats])
    sh = batch.shapes
    assert sh["N"] == bucket(max(len(f.radii) for f in feats), (8, 16, 32, 64)) and sh["K"] == 64
    back = unpack_features(batch)
    for f, b in zip(feats, back):
        np.testing.assert_allclose(b.centers, f.centers, atol=1e-3)
        np.testing.assert_allclose(b.radii, f.radii, atol=1e-3)
        # junction arc lengths put the junctions back where they were (they lie on the stem)
        np.testing.assert_allclose(b.junctions, f.junctions, atol=0.05 * f.px_per_mm)
        assert len(b.peduncle) == 64
    assert pack_features(feats[0]).size == 1


def test_branch_to_segments_are_equal_chords_along_the_branch():
    # n = ceil(length / 5 mm) chords (at most MAX_SEGMENTS_PER_BRANCH) between points equally
    # spaced in arc length; a branch with no more vertices than chords keeps its own
    rng = np.random.default_rng(2)
    ppm = 2.0
    for m in (2, 3, 8, 40):
        b = np.cumsum(rng.normal(size=(m, 2)) * 6.0, axis=0)
        b[m // 2] = b[m // 2 - 1]                                  # a repeated vertex
        seg = branch_to_segments(b, ppm)
        length = polyline.length(b)
        n = min(max(math.ceil(length / (BRANCH_SEGMENT_MM * ppm)), 1), MAX_SEGMENTS_PER_BRANCH)
        pts = b if m - 1 <= n else polyline.resample(b, n + 1)
        assert seg.shape == (len(pts) - 1, 2, 2)
        np.testing.assert_allclose(seg[:, 0], pts[:-1], atol=1e-9)
        np.testing.assert_allclose(seg[:, 1], pts[1:], atol=1e-9)
    assert branch_to_segments(np.array([[1.0, 2.0], [1.0, 2.0]]), ppm).tolist() == [[[1.0, 2.0], [1.0, 2.0]]]
    assert branch_to_segments(np.zeros((0, 2)), ppm).shape == (0, 2, 2)
