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
