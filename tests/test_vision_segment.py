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
    from vinejax.vision.colour import STEM, TOMATO, fit_colour_model, round_fruit, shaded_fruit
    from vinejax.vision.crop import components, disk, open_close
    from vinejax.vision.detect import _colour_blobs
    from vinejax.vision.params import VisionParams

    scene = generate_scene(7, width=640, height=400, background=background, palette="varied",
                           border=border, n_trusses=1 if border else 2)
    rgb, ppm, p = scene.image, scene.px_per_mm, VisionParams()
    model = fit_colour_model(rgb)
    cls = _classes_on_the_whole_image(model, rgb)
    assert np.array_equal(model.classify(rgb), cls)
    cls = shaded_fruit(rgb, cls, model, p.radius_min_mm * ppm)
    cls = round_fruit(rgb, cls, model, p.radius_min_mm * ppm, p.radius_max_mm * ppm)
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


def _class_scores(image: np.ndarray, scene, shaded: bool = True) -> dict[str, float]:
    """Pixel classes of ``image`` (as detect's colour step makes them) against the scene's exact
    masks: tomato and stem cores (eroded: blurred borders are ambiguous) and the background."""
    from vinejax.vision.colour import STEM, TOMATO, fit_colour_model, round_fruit, shaded_fruit
    from vinejax.vision.params import VisionParams

    model = fit_colour_model(image)
    cls = model.classify(image)
    if shaded:
        p, ppm = VisionParams(), scene.px_per_mm
        cls = shaded_fruit(image, cls, model, p.radius_min_mm * ppm)
        cls = round_fruit(image, cls, model, p.radius_min_mm * ppm, p.radius_max_mm * ppm)
    tom = scene.tomato_mask & ~scene.stem_mask
    tom_core = cv2.erode(tom.astype(np.uint8), np.ones((5, 5))) > 0
    stem_core = cv2.erode(scene.stem_mask.astype(np.uint8), np.ones((3, 3))) > 0
    bg = cv2.erode((~(scene.tomato_mask | scene.stem_mask)).astype(np.uint8), np.ones((9, 9))) > 0
    return {"tomato": float((cls[tom_core] == TOMATO).mean()), "stem": float((cls[stem_core] == STEM).mean()),
            "stem_as_tomato": float((cls[stem_core] == TOMATO).mean()), "background": float((cls[bg] != 0).mean())}


@pytest.mark.parametrize("background", ["belt", "grey_paper", "white_paper", "black_paper", "crate", "bench"])
def test_classes_hold_under_a_30_percent_light_gradient(background):
    # An even-light scene with a known +-30 % gain ramp across it (applied here, not by the
    # generator): the classes match the exact masks as well as in even light.
    from vinejax.synth import generate_scene

    s = generate_scene(60, background=background, light="even", palette="varied")
    gain = 1.0 + 0.3 * np.linspace(-1.0, 1.0, s.image.shape[1])[None, :, None]
    ramp = np.clip(s.image * gain, 0, 255).astype(np.uint8)
    even, grad = _class_scores(s.image, s), _class_scores(ramp, s)
    assert grad["tomato"] >= 0.96 and grad["tomato"] >= even["tomato"] - 0.01, (even, grad)
    assert grad["stem"] >= 0.93 and grad["stem_as_tomato"] <= 0.02, grad
    assert grad["background"] <= 0.015, grad  # wood grain and crate holes: pixels, not blobs


def test_shaded_side_of_the_fruit_stays_tomato():
    # The generator's own uneven, corner and dim lights (gradients, bluish shadows, under-
    # exposure): the fruit's lit side as local reference gives its shaded side back to the
    # tomato class, without taking stem.
    from vinejax.synth import generate_scene

    before, after = [], []
    for k, (bg, light) in enumerate([("grey_paper", "uneven"), ("white_paper", "uneven"),
                                     ("black_paper", "uneven"), ("crate", "corner"), ("bench", "dim"),
                                     ("belt", "uneven")]):
        s = generate_scene(40 + k % 2, background=bg, light=light, palette="varied")
        before.append(_class_scores(s.image, s, shaded=False))
        after.append(_class_scores(s.image, s))
    tom_before = np.mean([b["tomato"] for b in before])
    tom_after = np.mean([a["tomato"] for a in after])
    assert tom_after >= 0.95 and tom_after >= tom_before + 0.02, (tom_before, tom_after)
    for b, a in zip(before, after):
        assert a["stem"] >= b["stem"] - 0.01 and a["stem_as_tomato"] <= b["stem_as_tomato"] + 0.01, (b, a)
        assert a["background"] <= b["background"] + 0.001, (b, a)


@pytest.mark.parametrize("light", ["uneven", "dim"])
def test_exposure_gain_keeps_the_fruit_hue(light):
    # On black paper the image's 99th percentile is low and the exposure gain large: it pushes
    # the lit side of a fruit past 255. Clipped channel by channel, orange fruit would turn yellow
    # (the stem's olive); the balanced fruit keeps the hue of the gains applied without limit.
    from vinejax.synth import generate_scene
    from vinejax.vision.colour import apply_gains, fit_colour_model

    s = generate_scene(40, background="black_paper", light=light, palette="varied")
    model = fit_colour_model(s.image)
    fruit = cv2.erode((s.tomato_mask & ~s.stem_mask).astype(np.uint8), np.ones((5, 5))) > 0
    exact = s.image[fruit].astype(float) * model.gains          # (N, 3), may exceed 255
    over = exact.max(axis=1) > 255.5
    assert over.mean() > 0.05  # the case at hand: the gain does push fruit past 255

    def hue(px: np.ndarray) -> np.ndarray:
        mx, mn = px.max(axis=1), px.min(axis=1)
        r, g, b = px.T
        h = np.degrees(np.arctan2(np.sqrt(3) * (g - b), 2 * r - g - b))  # hue angle, no clipping
        return np.where(mx > mn, h, 0.0)

    bal = model.balance(s.image)[fruit].astype(float)
    dh = np.abs((hue(bal) - hue(exact) + 180) % 360 - 180)
    assert np.percentile(dh[over], 90) <= 3.0, np.percentile(dh[over], 90)
    clip = np.clip(exact, 0, 255)                                 # channel by channel: hue moves
    assert np.median(np.abs((hue(clip) - hue(exact) + 180) % 360 - 180)[over]) > 3.0
    ones = apply_gains(s.image, np.ones(3))
    assert np.array_equal(ones, s.image)
