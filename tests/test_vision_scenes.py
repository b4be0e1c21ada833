"""Vision off the lab belt: backgrounds, border crops, unknown scale, garbage frames, the truss
choice; against the synthetic scenes' exact truth."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest

from vinejax.errors import InputError
from vinejax.features import Grasp2D, TrussFeatures, choose_truss
from vinejax.synth import generate_scene
from vinejax.vision import detect


def _match(pred: np.ndarray, truth: np.ndarray, tol_px: float) -> tuple[int, int, int]:
    """Greedy nearest matching within ``tol_px``: ``(TP, FP, FN)``."""
    if len(pred) == 0 or len(truth) == 0:
        return 0, len(pred), len(truth)
    d = np.linalg.norm(pred[:, None] - truth[None], axis=2)
    tp, used = 0, set()
    for i in np.argsort(d.min(1)):
        j = int(np.argmin(np.where([k in used for k in range(len(truth))], np.inf, d[i])))
        if d[i, j] <= tol_px and j not in used:
            used.add(j)
            tp += 1
    return tp, len(pred) - tp, len(truth) - tp


@pytest.mark.parametrize("background", ["grey_paper", "white_paper", "black_paper", "crate", "bench"])
def test_backgrounds_find_every_tomato(background):
    tp = fp = fn = 0
    for seed in range(3):
        s = generate_scene(900 + seed, background=background, light="uneven", palette="varied")
        f = detect(s.image, s.px_per_mm)
        pred = np.vstack([t.centers for t in (f.trusses or [f])])
        a, b, c = _match(pred, s.truth.centers, 15.0 * s.px_per_mm)
        tp, fp, fn = tp + a, fp + b, fn + c
    assert fn <= 0.05 * (tp + fn) and fp <= 1, (tp, fp, fn)


def test_border_cut_tomatoes_are_found_whole_and_flagged():
    found = cut_found = cut_true = flags_right = n_true = false = 0
    for seed in range(7, 13):
        s = generate_scene(seed, border=True, background="belt")
        f = detect(s.image, s.px_per_mm)
        truth_cut = np.asarray(s.truncated, bool).reshape(-1)
        assert len(f.truncated) == len(f.radii)
        n_true += len(s.truth.radii)
        cut_true += int(truth_cut.sum())
        d = np.linalg.norm(f.centers[:, None] - s.truth.centers[None], axis=2)
        for i in range(len(f.radii)):
            j = int(np.argmin(d[i]))
            ok = d[i, j] < 0.3 * s.truth.radii[j] and abs(f.radii[i] - s.truth.radii[j]) < 0.2 * s.truth.radii[j]
            if not ok:
                false += 1
                continue
            found += 1
            cut_found += int(truth_cut[j])
            flags_right += int(bool(f.truncated[i]) == bool(truth_cut[j]))
    assert cut_true >= 8
    assert found >= 0.95 * n_true and cut_found >= 0.85 * cut_true and false <= 1
    assert flags_right >= 0.9 * found
    # The JSON carries the flag per tomato, next to the existing keys.
    tom = f.to_json()["tomatoes"][0]
    assert set(tom) == {"center", "radius", "truncated"}


def test_scale_from_the_tomatoes_size():
    # With the true mean diameter as the prior, the estimate lands on the true scale.
    for seed in (3, 4):
        s = generate_scene(seed, background="grey_paper")
        diameter = 2.0 * float(np.mean(s.truth.radii)) / s.px_per_mm
        f = detect(s.image, None, params={"tomato_diameter_mm": diameter})
        assert f.extra["scale_source"] == "tomato_prior"
        assert any(w.startswith("no scale given") for w in f.extra["warnings"])
        assert f.px_per_mm == pytest.approx(s.px_per_mm, rel=0.08)
        assert f.status == "ok" and len(f.radii) == len(s.truth.radii)
    g = detect(s.image, s.px_per_mm, scale_source="camera")
    assert g.extra["scale_source"] == "camera" and "warnings" not in g.extra


def _hand(skin: tuple[int, int, int], h: int = 720, w: int = 1280) -> np.ndarray:
    """A rendered open hand (palm and five fingers, shaded skin) on a blue belt."""
    img = np.full((h, w, 3), (40, 120, 190), np.uint8)
    m = np.zeros((h, w), np.uint8)
    cx, cy = w // 2, h // 2 + 80
    cv2.ellipse(m, (cx, cy), (150, 190), 0, 0, 360, 255, -1)
    for ang, length in [(-60, 220), (-25, 300), (0, 330), (25, 310), (55, 250)]:
        a = np.deg2rad(ang - 90)
        base = (int(cx + 120 * np.cos(a)), int(cy + 150 * np.sin(a)))
        cv2.line(m, base, (int(base[0] + length * np.cos(a)), int(base[1] + length * np.sin(a))), 255, 70)
    xx = np.arange(w)[None, :]
    shade = (0.75 + 0.25 * np.cos((xx - cx) / 400.0))[..., None]
    skin_img = np.broadcast_to(np.array(skin, float) * shade, (h, w, 3))
    img[m > 0] = skin_img[m > 0].clip(0, 255).astype(np.uint8)
    noise = np.random.default_rng(0).normal(0, 3, img.shape)
    return (cv2.GaussianBlur(img, (0, 0), 1.5) + noise).clip(0, 255).astype(np.uint8)


GARBAGE = {
    "noise": lambda: np.random.default_rng(0).integers(0, 256, (720, 1280, 3), dtype=np.uint8),
    "black": lambda: np.random.default_rng(1).integers(0, 6, (720, 1280, 3), dtype=np.uint8),
    "white": lambda: (250 + np.random.default_rng(2).integers(0, 6, (720, 1280, 3))).clip(0, 255).astype(np.uint8),
    "hand": lambda: _hand((224, 172, 140)),
    "dark_hand": lambda: _hand((150, 95, 60)),
}


@pytest.mark.parametrize("name", sorted(GARBAGE))
@pytest.mark.parametrize("scale", [1.7, None])
def test_garbage_frames_fail_fast_and_clearly(name, scale):
    img = GARBAGE[name]()
    t0 = time.perf_counter()
    f = detect(img, scale)
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0  # a generous bound: never a stall (a noise frame once took 73 s)
    assert f.status in ("no_truss", "too_complex", "no_tomatoes", "no_peduncle"), f.status
    if name in ("noise", "black", "white", "hand"):
        assert f.status == "no_truss"
    assert f.extra.get("reason")
    json.dumps(f.to_json())


def test_work_caps_are_a_status_not_a_stall():
    s = generate_scene(5)
    f = detect(s.image, s.px_per_mm, params={"max_skeleton_vertices": 3})
    assert f.status == "too_complex" and "vertices" in f.extra["reason"]
    f = detect(s.image, s.px_per_mm, params={"max_stem_area_mm2": 10.0})
    assert f.status == "too_complex" and "mm²" in f.extra["reason"]


def _record(status: str, com_xy: tuple[float, float], grasp: Grasp2D | None = None) -> TrussFeatures:
    return TrussFeatures(px_per_mm=2.0, centers=np.array([com_xy], float), radii=np.array([30.0]),
                         status=status, image_size=(1000, 800), grasp=grasp)


def test_choose_truss_rule():
    clear = Grasp2D(True, np.array([1.0, 1.0]), 0.0, extra={"clear": True})
    blocked = Grasp2D(True, np.array([1.0, 1.0]), 0.0, extra={"clear": False})
    near, far = (500.0, 400.0), (100.0, 100.0)
    # Nearest the image centre when nothing else differs.
    assert choose_truss([_record("ok", far), _record("ok", near)])[0] == 1
    # A detected truss before an incomplete one, even if farther.
    assert choose_truss([_record("no_peduncle", near), _record("ok", far)])[0] == 1
    # A clear grasp before a blocked one, a blocked one before none.
    i, why = choose_truss([_record("ok", near, blocked), _record("ok", far, clear)])
    assert i == 1 and "clear grasp" in why
    assert choose_truss([_record("ok", near, Grasp2D(False)), _record("ok", far, blocked)])[0] == 1
    with pytest.raises(InputError):
        choose_truss([])


def test_near_neutral_colour_photos_are_examined_and_true_greyscale_refused():
    from vinejax.errors import ImageError
    from vinejax.vision.detect import check_image, is_featureless, is_greyscale

    # Empty sheets of paper (grey, white, black) in every light: colour photos whose channels
    # differ by only a few levels. They are no greyscale images: each gives no_truss.
    for k, kind in enumerate(("grey_paper", "white_paper", "black_paper")):
        for i, light in enumerate(("even", "uneven", "corner", "dim")):
            s = generate_scene(7000 + 10 * k + i, background=kind, light=light, n_trusses=0)
            spread = np.abs(np.diff(s.image[::7, ::7].astype(int), axis=2)).max()
            assert spread > 0  # a colour photo, however close to neutral
            f = detect(s.image, s.px_per_mm)
            assert f.status == "no_truss" and not f.trusses, (kind, light, f.status)
    # A dark sheet can come out of the JPEG round trip with R = G = B exactly (chroma quantised
    # away): with nothing in view it is an empty scene, not a greyscale photo.
    s = generate_scene(535020, background="black_paper", light="even", n_trusses=0)
    assert is_greyscale(s.image) and is_featureless(s.image)
    assert detect(s.image, s.px_per_mm).status == "no_truss"
    # A greyscale photo of a truss stored as RGB (R = G = B at every pixel) is refused with a
    # clear error, on every background and in every light (dim: few, weak edges).
    for k, bg in enumerate(("belt", "grey_paper", "white_paper", "black_paper", "crate", "bench")):
        for light in ("even", "dim"):
            s = generate_scene(7100 + k, background=bg, light=light, palette="varied")
            grey = np.repeat(cv2.cvtColor(s.image, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
            assert is_greyscale(grey) and not is_featureless(grey), (bg, light)
            with pytest.raises(ImageError, match=r"greyscale image \(R = G = B\)"):
                detect(grey, s.px_per_mm)
    # One coloured pixel off the quick check's sampling grid makes it a colour image.
    grey[3, 5] = (200, 40, 30)
    assert not is_greyscale(grey) and check_image(grey) is grey


def test_a_lattice_of_tomato_coloured_specks_is_no_truss():
    # A brown-orange floor seen through a wall's grid of holes: tomato-coloured pixels enough for
    # several fruit, but none solid (fruit are discs, the tomato mask's opening removes specks).
    ppm = 1.5
    img = np.zeros((720, 1280, 3), np.uint8)
    img[:] = (20, 150, 160)                                     # green-blue crate plastic
    hole, pitch = int(3 * ppm), int(6 * ppm)                    # 3 mm holes every 6 mm
    for y in range(10, int(60 * ppm), pitch):
        for x in range(10, 1270, pitch):
            img[y:y + hole, x:x + hole] = (190, 95, 40)         # orange-brown floor behind
    noisy = np.clip(img + np.random.default_rng(3).normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    f = detect(noisy, ppm)
    assert f.status == "no_truss" and not f.trusses, f.status
    # The same colour as one solid fruit-sized disc is a truss candidate (not dropped as specks).
    cv2.circle(img, (640, 400), int(25 * ppm), (190, 40, 30), -1)
    g = detect(img, ppm)
    assert g.status != "no_truss" and len(g.radii) == 1, g.status
