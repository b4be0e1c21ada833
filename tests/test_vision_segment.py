"""Segmentation and crop: k-means thresholds, masks against synthetic ground truth, exact maps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.synth import generate_truss
from vinejax.vision.crop import RotatedCrop, fill_small_holes, rotated_crop
from vinejax.vision.detect import detect
from vinejax.vision.segment import circular_distance, circular_kmeans, kmeans2_threshold


def test_circular_distance_wraps():
    assert circular_distance(np.deg2rad(350), np.deg2rad(10)) == pytest.approx(np.deg2rad(20))
    assert circular_distance(0.0, np.pi) == pytest.approx(np.pi)


def test_circular_kmeans_finds_a_cluster_across_zero():
    # Red hue straddles 0 deg: a linear k-means would split it into 5 and 355 deg.
    rng = np.random.default_rng(0)
    ang = np.concatenate([rng.normal(0.0, 0.05, 2000), rng.normal(np.deg2rad(200), 0.05, 20000),
                          rng.normal(np.deg2rad(90), 0.05, 300)]) % (2 * np.pi)
    hist, edges = np.histogram(ang, bins=256, range=(0, 2 * np.pi))
    centres = circular_kmeans(hist.astype(float), 0.5 * (edges[1:] + edges[:-1]), k=3)
    expected = np.deg2rad([200.0, 0.0, 90.0])
    d = circular_distance(np.sort(centres % (2 * np.pi))[:, None], np.sort(expected % (2 * np.pi))[None])
    assert np.all(d.min(1) < np.deg2rad(3))
    assert circular_distance(centres[0], np.deg2rad(200)) < np.deg2rad(3)  # belt first


def test_kmeans2_threshold_splits_two_modes():
    v = np.arange(256, dtype=float)
    w = np.exp(-0.5 * ((v - 100) / 5) ** 2) + 0.3 * np.exp(-0.5 * ((v - 160) / 5) ** 2)
    lo, hi, t = kmeans2_threshold(w, v)
    assert lo == pytest.approx(100, abs=1.5) and hi == pytest.approx(160, abs=1.5)
    assert t == pytest.approx(130, abs=1.5)


def test_rotated_crop_maps_back_exactly_and_keeps_masks_binary():
    m = np.zeros((300, 400), np.uint8)
    cv2.ellipse(m, (200, 150), (120, 30), 35, 0, 360, 255, -1)
    crop = rotated_crop(m, 6.0)
    W, H = crop.size
    assert W > H  # long side along x
    pts = np.array([[200.0, 150.0], [10.5, 20.25], [399.0, 299.0]])
    assert np.allclose(crop.to_original(crop.to_crop(pts)), pts, atol=1e-9)
    warped = crop.warp(m, nearest=True)
    assert set(np.unique(warped)) <= {0, 255}
    # The ellipse's far ends land inside the crop, with the margin.
    ends = np.array([[200 + 120 * np.cos(np.deg2rad(35)), 150 + 120 * np.sin(np.deg2rad(35))]])
    x, y = crop.to_crop(ends)[0]
    assert 0 <= x < W and 0 <= y < H


def test_crop_is_a_rigid_motion():
    crop = RotatedCrop(np.array([[0.0, 1.0, 5.0], [-1.0, 0.0, 300.0]]), (100, 100), np.pi / 2)
    p = np.array([[3.0, 4.0], [10.0, -2.0]])
    q = crop.to_crop(p)
    assert np.linalg.norm(q[0] - q[1]) == pytest.approx(np.linalg.norm(p[0] - p[1]))


def test_fill_small_holes():
    m = np.zeros((50, 50), np.uint8)
    cv2.circle(m, (25, 25), 15, 255, -1)
    cv2.circle(m, (25, 25), 2, 0, -1)  # small hole: filled
    big = m.copy()
    cv2.circle(big, (25, 25), 9, 0, -1)  # large hole: kept
    assert fill_small_holes(m, 30)[25, 25] == 255
    assert fill_small_holes(big, 30)[25, 25] == 0


@pytest.mark.parametrize("seed", [10000, 10003, 10007])
def test_masks_match_synthetic_truth(seed):
    truss = generate_truss(seed)
    dbg: dict = {}
    detect(truss.image, truss.px_per_mm, debug=dbg)
    crop, seg = dbg["crop"], dbg["seg"]
    # Ground-truth masks warped into the crop (nearest: they stay binary).
    true_tom = crop.warp(truss.tomato_mask.astype(np.uint8) * 255, nearest=True) > 0
    true_stem = crop.warp(truss.stem_mask.astype(np.uint8) * 255, nearest=True) > 0
    true_tom &= ~true_stem  # the stem lies on top of the tomatoes
    tom, stem = seg.tomato > 0, seg.stem > 0

    # Tomato pixels: hardly any false ones; the darkened rims of the rendered tomatoes are
    # partly lost to the background (low saturation), which the edge-based circle fit tolerates.
    assert (tom & true_tom).sum() / tom.sum() > 0.93
    assert (tom & true_tom).sum() / true_tom.sum() > 0.75
    assert (stem & true_stem).sum() / stem.sum() > 0.6  # thin: blur moves its border by ~1 px
    # Almost every true stem pixel at least 1 px from the border is found.
    core = cv2.erode(true_stem.astype(np.uint8), np.ones((3, 3))) > 0
    assert (stem & core).sum() / max(1, core.sum()) > 0.85
    assert set(np.unique(seg.tomato)) <= {0, 255} and set(np.unique(seg.stem)) <= {0, 255}


def test_belt_stays_belt_when_no_stem_is_visible():
    # Stem painted over with a belt colour: no green cluster, so k-means splits belt/fringe hues.
    # The belt must remain the heaviest (belt) cluster, never be taken for the truss.
    import cv2

    from vinejax.synth import generate_truss
    from vinejax.vision.params import VisionParams
    from vinejax.vision.segment import hue_threshold

    t = generate_truss(2)
    im = t.image.copy()
    im[t.stem_mask & ~t.tomato_mask] = np.median(im[:20, :20].reshape(-1, 3), 0)
    hsv = cv2.cvtColor(im, cv2.COLOR_RGB2HSV_FULL)
    thr = hue_threshold(hsv, VisionParams().min_saturation)
    truss_share = (cv2.LUT(hsv[..., 0], thr.lut) > 0).mean()
    assert truss_share < 2 * t.tomato_mask.mean() + 0.02, truss_share


def _classes_on_the_whole_image(model, rgb):
    """ColourModel.classify with every test run on every pixel (no bounding boxes)."""
    from vinejax.vision.colour import STEM, TOMATO, rg_chromaticity

    bal = model.balance(rgb)
    hsv = cv2.cvtColor(bal, cv2.COLOR_RGB2HSV_FULL)
    truss = cv2.calcBackProject([hsv], [0, 1], model.table, [0, 256, 0, 256], 255) > 0
    chroma = cv2.multiply(hsv[..., 1], hsv[..., 2], scale=1 / 255.0)
    truss &= (hsv[..., 2] >= model.min_value) & (chroma >= model.min_chroma)
    a = cv2.cvtColor(bal, cv2.COLOR_RGB2Lab)[..., 1]
    red = (a > model.a_threshold) | (rg_chromaticity(bal) > model.rg_threshold)
    red &= hsv[..., 1] >= model.min_tomato_saturation
    return np.where(truss, np.where(red, TOMATO, STEM), 0).astype(np.uint8)


@pytest.mark.parametrize("background,border", [("belt", False), ("crate", True), ("grey_paper", True)])
def test_classes_and_blobs_match_the_whole_image_computation(background, border):
    """The colour classes and truss blobs, computed within bounding boxes, equal the same steps
    run on the whole image; also for trusses cut by the image border."""
    from vinejax.synth import generate_scene
    from vinejax.vision.colour import STEM, TOMATO, fit_colour_model
    from vinejax.vision.crop import components, disk, open_close
    from vinejax.vision.detect import _colour_blobs
    from vinejax.vision.params import VisionParams

    scene = generate_scene(7, width=640, height=400, background=background, palette="varied",
                           border=border, n_trusses=1 if border else 2)
    rgb, ppm, p = scene.image, scene.px_per_mm, VisionParams()
    model = fit_colour_model(rgb)
    cls = _classes_on_the_whole_image(model, rgb)
    assert np.array_equal(model.classify(rgb), cls)
    truss = open_close(np.where(cls > 0, 255, 0).astype(np.uint8), p.open_mm * ppm, p.close_mm * ppm)
    labels, _ = components(cv2.dilate(truss, disk(0.5 * p.blob_gap_mm * ppm)))
    blobs = _colour_blobs(rgb, ppm, p)[0]
    assert blobs
    for b in blobs:
        k = np.bincount(labels[b.region > 0]).argmax()
        region = np.where(labels == k, 255, 0).astype(np.uint8)
        assert k > 0 and np.array_equal(b.region, region)
        assert np.array_equal(b.mask, np.where(region > 0, truss, 0))
        assert np.array_equal(b.stem, np.where((region > 0) & (cls == STEM), 255, 0))
        assert b.area == np.count_nonzero(b.mask) and np.any(cls[b.mask > 0] == TOMATO)
