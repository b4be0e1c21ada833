"""Tomato detection against synthetic ground truth and a drawn image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from reference_tomatoes import rim_support_by_sample

from vinejax.synth import generate_truss
from vinejax.vision import detect
from vinejax.vision.params import VisionParams
from vinejax.vision.tomatoes import detect_tomatoes, disk_fraction, fit_circle, outline_candidates


def test_fit_circle_exact():
    t = np.linspace(0, 1.5, 40)
    x, y = 12.0 + 7.0 * np.cos(t), -3.0 + 7.0 * np.sin(t)
    assert fit_circle(x, y) == pytest.approx((12.0, -3.0, 7.0), abs=1e-9)


def test_fit_circle_is_numpys_least_squares():
    # LAPACK's gelsd called directly: the values of np.linalg.lstsq's solve of the same system,
    # on noisy arcs of integer and float points, a collinear and a one-point set, and 1-2 points
    rng = np.random.default_rng(11)
    for k in range(300):
        m = int(rng.integers(1, 300)) if k > 3 else k + 1
        t = rng.uniform(0.0, rng.uniform(0.5, 2 * np.pi), m)
        x = rng.uniform(0, 500) + 40.0 * np.cos(t) + rng.normal(size=m)
        y = rng.uniform(0, 500) + 40.0 * np.sin(t) + rng.normal(size=m)
        if k % 2:
            x, y = np.round(x), np.round(y)
        if k % 50 == 7:
            y[:] = 3.0
        if k % 50 == 9:
            x[:], y[:] = x[0], y[0]
        A = np.stack([x, y, np.ones(m)], axis=1)
        sol = np.linalg.lstsq(A, x * x + y * y, rcond=None)[0]
        cx, cy = sol[0] / 2, sol[1] / 2
        ref = (float(cx), float(cy), float(np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))))
        got = fit_circle(x, y)
        # (bit for bit where NumPy and SciPy share their LAPACK build, as on the CI machine)
        assert np.allclose(got, ref, rtol=1e-12, atol=1e-9, equal_nan=True), (k, got, ref)


def test_disk_fraction_half_plane():
    m = np.zeros((200, 200), np.uint8)
    m[:, 100:] = 255
    f = disk_fraction(m, np.array([[100.0, 100.0, 40.0], [160.0, 100.0, 20.0]]), stride=1)
    assert f[0] == pytest.approx(0.5, abs=0.03) and f[1] == pytest.approx(1.0)


def test_drawn_touching_circles():
    # Three touching "tomatoes" (bright discs with a dark seam) on a dark background.
    ppm = 1.5
    img = np.full((300, 400), 20, np.uint8)
    truth = np.array([[120.0, 150.0, 45.0], [210.0, 150.0, 45.0], [165.0, 228.0, 45.0]])
    for x, y, r in truth:
        cv2.circle(img, (int(x), int(y)), int(r), 150, -1, cv2.LINE_AA)
        cv2.circle(img, (int(x), int(y)), int(r), 60, 2, cv2.LINE_AA)
    mask = np.where(img > 100, 255, 0).astype(np.uint8)
    res = detect_tomatoes(img, mask, ppm, VisionParams())
    assert len(res.radii) == 3
    d = np.linalg.norm(truth[:, None, :2] - res.centers[None], axis=2)
    assert d.min(1).max() < 3.0
    assert np.abs(np.sort(res.radii) - 45.0).max() < 3.0


@pytest.mark.parametrize("seed", [10004, 10012, 10017])
def test_synthetic_tomatoes(seed):
    truss = generate_truss(seed)
    f = detect(truss.image, truss.px_per_mm)
    T = truss.truth
    assert len(f.radii) == len(T.radii)
    d = np.linalg.norm(T.centers[:, None] - f.centers[None], axis=2) / truss.px_per_mm
    assert d.min(1).max() < 15.0  # the paper's matching threshold, mm
    assert d.min(1).mean() < 2.0
    j = d.argmin(1)
    assert np.abs(f.radii[j] - T.radii).mean() / truss.px_per_mm < 2.5
    assert np.linalg.norm(f.com - T.com) / truss.px_per_mm < 3.0


def _disk_fraction_by_pixel(mask, circles, stride, valid):
    """disk_fraction written out one grid point at a time."""
    H, W = mask.shape
    out = []
    for x, y, r in circles:
        n = hit = 0
        for gy in range(int(np.floor(y - r)), int(np.ceil(y + r)) + 1, stride):
            for gx in range(int(np.floor(x - r)), int(np.ceil(x + r)) + 1, stride):
                if (gx - x) ** 2 + (gy - y) ** 2 > r * r:
                    continue
                inside = 0 <= gx < W and 0 <= gy < H
                if valid is not None and not (inside and valid[gy, gx] > 0):
                    continue
                n += 1
                hit += inside and mask[gy, gx] > 0
        out.append(hit / max(n, 1))
    return np.array(out)


@pytest.mark.parametrize("seed", range(4))
def test_disk_fraction_and_rim_support_match_a_per_sample_count(seed):
    from vinejax.vision.tomatoes import rim_support

    rng = np.random.default_rng(seed)
    H, W = 90, 130
    img = cv2.GaussianBlur(rng.integers(0, 255, (H, W)).astype(np.uint8), (0, 0), 2)
    mask = np.where(img > 128, 255, 0).astype(np.uint8)
    valid = None if seed % 2 else np.where(rng.random((H, W)) < 0.9, 255, 0).astype(np.uint8)
    circles = np.c_[rng.uniform(-10, W + 10, 40), rng.uniform(-10, H + 10, 40), rng.uniform(2, 30, 40)]
    for stride in (1, 2):
        assert np.array_equal(disk_fraction(mask, circles, stride, valid),
                              _disk_fraction_by_pixel(mask, circles, stride, valid))
    edges = cv2.Canny(img, 10, 30)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))
    got = rim_support(edge_dist, grad, circles, 1.3, valid)
    assert np.allclose(got, rim_support_by_sample(edge_dist, grad, circles, 1.3, valid), atol=1e-12)
    assert 0 < got.max() <= 1
    # Edges between two fruit count with either sign (the tomato segment on both sides).
    from vinejax.vision.tomatoes import FruitEdges

    tomato = np.where(cv2.GaussianBlur(img, (0, 0), 3) > 120, 255, 0).astype(np.uint8)
    both = rim_support(edge_dist, grad, circles, 1.3, valid,
                       fruit_edges=FruitEdges.of(edge_dist, grad, 1.3, tomato, 2.5))
    assert np.allclose(both, rim_support_by_sample(edge_dist, grad, circles, 1.3, valid, tomato, 2.5), atol=1e-12)
    assert (both >= got).all() and (both > got).any()


def test_refine_circles_uses_only_its_own_rim():
    """Edge pixels far from a circle (another fruit's rim, clutter) do not change its refit:
    the refit with them equals the refit on its own ring alone."""
    from vinejax.vision.tomatoes import refine_circles

    rng = np.random.default_rng(3)
    th = rng.uniform(0, 2 * np.pi, 400)
    rr = 30 + rng.normal(0, 1.0, 400)
    ring = np.c_[100 + rr * np.cos(th), 80 + rr * np.sin(th)].round()
    d = ring - [100, 80]
    dirs = -d / np.linalg.norm(d, axis=1)[:, None]
    far = np.c_[rng.uniform(200, 400, 300), rng.uniform(0, 300, 300)]
    far_dirs = rng.normal(size=(300, 2))
    far_dirs /= np.linalg.norm(far_dirs, axis=1)[:, None]
    start = np.array([[102.0, 78.0, 28.0]])
    alone = refine_circles(start, ring, dirs)
    both = refine_circles(start, np.vstack([far[:150], ring, far[150:]]),
                          np.vstack([far_dirs[:150], dirs, far_dirs[150:]]))
    assert np.array_equal(alone, both)
    assert alone[0] == pytest.approx([100, 80, 30], abs=0.5)


def _disc_image(shape, circles, seam=True):
    """A grey image of bright discs (drawn in order, later ones on top) with a dark rim line."""
    img = np.full(shape, 20, np.uint8)
    for x, y, r in circles:
        cv2.circle(img, (int(x), int(y)), int(r), 150, -1, cv2.LINE_AA)
        if seam:
            cv2.circle(img, (int(x), int(y)), int(r), 60, 2, cv2.LINE_AA)
    return img


def test_outline_candidates_give_hidden_and_border_cut_fruit_whole():
    # A whole disc, one half hidden under it, and one cut by the photo's border (x >= 300 lies
    # beyond it) with its centre outside the photo: each outline arc gives its whole circle.
    ppm = 1.5
    truth = np.array([[110.0, 150.0, 45.0], [175.0, 150.0, 45.0], [310.0, 120.0, 45.0]])
    mask = np.zeros((300, 420), np.uint8)
    for x, y, r in truth[[1, 0, 2]]:
        cv2.circle(mask, (int(x), int(y)), int(r), 255, -1)
    valid = np.zeros_like(mask)
    valid[:, :300] = 255
    mask[valid == 0] = 0
    cand = outline_candidates(mask, ppm, VisionParams(), valid)
    for x, y, r in truth:
        err = np.hypot(cand[:, 0] - x, cand[:, 1] - y) + np.abs(cand[:, 2] - r)
        assert err.min() < 3.0, (x, y, r, cand)


def test_fruit_whose_colour_the_calyx_hides_is_found_by_its_rim():
    # Three touching fruit; the middle one is mostly hidden under a large calyx (stem colour):
    # 30 % of its disk is tomato-coloured, the truss segment covers it all, its rim is clear.
    ppm = 1.5
    truth = np.array([[110.0, 150.0, 42.0], [195.0, 150.0, 42.0], [280.0, 150.0, 42.0]])
    img = _disc_image((300, 400), truth)
    fruit = np.where(img > 100, 255, 0).astype(np.uint8)
    tomato = fruit.copy()
    x, y, r = truth[1]
    for a in np.linspace(0, np.pi, 5, endpoint=False):   # a five-sepal star over the centre
        dx, dy = 0.95 * r * np.cos(a), 0.95 * r * np.sin(a)
        cv2.line(tomato, (int(x - dx), int(y - dy)), (int(x + dx), int(y + dy)), 0, 10)
    cv2.circle(tomato, (int(x), int(y)), int(0.45 * r), 0, -1)
    share = disk_fraction(tomato, truth[1:2], stride=1)[0]
    assert 0.15 < share < 0.5          # the paper's filter (half the disk on tomato) fails
    res = detect_tomatoes(img, tomato, ppm, VisionParams(), fruit=fruit)
    assert len(res.radii) == 3
    d = np.linalg.norm(truth[:, None, :2] - res.centers[None], axis=2)
    assert d.min(1).max() < 3.0 and np.abs(np.sort(res.radii) - 42.0).max() < 3.0
    # Without the truss segment the hidden fruit is lost (the filter is the paper's).
    assert len(detect_tomatoes(img, tomato, ppm, VisionParams()).radii) == 2


def test_stem_between_fruit_is_no_fruit():
    # Four fruit around a thick stem crossing (truss segment, not tomato): no fifth circle on it.
    ppm = 1.5
    truth = np.array([[130.0, 100.0, 40.0], [230.0, 100.0, 40.0], [130.0, 200.0, 40.0], [230.0, 200.0, 40.0]])
    img = _disc_image((300, 360), truth)
    tomato = np.where(img > 100, 255, 0).astype(np.uint8)
    fruit = tomato.copy()
    cv2.line(fruit, (120, 150), (240, 150), 255, 18)
    cv2.line(fruit, (180, 90), (180, 210), 255, 18)
    img[(fruit > 0) & (tomato == 0)] = 45                 # the stem: darker than the fruit
    res = detect_tomatoes(img, tomato, ppm, VisionParams(), fruit=fruit)
    assert len(res.radii) == 4
    d = np.linalg.norm(truth[:, None, :2] - res.centers[None], axis=2)
    assert d.min(1).max() < 3.0


def test_fruit_cut_by_the_border_is_whole_and_truncated():
    # The photo ends at x = 300 (the crop goes on, mirrored, as detect's crop does): a fruit
    # whose centre lies 4 px beyond the border keeps its whole centre and radius, flagged.
    ppm = 1.5
    truth = np.array([[150.0, 150.0, 45.0], [304.0, 150.0, 45.0]])
    img = _disc_image((300, 420), truth)
    img[:, 300:] = img[:, 299:179:-1]
    valid = np.zeros(img.shape, np.uint8)
    valid[:, :300] = 255
    mask = np.where((img > 100) & (valid > 0), 255, 0).astype(np.uint8)
    res = detect_tomatoes(img, mask, ppm, VisionParams(), valid, fruit=mask)
    assert len(res.radii) == 2
    k = np.argsort(res.centers[:, 0])
    assert np.abs(res.centers[k] - truth[:, :2]).max() < 3.0
    assert np.abs(res.radii[k] - 45.0).max() < 3.0
    assert res.truncated[k].tolist() == [False, True]
