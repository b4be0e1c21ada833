"""Fruit pressed under their neighbours and fruit cut by the border: the second pass of the
tomato step (:func:`vinejax.vision.tomatoes.hidden_circles`, :func:`retest_odd_sizes`), against
drawn discs and the synthetic generator's ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.evaluate.metrics import match_points
from vinejax.synth import generate_scene
from vinejax.vision import detect
from vinejax.vision.params import VisionParams
from vinejax.vision.tomatoes import detect_tomatoes, hidden_circles, retest_odd_sizes, rim_support

PPM = 2.0


def _discs(shape: tuple[int, int], circles) -> np.ndarray:
    """Flat bright discs with a dark seam on a dark ground, painted in order (later in front)."""
    img = np.full(shape, 20, np.uint8)
    for x, y, r in circles:
        cv2.circle(img, (int(x), int(y)), int(r), 150, -1, cv2.LINE_AA)
        cv2.circle(img, (int(x), int(y)), int(r), 60, 2, cv2.LINE_AA)
    return img


@pytest.mark.parametrize("gap", [88.0, 96.0])
def test_fruit_pressed_under_three_neighbours_is_found_whole(gap):
    # A fruit (r 60 px = 30 mm) under three in front of it, their centres `gap` px from its own:
    # a third to a half of it is hidden and only its top rim is its own.
    back = np.array([220.0, 170.0, 60.0])
    front = np.array([[220.0 - gap, 170.0, 60.0], [220.0 + gap, 170.0, 60.0], [220.0, 170.0 + gap, 60.0]])
    img = _discs((340, 440), [back, *front])
    mask = np.where(img > 100, 255, 0).astype(np.uint8)
    res = detect_tomatoes(img, mask, PPM, VisionParams(), fruit=mask)
    assert len(res.radii) == 4
    truth = np.vstack([back, front])
    d = np.linalg.norm(truth[:, None, :2] - res.centers[None], axis=2)
    k = d.argmin(1)
    assert len(set(k)) == 4 and d.min(1).max() < 3.0
    assert np.abs(res.radii[k] - truth[:, 2]).max() < 3.0
    # The first pass alone fits a small circle into the part of it the others leave.
    old = detect_tomatoes(img, mask, PPM, VisionParams(hidden_pass=False), fruit=mask)
    err = np.hypot(old.centers[:, 0] - back[0], old.centers[:, 1] - back[1]) + np.abs(old.radii - back[2])
    assert err.min() > 15.0


def test_hidden_circles_find_what_the_chosen_leave():
    # Given the three front discs, the fourth is voted for by its own rim and judged on what
    # the others leave of it; given all four, nothing is left.
    back = np.array([220.0, 170.0, 60.0])
    front = np.array([[130.0, 170.0, 60.0], [310.0, 170.0, 60.0], [220.0, 262.0, 60.0]])
    img = cv2.GaussianBlur(_discs((340, 440), [back, *front]), (0, 0), 2.0)
    mask = np.where(img > 100, 255, 0).astype(np.uint8)
    edges = cv2.Canny(img, 20, 40)
    dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))
    p = VisionParams()
    found = hidden_circles(front, edges, grad, dist, mask, mask, PPM, p)
    assert len(found) == 1
    assert np.hypot(*(found[0, :2] - back[:2])) < 4.0 and abs(found[0, 2] - back[2]) < 4.0
    assert len(hidden_circles(np.vstack([front, back]), edges, grad, dist, mask, mask, PPM, p)) == 0


def test_a_fruit_whose_rim_runs_under_a_calyx_is_found():
    # A fruit between two in front of it, its lower rim under a calyx and a pedicel over its top
    # rim (stem class: truss segment, not tomato): of the rim the neighbours leave, only 40 % is
    # the fruit's own edge, under the 50 % the hidden pass asks of a rim; clear of the stem it
    # is nearly all edge. Judged on that part, it is found whole.
    back = np.array([220.0, 170.0, 60.0])
    front = np.array([[112.0, 170.0, 60.0], [328.0, 170.0, 60.0]])
    img = _discs((340, 440), [back, *front])
    stem = np.zeros_like(img)
    for a in [*np.arange(25, 160, 13), 270]:     # sepals along the lower rim; a pedicel at the top
        t = np.deg2rad(a)
        cv2.circle(stem, (int(220 + 60 * np.cos(t)), int(170 + 60 * np.sin(t))), 14, 255, -1)
    img[stem > 0] = 75
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    fruit = np.where(img > 45, 255, 0).astype(np.uint8)
    tomato = cv2.bitwise_and(fruit, cv2.bitwise_not(stem))
    edges = cv2.Canny(img, 20, 40)
    dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))
    p = VisionParams()
    seen = np.full(img.shape, 255, np.uint8)
    for x, y, r in front:
        cv2.circle(seen, (int(x), int(y)), int(r), 0, -1)
    assert rim_support(dist, grad, back[None], PPM, seen)[0] < p.hidden_rim_support
    found = hidden_circles(front, edges, grad, dist, tomato, fruit, PPM, p)
    assert len(found) == 1
    assert np.hypot(*(found[0, :2] - back[:2])) < 3.0 and abs(found[0, 2] - back[2]) < 3.0


def test_retest_odd_sizes_keeps_a_real_fruit_and_replaces_a_spanning_circle():
    circles = np.array([[100.0, 100.0, 40.0], [200.0, 100.0, 41.0], [300.0, 100.0, 39.0], [150.0, 220.0, 60.0]])
    # A real large fruit: without it, its own rim votes for it again.
    same = retest_odd_sizes(circles, lambda kept: circles[3:4])
    assert same.shape == (4, 3) and np.array_equal(same[-1], circles[3])
    # A circle over two fruit: the two found in its disk take its place.
    two = np.array([[125.0, 215.0, 40.0], [180.0, 230.0, 40.0]])
    split = retest_odd_sizes(circles, lambda kept: two)
    assert len(split) == 5 and not any(np.array_equal(c, circles[3]) for c in split)
    # A small circle between neighbours gives way to a larger one found around it; a smaller
    # one found does not replace it.
    small = np.vstack([circles[:3], [[150.0, 180.0, 24.0]]])
    grown = retest_odd_sizes(small, lambda kept: np.array([[150.0, 190.0, 40.0]]))
    assert np.array_equal(grown[-1], [150.0, 190.0, 40.0])
    kept = retest_odd_sizes(small, lambda kept: np.array([[150.0, 180.0, 20.0]]))
    assert np.array_equal(kept[-1], small[-1])


def _scenes(arrangement: dict, seeds: range):
    return [generate_scene(s, background=b, light=lt, palette="varied", **arrangement)
            for s, b, lt in zip(seeds, ("bench", "grey_paper", "crate", "belt", "white_paper", "black_paper") * 9,
                                ("even", "uneven", "corner", "dim") * 14)]


def _recall(scenes, params: dict | None = None) -> tuple[int, int, int]:
    """Tomato TP, FP, FN over ``scenes`` (15 mm matching, every truss's tomatoes together)."""
    tp = fp = fn = 0
    for sc in scenes:
        f = detect(sc.image, sc.px_per_mm, params=params)
        found = f.trusses or [f]
        pred = np.concatenate([np.asarray(t.centers, float).reshape(-1, 2) for t in found])
        truth = np.concatenate([t.centers for t in sc.trusses])
        m = match_points(pred / sc.px_per_mm, truth / sc.px_per_mm, 15.0)
        tp, fp, fn = tp + m.tp, fp + m.fp, fn + m.fn
    return tp, fp, fn


@pytest.mark.slow
def test_tight_clusters_recall_and_no_more_false_fruit():
    # Tight clusters (fruit pressed together) of seeds outside the benchmark's: the second
    # pass finds fruit the first misses, at most one false fruit for every two it finds.
    # (It used to add none here; since the wooden bench's circle channel makes the first pass
    # find more, the second pass finds 3 and adds 1 on this set, a 15 mm circle in what a
    # first-pass circle straddling two fruit leaves. The fruit-edge rim test, fruit_edge_gap_mm,
    # a net gain on the varied set, costs one here: on seed 700004 (white paper) a circle lands
    # 17 mm from its fruit, one false and one missed: 147 / 4 / 4, against 148 / 3 / 3 without.)
    scenes = _scenes({"tight": True}, range(700_000, 700_024))
    tp, fp, fn = _recall(scenes)
    tp0, fp0, fn0 = _recall(scenes, {"hidden_pass": False})
    assert tp + fn == tp0 + fn0 >= 150
    assert fn < fn0 and fp - fp0 <= (fn0 - fn) / 2
    assert tp / (tp + fn) >= 0.97 and fp / max(tp + fp, 1) <= 0.03


def _inside_share(c: np.ndarray, r: float, shape: tuple[int, ...]) -> float:
    """Share of the disk (centre ``c`` (2,), radius ``r`` px) inside an image of ``shape``."""
    yy, xx = np.mgrid[-1:1:101j, -1:1:101j]
    disk = xx * xx + yy * yy <= 1
    x, y = c[0] + r * xx[disk], c[1] + r * yy[disk]
    return float(np.mean((x >= 0) & (x < shape[1]) & (y >= 0) & (y < shape[0])))


def test_border_cut_fruit_are_found_whole_and_flagged():
    # Trusses cut by the image border: the true fruit cut by it are found within 10 mm of their
    # whole centre (which may lie beyond the border), and those missing 5 % or more of their
    # disk are flagged truncated.
    found = cut_total = flagged = clearly_cut = 0
    for s in range(710_000, 710_012):
        sc = generate_scene(s, border=True, background=("belt", "grey_paper", "crate")[s % 3], palette="varied")
        f = detect(sc.image, sc.px_per_mm)
        trusses = f.trusses or [f]
        pred = np.concatenate([np.asarray(t.centers, float).reshape(-1, 2) for t in trusses])
        trunc = np.concatenate([np.asarray(t.truncated, bool).reshape(-1) for t in trusses])
        for t, cut in zip(sc.trusses, sc.truncated):
            cut = np.asarray(cut, bool)
            for c, r in zip(t.centers[cut], t.radii[cut]):
                cut_total += 1
                d = np.hypot(*(pred - c).T) / sc.px_per_mm
                if not len(d) or d.min() > 10.0:
                    continue
                found += 1
                if _inside_share(c, r, sc.image.shape) <= 0.95:
                    clearly_cut += 1
                    flagged += bool(trunc[np.argmin(d)])
    assert cut_total >= 12 and clearly_cut >= 8
    assert found >= 0.85 * cut_total, f"{found}/{cut_total} border-cut fruit found"
    assert flagged == clearly_cut, f"{flagged}/{clearly_cut} found fruit cut by 5 % or more flagged"


def _found(scene, params=None) -> tuple[int, int, int]:
    """Tomato TP / FP / FN of ``detect`` on a synthetic scene (every truss; 15 mm)."""
    f = detect(scene.image, scene.px_per_mm, params=params)
    pred = np.concatenate([np.asarray(t.centers, float).reshape(-1, 2) for t in (f.trusses or [f])])
    m = match_points(pred / scene.px_per_mm, scene.truth.centers / scene.px_per_mm, 15.0)
    return m.tp, m.fp, m.fn


def test_fruit_darker_than_the_neighbours_they_touch_are_found_on_a_bench():
    # Tight fruit cut by the border on a wooden bench in uneven light: the shaded and orange
    # fruit touch brighter ones, and the edges between them point out of their rims. With
    # those edges counted either way (fruit_edge_gap_mm) every fruit is found. (Counted inward
    # only, the hidden pass's rim test clear of the calyxes finds them too; the either-way count
    # is checked against a sample-by-sample reference in test_vision_tomatoes.)
    scene = generate_scene(552008, width=1280, height=720, background="bench", light="uneven",
                           palette="varied", border=True, tight=True)
    assert len(scene.truth.radii) == 9
    assert _found(scene) == (9, 0, 0)


def test_a_circle_spanning_several_fruit_gives_way_to_them():
    # Ten tight fruit on a bench: one circle twice the fruit size runs along the outer rims of
    # four of them, whose centres lie at or just beyond its rim. Retested, the fruit found in
    # its place that it keeps out (closer than choose_circles' spacing) replace it.
    scene = generate_scene(551017, width=1280, height=720, background="bench", light="corner",
                           palette="varied", tight=True)
    f = detect(scene.image, scene.px_per_mm)
    radii = np.concatenate([np.asarray(t.radii, float) for t in (f.trusses or [f])])
    assert radii.max() < 1.4 * np.median(scene.truth.radii)
    tp, fp, fn = _found(scene)
    assert fp == 0 and tp >= 8


@pytest.mark.parametrize("kwargs", [
    dict(seed=950013, background="bench", light="corner", border=True),
    dict(seed=950042, background="bench", light="dim", tight=True),
])
def test_a_fruit_pressed_between_its_neighbours_is_found_in_the_gap_they_leave(kwargs, monkeypatch):
    # A fruit among its neighbours, its rim along theirs and under its calyx, gives the hidden
    # pass's vote too few edges of its own: it is found in the gap the accepted circles leave
    # in the truss segment, and without that search it is missed.
    kwargs = dict(kwargs)                       # (the parameter set is pytest's: not changed)
    seed = kwargs.pop("seed")
    scene = generate_scene(seed, width=1280, height=720, palette="varied", **kwargs)
    n = len(scene.truth.radii)
    assert _found(scene) == (n, 0, 0)
    import vinejax.vision.tomatoes as tomatoes

    monkeypatch.setattr(tomatoes, "_GAP_DEPTH", np.inf)
    tp, fp, fn = _found(scene)
    assert fn >= 1
