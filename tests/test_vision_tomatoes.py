"""Tomato detection against synthetic ground truth and a drawn image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.synth import generate_truss
from vinejax.vision import detect
from vinejax.vision.params import VisionParams
from vinejax.vision.tomatoes import detect_tomatoes, disk_fraction, fit_circle


def test_fit_circle_exact():
    t = np.linspace(0, 1.5, 40)
    x, y = 12.0 + 7.0 * np.cos(t), -3.0 + 7.0 * np.sin(t)
    assert fit_circle(x, y) == pytest.approx((12.0, -3.0, 7.0), abs=1e-9)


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


def _rim_support_by_sample(edge_dist, grad, circles, tol, valid):
    """rim_support written out one rim sample at a time."""
    H, W = edge_dist.shape
    t = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    out = []
    for x, y, r in circles:
        ok = seen = 0
        for ux, uy in zip(np.cos(t), np.sin(t)):
            if valid is not None:
                xi, yi = int(np.round(x + r * ux)), int(np.round(y + r * uy))
                if not (0 <= xi < W and 0 <= yi < H and valid[yi, xi] > 0):
                    continue
            seen += 1
            hit = False
            for dr in (-tol, 0.0, tol):
                xi = min(max(int(np.round(x + (r + dr) * ux)), 0), W - 1)
                yi = min(max(int(np.round(y + (r + dr) * uy)), 0), H - 1)
                g1, g2 = grad[0][yi, xi], grad[1][yi, xi]
                hit |= bool(edge_dist[yi, xi] <= tol and -(g1 * ux + g2 * uy) >= 0.7 * np.hypot(g1, g2))
            ok += hit
        out.append(ok / max(seen, 1) if valid is not None else ok / 72)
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
    assert np.allclose(got, _rim_support_by_sample(edge_dist, grad, circles, 1.3, valid), atol=1e-12)
    assert 0 < got.max() <= 1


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
