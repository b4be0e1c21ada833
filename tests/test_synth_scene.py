"""Synthetic scenes: backgrounds, lights, several trusses, border crops, empty images, exact truth."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from vinejax.errors import InputError
from vinejax.labelme import labelme_to_features, labelme_to_trusses
from vinejax.synth import BACKGROUNDS, LIGHTS, generate_belt, generate_scene, generate_truss
from vinejax.synth.layout import GAP_TIGHT
from vinejax.synth.render import Look, _light_gain
from vinejax.synth.scene import APART_MM, MIN_VISIBLE_SHARE, _clearances, default_px_per_mm_range

W, H = 480, 360   # small frames keep the tests fast


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()[:16]


def _rounded(x):
    """Floats to 0.01 px: library versions move the last digits of the label geometry."""
    if isinstance(x, float):
        return round(x, 2) + 0.0
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_rounded(v) for v in x]
    return x


# Digests of the lab scene (belt, even light, lab palette) before backgrounds and lights existed:
# the same seeds must keep giving the same images and labels (figures and tests rely on them);
# labels compared at 0.01 px (seeds 3 and 4 moved in the last digits with a fresh install's libraries).
LAB_DIGESTS = [
    (0, {}, "d3df99a3c506c18c", "a2a24515d7c9f4bf"),
    (5, {}, "79b1015297c58b73", "f9411725b02fedfe"),
    (3, {"width": 320, "height": 240}, "c141c184d98a9eb2", "54677c3ee5799c99"),
    (4, {"px_per_mm": 3.0, "n_tomatoes": 6}, "c16b720f22cbb442", "d5d8d76c64f37d15"),
]


@pytest.mark.parametrize("seed,kw,img_digest,label_digest", LAB_DIGESTS)
def test_default_scene_unchanged(seed, kw, img_digest, label_digest):
    for t in (generate_truss(seed, **kw), generate_truss(seed, background="belt", light="even", **kw)):
        assert _sha(t.image.tobytes()) == img_digest
        assert _sha(json.dumps(_rounded(t.labelme("x.png")), sort_keys=True).encode()) == label_digest
    assert _sha(generate_belt(4).tobytes()) == "b377f559f3dc1d0d"


@pytest.mark.parametrize("background", BACKGROUNDS)
def test_each_background_is_deterministic_and_distinct(background):
    a = generate_scene(7, width=W, height=H, background=background, light="uneven", palette="varied")
    b = generate_scene(7, width=W, height=H, background=background, light="uneven", palette="varied")
    c = generate_scene(8, width=W, height=H, background=background, light="uneven", palette="varied")
    assert np.array_equal(a.image, b.image) and np.array_equal(a.truth.centers, b.truth.centers)
    assert not np.array_equal(a.image, c.image)
    assert a.image.shape == (H, W, 3) and a.image.dtype == np.uint8


def _background_pixels(scene) -> np.ndarray:
    fg = (scene.tomato_mask | scene.stem_mask).astype(np.uint8)
    far = cv2.dilate(fg, np.ones((61, 61), np.uint8)) == 0
    return scene.image[far].astype(float)


@pytest.mark.parametrize("seed", range(3))
def test_backgrounds_look_like_their_kind(seed):
    def stats(kind):
        px = _background_pixels(generate_scene(seed, width=W, height=H, background=kind, light="even",
                                               n_trusses=0 if kind != "belt" else 1))
        hsv = cv2.cvtColor(px.astype(np.uint8)[None], cv2.COLOR_RGB2HSV)[0].astype(float)
        return np.median(px, 0), np.median(hsv[:, 1]), np.median(hsv[:, 2])

    (r, g, b), sat, _ = stats("grey_paper")
    assert sat < 30 and 90 < g < 200
    _, sat, val = stats("white_paper")
    assert sat < 30 and val > 170
    _, _, val = stats("black_paper")
    assert val < 70
    (r, g, b), _, _ = stats("crate")
    assert b > r + 50 and g > r + 40            # blue or green-blue plastic
    (r, g, b), sat, _ = stats("bench")
    assert r > g > b and r > b + 40             # warm brown wood


def test_empty_scene_has_no_truth():
    for kind in BACKGROUNDS:
        s = generate_scene(11, width=W, height=H, background=kind, light="corner", n_trusses=0)
        d = s.labelme("e.png")
        assert d["shapes"] == [] and d["flags"]["empty"] is True
        assert s.trusses == [] and len(s.truth.radii) == 0 and s.truth.status == "no_truss"
        assert not s.tomato_mask.any() and not s.stem_mask.any()
        assert s.info()["n_trusses"] == 0
    # No truss-coloured pixels on the empty belt: nothing red enough to be a tomato.
    img = generate_scene(11, width=W, height=H, n_trusses=0).image.astype(int)
    assert not np.any(img[..., 0] > img[..., 1] + 40)


@pytest.mark.parametrize("light", [x for x in LIGHTS if x != "even"])
def test_light_gain_stays_within_thirty_percent(light):
    for seed in range(8):
        look = Look(light=light, rng=np.random.default_rng(seed))
        g = _light_gain(look, 320, 240)
        assert np.all(np.isfinite(g))
        if light == "dim":
            assert 0.4 < g.min() and g.max() < 0.85
        else:
            # at most +-30 % from the light's ramp or falloff, times at most 20 % vignetting
            assert g.max() <= 1.3 + 1e-6 and g.min() >= 0.7 * 0.8 - 1e-6
            assert g.max() / g.min() > 1.1


def test_uneven_light_shows_in_the_background():
    s = generate_scene(3, width=W, height=H, background="grey_paper", light="corner", n_trusses=0)
    v = s.image.astype(float).mean(2)
    tiles = [v[:60, :80].mean(), v[:60, -80:].mean(), v[-60:, :80].mean(), v[-60:, -80:].mean()]
    assert max(tiles) / min(tiles) > 1.1


def _truss_consistent(scene):
    h, w = scene.image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    for truth, lay, cut in zip(scene.trusses, scene.layouts, scene.truncated):
        # Every true tomato is a tomato of the drawn truss (whole fruit: same centre and radius).
        for c, r in zip(truth.centers, truth.radii):
            k = np.argmin(np.linalg.norm(lay.centers - c, axis=1))
            assert np.allclose(lay.centers[k], c) and np.isclose(lay.radii[k], r)
        # Border flags: cut iff the circle reaches past the border (the drawn ellipse differs from
        # the circle by at most a - r, so only clear cases are asserted).
        ecc = float((lay.semi_axes.max(1) - lay.radii).max()) + 0.5
        lo = np.minimum(truth.centers[:, 0] - truth.radii, truth.centers[:, 1] - truth.radii)
        hi_x = truth.centers[:, 0] + truth.radii - w
        hi_y = truth.centers[:, 1] + truth.radii - h
        reach = np.maximum(np.maximum(-lo, hi_x), hi_y)   # > 0: past a border
        assert np.all(cut[reach > ecc]) and not np.any(cut[reach < -ecc])
        # Each kept tomato shows at least MIN_VISIBLE_SHARE of its disc inside the image.
        for c, r in zip(truth.centers, truth.radii):
            disc = np.hypot(xx - c[0], yy - c[1]) < r
            assert disc.sum() >= (MIN_VISIBLE_SHARE - 0.03) * np.pi * r * r
        # Junctions and the peduncle are inside the image; junctions lie on the peduncle.
        for pts in (truth.junctions, truth.peduncle):
            assert np.all((pts >= 0).all(1) & (pts[:, 0] <= w - 1) & (pts[:, 1] <= h - 1))
        for j in truth.junctions:
            assert np.min(np.linalg.norm(truth.peduncle - j, axis=1)) < 1e-9
    # Tomato pixels lie in some true circle (or a circle of a tomato wholly outside: none here).
    d = np.full((h, w), np.inf)
    for lay in scene.layouts:
        for c, a in zip(lay.centers, lay.semi_axes.max(1)):
            d = np.minimum(d, np.hypot(xx - c[0], yy - c[1]) - a)
    assert not np.any(scene.tomato_mask & (d > 1.5))


@pytest.mark.parametrize("seed", range(12))
def test_border_crops(seed):
    s = generate_scene(seed, width=640, height=480, background=BACKGROUNDS[seed % 6], border=True,
                       light=LIGHTS[seed % 4], palette="varied", tight=seed % 2 == 1)
    assert s.border and len(s.trusses) == 1
    cut = s.truncated[0]
    assert cut.any() and (~cut).sum() >= 2
    _truss_consistent(s)
    d = s.labelme("b.png")
    flags = [sh["flags"]["truncated"] for sh in d["shapes"] if sh["label"] == "tomato"]
    assert flags == [bool(v) for v in cut]


def test_border_crops_keep_centres_outside_the_image():
    outside = 0
    for seed in range(30):
        s = generate_scene(seed, width=640, height=480, border=True)
        c = s.trusses[0].centers
        outside += int(np.sum((c[:, 0] < 0) | (c[:, 1] < 0) | (c[:, 0] > 639) | (c[:, 1] > 479)))
    assert outside > 0   # whole-fruit centres beyond the border are kept (flagged truncated)


@pytest.mark.parametrize("seed", range(6))
def test_several_trusses_apart_and_grouped(seed):
    s = generate_scene(seed, width=800, height=600, n_trusses=3, background="crate", light="even")
    assert len(s.trusses) == 3 and not any(c.any() for c in s.truncated)
    for i in range(3):
        for j in range(i + 1, 3):
            assert min(_clearances(s.layouts[i], s.layouts[j])) >= APART_MM * s.px_per_mm - 1e-6
    _truss_consistent(s)
    d = s.labelme("m.png")
    assert sorted({sh["group_id"] for sh in d["shapes"]}) == [0, 1, 2]
    back_all = labelme_to_trusses(d, s.px_per_mm)
    assert len(back_all) == 3
    for k, t in enumerate(s.trusses):
        back = labelme_to_features(d, s.px_per_mm, group_id=k)
        assert np.allclose(back_all[k].centers, t.centers)
        assert np.allclose(back.centers, t.centers) and np.allclose(back.junctions, t.junctions)
        assert np.allclose(back.peduncle, t.peduncle)
    merged = s.truth
    assert len(merged.radii) == sum(len(t.radii) for t in s.trusses)


@pytest.mark.parametrize("seed", range(6))
def test_touching_pair(seed):
    s = generate_scene(seed, width=800, height=600, n_trusses=2, touching=True, background="grey_paper")
    fruit, stem = _clearances(s.layouts[0], s.layouts[1])
    r = float(np.mean(s.layouts[1].radii))
    assert -0.03 * r - 2.0 <= fruit <= -0.03 * r + 2.0     # fruit pressed against fruit
    assert stem > 2.0                                       # no stem over the other truss
    _truss_consistent(s)


@pytest.mark.parametrize("seed", range(6))
def test_tight_clusters_overlap_in_view(seed):
    s = generate_scene(seed, width=640, height=480, tight=True, n_tomatoes=7)
    t = s.trusses[0]
    d = np.linalg.norm(t.centers[:, None] - t.centers[None], axis=-1)
    rs = t.radii[:, None] + t.radii[None]
    iu = np.triu_indices(len(t.radii), 1)
    ratio = d[iu] / rs[iu]
    assert ratio.min() < 0.95                       # pressed together, one hides part of another
    assert ratio.min() >= GAP_TIGHT[0] - 0.05       # but no fruit sits inside another
    _truss_consistent(s)


def test_varied_palette_gives_orange_fruit():
    hues = []
    for seed in range(16):
        s = generate_scene(seed, width=W, height=H, palette="varied", background="grey_paper")
        core = cv2.erode(s.tomato_mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        r, g, b = np.median(s.image[core].astype(float), 0)
        hues.append(g / r)
    assert min(hues) < 0.3 and max(hues) > 0.4      # red and orange trusses both occur


def test_phone_size_scale():
    lo, hi = default_px_per_mm_range(1536, 2048)
    assert lo > 2.5 and hi < 5.0
    assert default_px_per_mm_range(1280, 720) == (1.3, 2.2)
    s = generate_scene(2, width=1536, height=2048, background="grey_paper")
    assert s.image.shape == (2048, 1536, 3) and lo * 0.5 <= s.px_per_mm <= hi


@pytest.mark.parametrize("kwargs", [dict(n_trusses=5), dict(n_trusses=-1), dict(n_trusses=1, touching=True),
                                    dict(n_trusses=0, border=True), dict(background="carpet"),
                                    dict(light="disco"), dict(palette="neon"), dict(width=100),
                                    dict(px_per_mm=float("inf")), dict(n_trusses="two")])
def test_bad_scene_arguments(kwargs):
    with pytest.raises(InputError):
        generate_scene(0, **kwargs)


def test_generate_truss_rejects_unknown_kinds():
    with pytest.raises(InputError, match="background"):
        generate_truss(0, background="lawn")
