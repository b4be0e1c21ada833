"""Robustness of the vision front-end to real-world perturbations (vinejax.evaluate.perturb):
the perturbations move labels with the image, and detection keeps finding the labelled fruit
under them (real photos from ../shared/data/real, skipped when absent; synthetic scenes with
exact truth)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from vinejax.evaluate import perturb as P
from vinejax.evaluate.metrics import match_points
from vinejax.labelme import read_labelme
from vinejax.vision import detect, load_image
from vinejax.vision.colour import STEM, TOMATO, fit_colour_model, noise_sigma, round_fruit


def _dot_image(w=320, h=200, at=(71.0, 43.0)):
    img = np.zeros((h, w, 3), np.uint8)
    cv2.circle(img, (int(at[0] * 16), int(at[1] * 16)), 5 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    return img


def _centroid(img):
    g = img[..., 0].astype(float)
    ys, xs = np.mgrid[0:g.shape[0], 0:g.shape[1]]
    return np.array([(xs * g).sum(), (ys * g).sum()]) / g.sum()


@pytest.mark.parametrize("make", [
    lambda im: P.rotate90(im, 1), lambda im: P.rotate90(im, 2), lambda im: P.rotate90(im, 3),
    lambda im: P.rotate(im, 7.0), lambda im: P.rotate(im, -15.0),
    lambda im: P.resize_long(im, 640), lambda im: P.resize_long(im, 160), lambda im: P.crop(im, 30, 10, 300, 190),
])
def test_geometric_perturbations_move_points_with_the_image(make):
    """A dot's centroid in the perturbed image is where the perturbation's map sends it."""
    at = np.array([131.0, 83.0])  # off-centre, inside every crop
    pert = make(_dot_image(at=at))
    assert np.linalg.norm(_centroid(pert.image) - pert.points(at[None])[0]) < 0.25 * max(1.0, pert.scale)
    assert pert.scale == pytest.approx(pert.image.shape[1] / 320 if pert.image.shape[1] in (640, 160) else 1.0,
                                       rel=0.02)


def test_noise_sigma_measures_white_noise_not_edges():
    rng = np.random.default_rng(3)
    base = np.zeros((360, 640, 3), np.uint8)
    base[:, ::40] = 200                                    # edges everywhere, no noise
    assert noise_sigma(base) < 1.0
    smooth = np.tile(np.linspace(40, 200, 640, dtype=np.float32)[None, :, None], (360, 1, 3))
    for sigma in (4.0, 12.0):
        noisy = np.clip(smooth + rng.normal(0, sigma, smooth.shape), 0, 255).astype(np.uint8)
        assert noise_sigma(noisy) == pytest.approx(sigma, rel=0.15)


def _scene_hits(image, ppm, truth_centers):
    f = detect(image, ppm)
    found = np.vstack([t.centers for t in (f.trusses or [f])] + [np.zeros((0, 2))])
    m = match_points(found / ppm, truth_centers / ppm, 15.0)
    return f, m


@pytest.mark.parametrize("background", ["grey_paper", "black_paper"])
def test_low_light_noise_keeps_the_truss(background):
    """A dim photo brightened by the camera (shot and read noise): the colour noise scattered
    truss colours over the paper (taken for speckle: no_truss); the front-end measures the
    noise and smooths before classifying."""
    from vinejax.synth import BACKGROUNDS, generate_scene

    s = generate_scene(700_000 + BACKGROUNDS.index(background), background=background, light="even",
                       palette="varied")
    truth = np.vstack([t.centers for t in s.trusses])
    noisy = P.low_light(s.image)
    assert noise_sigma(noisy) > 10.0
    f, m = _scene_hits(noisy, s.px_per_mm, truth)
    assert f.status == "ok"
    assert (m.tp, m.fp, m.fn) == (len(truth), 0, 0)


def _fruit_scene(fruit_rgb, stem_rgb=(70, 110, 40), ppm=2.0):
    """Grey paper, a red fruit and a second fruit of colour ``fruit_rgb`` (radius 25 mm), and a
    green peduncle 5 mm wide running over both; returns (image, second fruit's disk mask, stem mask)."""
    h, w = 360, 640
    img = np.full((h, w, 3), 175, np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    r = 25 * ppm
    red = (xx - 200) ** 2 + (yy - 180) ** 2 <= r * r
    other = (xx - 330) ** 2 + (yy - 180) ** 2 <= r * r
    img[red] = (200, 40, 25)
    img[other] = fruit_rgb
    # Shading toward the rim, as on a sphere.
    for c, m in (((200, 180), red), ((330, 180), other)):
        d = np.sqrt((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / r
        img[m] = (img[m] * (1.0 - 0.35 * d[m] ** 2)[:, None]).astype(np.uint8)
    stem = np.zeros((h, w), np.uint8)
    cv2.line(stem, (120, 150), (560, 150), 255, int(5 * ppm))
    img[stem > 0] = stem_rgb
    return img, other & (stem == 0), stem > 0


def test_stem_coloured_fruit_is_given_back_by_its_shape():
    """A whole yellow-orange fruit (hue about 40 deg) is stem by colour; its shape (a solid disk
    as large as a fruit) makes it tomato, and the green stem over it stays stem."""
    img, disk, stem = _fruit_scene((215, 160, 30))
    hue = cv2.cvtColor(img[disk][:, None], cv2.COLOR_RGB2HSV_FULL)[:, 0, 0].astype(float) * 360 / 256
    assert 36 <= np.median(hue) <= 46
    m = fit_colour_model(img)
    cls = m.classify(img)
    assert (cls[disk] == STEM).mean() > 0.5          # colour alone: stem
    out = round_fruit(img, cls, m, 15 * 2.0, 50 * 2.0)
    assert (out[disk] == TOMATO).mean() > 0.9
    assert (out[stem] == STEM).mean() > 0.9          # the peduncle over it is kept


def test_stem_coloured_fruit_with_colourless_specks_is_given_back():
    """The yellow-orange fruit with specks that have no colour (a highlight, dim or unsaturated
    skin: background class), 6 px wide every 14 px within 0.8 of its radius: the specks would
    cut its depth to a fraction of its radius; they are filled as enclosed holes, so the fruit
    is found by its shape as without them."""
    img, disk, stem = _fruit_scene((215, 160, 30))
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    inner = (xx - 330) ** 2 + (yy - 180) ** 2 <= (0.8 * 25 * 2.0) ** 2
    specks = inner & ~stem & (xx % 14 < 6) & (yy % 14 < 6)
    img[specks] = (150, 150, 150)
    m = fit_colour_model(img)
    cls = m.classify(img)
    assert (cls[specks] == 0).all()                   # the specks are background by colour
    assert (cls[disk & ~specks] == STEM).mean() > 0.5
    out = round_fruit(img, cls, m, 15 * 2.0, 50 * 2.0)
    assert (out[disk & ~specks & ~stem] == TOMATO).mean() > 0.9
    assert (out[stem] == STEM).mean() > 0.9
    assert (out[specks] == 0).all()                   # filled for the shape only, not reclassified


def test_thick_stems_are_not_fruit():
    """Olive stems alone, even 10 mm thick and branching, give no fruit."""
    img = np.full((360, 640, 3), 175, np.uint8)
    for a, b in (((80, 180), (560, 180)), ((300, 180), (380, 60)), ((300, 180), (240, 320))):
        cv2.line(img, a, b, (140, 130, 40), 20)
    m = fit_colour_model(img)
    cls = m.classify(img)
    assert (cls == STEM).sum() > 0
    assert round_fruit(img, cls, m, 30.0, 100.0) is cls


@pytest.mark.parametrize("name", ["wb tungsten", "jpeg q30", "low light", "rotate 90", "down 640", "up 4032"])
def test_real_003_under_perturbations(real_dir, name):
    """003.png under a tungsten white balance, strong JPEG, low-light noise, a quarter turn,
    down to 640 px and up to 4032 px (the given scale follows): 5/5 tomatoes, none false."""
    ppm = json.loads((real_dir / "003_info.json").read_text())["px_per_mm"]
    truth = read_labelme(real_dir / "003.json", ppm)
    img = load_image(real_dir / "003.png")
    make = {"wb tungsten": lambda im: P.same_geometry(P.white_balance(im, "tungsten")),
            "jpeg q30": lambda im: P.same_geometry(P.jpeg(im, 30)),
            "low light": lambda im: P.same_geometry(P.low_light(im)),
            "rotate 90": lambda im: P.rotate90(im, 1),
            "down 640": lambda im: P.resize_long(im, 640),
            "up 4032": lambda im: P.resize_long(im, 4032)}[name]
    pert = make(img)
    s = pert.scale
    f, m = _scene_hits(pert.image, ppm * s, pert.points(truth.centers))
    assert f.status == "ok"
    assert (m.tp, m.fp, m.fn) == (5, 0, 0)
    assert m.distance.max() <= 4.0


def test_real_271_low_light_without_a_scale(real_dir):
    """The tight cluster on grey paper, noisy as a dim phone photo, no scale: 7/7, none false."""
    from pathlib import Path

    labels = Path(__file__).parent / "data" / "labels"
    ppm_label = json.loads((labels / "image_271_2_info.json").read_text())["px_per_mm"]
    truth = read_labelme(labels / "image_271_2.json", ppm_label)
    f = detect(P.low_light(load_image(real_dir / "image_271_2.png")), None)
    assert f.status == "ok"
    found = np.vstack([t.centers for t in (f.trusses or [f])])
    m = match_points(found / ppm_label, truth.centers / ppm_label, 15.0)
    assert (m.tp, m.fp, m.fn) == (7, 0, 0)
