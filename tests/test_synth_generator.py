"""Synthetic trusses: determinism, ranges, and ground truth consistent with the rendered pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax import polyline
from vinejax.errors import InputError
from vinejax.labelme import labelme_to_features
from vinejax.synth import generate_truss
from vinejax.synth.layout import RADIUS_MM
from vinejax.synth.truss import MARGIN_PX, N_TOMATOES_RANGE, PX_PER_MM_RANGE

SEEDS = [0, 1, 2, 7, 11]


@pytest.fixture(scope="module", params=SEEDS)
def truss(request):
    return generate_truss(request.param)


def _segment_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each point (P, 2) to a polyline (K, 2), brute force (independent reference)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - proj, axis=-1).min(1)


def test_same_seed_same_truss_and_different_seed_differs():
    a, b, c = generate_truss(5), generate_truss(5), generate_truss(6)
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.truth.centers, b.truth.centers)
    assert np.array_equal(a.truth.peduncle, b.truth.peduncle)
    assert a.px_per_mm == b.px_per_mm
    assert not np.array_equal(a.image, c.image)


def test_image_and_ranges(truss):
    t = truss.truth
    assert truss.image.shape == (720, 1280, 3) and truss.image.dtype == np.uint8
    assert truss.stem_mask.shape == truss.tomato_mask.shape == (720, 1280)
    assert not np.any(truss.stem_mask & truss.tomato_mask)
    assert PX_PER_MM_RANGE[0] <= truss.px_per_mm <= PX_PER_MM_RANGE[1]
    assert t.px_per_mm == truss.px_per_mm
    assert N_TOMATOES_RANGE[0] <= len(t.radii) <= N_TOMATOES_RANGE[1]
    r_mm = t.radii / t.px_per_mm
    assert np.all(r_mm >= RADIUS_MM[0] - 1e-9) and np.all(r_mm <= RADIUS_MM[1] + 1e-9)
    # Everything drawn stays inside the frame (margin), so every label is fully visible.
    lo = (t.centers - t.radii[:, None] * 1.05).min(0)
    hi = (t.centers + t.radii[:, None] * 1.05).max(0)
    assert np.all(lo >= MARGIN_PX - 1) and hi[0] <= 1280 - MARGIN_PX + 1 and hi[1] <= 720 - MARGIN_PX + 1
    assert np.all(np.isfinite(t.peduncle)) and len(t.peduncle) >= 10


def test_tomato_pixels_agree_with_circles(truss):
    t = truss.truth
    yy, xx = np.mgrid[0:720, 0:1280]
    d = np.full((720, 1280), np.inf)  # signed distance to the nearest circle's rim, px (< 0 inside)
    for c, r in zip(t.centers, t.radii):
        d = np.minimum(d, np.hypot(xx - c[0], yy - c[1]) - r)
    ecc = truss.layout.semi_axes.max(1) - truss.layout.radii  # outline deviates from the circle by <= a - r
    tol = float(ecc.max()) + 1.5
    assert not np.any(truss.tomato_mask & (d > tol)), "tomato pixels outside every label circle"
    stem_near = cv2.dilate(truss.stem_mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    inside = (d < -tol) & ~stem_near
    assert np.all(truss.tomato_mask[inside]), "pixels inside a label circle that are neither stem nor tomato"
    # Each tomato's visible area is most of its circle (touching, slightly overlapping neighbours).
    for c, r in zip(t.centers, t.radii):
        disc = np.hypot(xx - c[0], yy - c[1]) < r
        assert (truss.tomato_mask | truss.stem_mask)[disc].mean() > 0.85


def test_rendered_colours_follow_the_masks(truss):
    img = truss.image.astype(int)
    core = cv2.erode(truss.tomato_mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    r, g, b = np.median(img[core], 0)
    assert r > g + 40 and r > b + 40
    belt = cv2.dilate((truss.tomato_mask | truss.stem_mask).astype(np.uint8), np.ones((41, 41), np.uint8)) == 0
    r, g, b = np.median(img[belt], 0)
    assert b > r + 80 and b > g + 15
    stem_core = cv2.erode(truss.stem_mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    r, g, b = np.median(img[stem_core], 0)
    assert g > r + 10 and g > b + 10


def test_stem_truth_is_consistent(truss):
    t = truss.truth
    ped = t.peduncle
    # Junctions are vertices of the peduncle polyline, ordered along it; ends are its end points.
    assert _segment_distance(t.junctions, ped).max() < 1e-9
    s = polyline.project(ped, t.junctions).s
    assert np.all(np.diff(s) > 10 * t.px_per_mm)        # distinct junctions, > 10 mm apart
    assert np.array_equal(t.ends, ped[[0, -1]])
    # Junction count close to the tomato count (some junctions carry two tomatoes; a terminal
    # tomato sits at the peduncle's end without one).
    n, j = len(t.radii), len(t.junctions)
    assert (n + 1) // 2 - 1 <= j <= n
    # Every pedicel starts at a junction and ends at a calyx near its tomato's centre.
    assert len(t.branches) == n - (1 if truss.layout.terminal else 0)
    for br, ti in zip(t.branches, truss.layout.pedicel_tomato):
        assert np.min(np.linalg.norm(t.junctions - br[0], axis=1)) < 1e-9
        assert np.linalg.norm(br[-1] - t.centers[ti]) < 0.3 * t.radii[ti]
    # The stem mask covers the polylines it was drawn from.
    for line in [ped, *t.branches]:
        xy = np.round(line).astype(int)
        assert truss.stem_mask[xy[:, 1], xy[:, 0]].mean() > 0.99


def test_com_is_the_r_cubed_weighted_mean(truss):
    t = truss.truth
    w = t.radii**3
    expected = np.array([np.dot(w, t.centers[:, 0]), np.dot(w, t.centers[:, 1])]) / w.sum()
    assert np.allclose(t.com, expected)


def test_labelme_round_trip(truss):
    d = truss.labelme("x.png")
    assert d["imagePath"] == "x.png" and d["imageWidth"] == 1280 and d["imageHeight"] == 720
    back = labelme_to_features(d, truss.px_per_mm)
    t = truss.truth
    assert np.allclose(back.centers, t.centers) and np.allclose(back.radii, t.radii)
    assert np.allclose(back.junctions, t.junctions) and np.allclose(back.ends, t.ends)
    assert np.allclose(back.peduncle, t.peduncle)
    assert len(back.branches) == len(t.branches)


@pytest.mark.parametrize("ppm,n", [(2.2, 10), (1.3, 3), (1.0, 1), (3.0, 6)])
def test_requested_scale_and_count(ppm, n):
    tr = generate_truss(3, px_per_mm=ppm, n_tomatoes=n)
    assert tr.px_per_mm == ppm and len(tr.truth.radii) == n
    assert tr.truth.centers.min() > 0 and tr.truth.centers[:, 0].max() < 1280


@pytest.mark.parametrize("seed", range(6))
def test_small_frame_keeps_real_tomato_sizes(seed):
    # A truss too long for 320x240 at its random scale is seen from further away (lower px/mm),
    # not turned into cherry tomatoes outside RADIUS_MM (the detector's mm priors rejected those).
    tr = generate_truss(seed, width=320, height=240)
    r_mm = tr.truth.radii / tr.px_per_mm
    assert r_mm.min() >= RADIUS_MM[0] - 1e-9 and r_mm.max() <= RADIUS_MM[1] + 1e-9
    assert tr.px_per_mm <= PX_PER_MM_RANGE[1]
    assert tr.truth.centers.min() > 0 and tr.truth.centers[:, 0].max() < 320


def test_other_image_size():
    tr = generate_truss(1, width=640, height=480, px_per_mm=1.0)
    assert tr.image.shape == (480, 640, 3) and tr.truth.image_size == (640, 480)


@pytest.mark.parametrize("kwargs", [dict(px_per_mm=0.0), dict(px_per_mm=float("nan")), dict(n_tomatoes=0),
                                    dict(n_tomatoes=40), dict(width=100, height=50),
                                    dict(width=100_000, height=100_000), dict(px_per_mm="x"),
                                    dict(n_tomatoes="many"), dict(width=None)])
def test_bad_arguments(kwargs):
    with pytest.raises(InputError):
        generate_truss(0, **kwargs)


def test_pedicels_part_visibly_from_the_peduncle(truss):
    lay = truss.layout
    ped = lay.peduncle
    for br, ti, k in zip(lay.pedicels, lay.pedicel_tomato, _junction_of_pedicel(lay)):
        tangent = ped[k + 1] - ped[k - 1]
        first = br[3] - br[0]
        cos = abs(np.dot(tangent, first)) / (np.linalg.norm(tangent) * np.linalg.norm(first))
        assert np.degrees(np.arccos(min(cos, 1.0))) > 30.0
        length = np.linalg.norm(np.diff(br, axis=0), axis=1).sum()
        assert length > 0.45 * lay.radii[ti]


def _junction_of_pedicel(lay):
    return [int(lay.junction_index[np.argmin(np.linalg.norm(lay.junctions - br[0], axis=1))])
            for br in lay.pedicels]


def test_junctions_are_where_the_stem_skeleton_branches(truss):
    from scipy.ndimage import convolve
    from skimage.morphology import skeletonize

    skel = skeletonize(truss.stem_mask)
    neighbours = convolve(skel.astype(int), np.ones((3, 3), int), mode="constant") - 1
    branch_points = np.argwhere(skel & (neighbours >= 3))[:, ::-1].astype(float)
    for j in truss.truth.junctions:
        d_mm = np.min(np.linalg.norm(branch_points - j, axis=1)) / truss.px_per_mm
        assert d_mm < 5.0


@pytest.mark.parametrize("seed", range(1000, 1024))
def test_invariants_over_many_seeds(seed):
    tr = generate_truss(seed)
    t, lay = tr.truth, tr.layout
    assert np.all(np.isfinite(tr.image)) and tr.image.std() > 5
    pts = lay.all_points()
    assert pts.min() >= MARGIN_PX - 1e-6 and pts[:, 0].max() <= 1280 - MARGIN_PX + 1e-6
    assert pts[:, 1].max() <= 720 - MARGIN_PX + 1e-6
    assert _segment_distance(t.junctions, t.peduncle).max() < 1e-9
    assert np.all(np.diff(polyline.project(t.peduncle, t.junctions).s) > 0)
    # Tomatoes touch or overlap only slightly (they are spheres lying on a belt).
    d = np.linalg.norm(t.centers[:, None] - t.centers[None], axis=-1)
    rsum = t.radii[:, None] + t.radii[None]
    iu = np.triu_indices(len(t.radii), 1)
    assert np.all(d[iu] >= 0.9 * rsum[iu])
    # Calyces of pedicel-carried tomatoes keep clear of the peduncle, so each pedicel shows.
    for ti in lay.pedicel_tomato:
        assert _segment_distance(t.centers[ti][None], t.peduncle)[0] > 0.35 * t.radii[ti]


def test_empty_belt_image():
    from vinejax.synth import generate_belt

    a, b = generate_belt(4), generate_belt(4)
    assert a.shape == (720, 1280, 3) and a.dtype == np.uint8 and np.array_equal(a, b)
    r, g, bl = np.median(a.reshape(-1, 3).astype(int), 0)
    assert bl > r + 80 and bl > g + 15
    red = (a[..., 0].astype(int) > a[..., 1].astype(int) + 40).mean()
    assert red == 0.0
