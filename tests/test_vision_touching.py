"""Two trusses that touch each other: reported as ``several_trusses``, single trusses are not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.synth import generate_truss
from vinejax.vision import detect

PX_PER_MM = 1.7


def touching_pair(seed: int) -> np.ndarray | None:
    """Paste a second synthetic truss (its stem and tomato pixels) next to the first, moved
    along a random direction until the two touch (≤ 1 % of its pixels overlap); None when it
    would leave the frame."""
    a = generate_truss(seed, px_per_mm=PX_PER_MM)
    b = generate_truss(seed + 50_000, px_per_mm=PX_PER_MM)
    ma, mb = a.stem_mask | a.tomato_mask, b.stem_mask | b.tomato_mask
    h, w = ma.shape
    ys, xs = np.nonzero(mb)
    ang = np.random.default_rng(seed).uniform(0, 2 * np.pi)
    u = np.array([np.sin(ang), np.cos(ang)])
    ca, cb = np.argwhere(ma).mean(0), np.argwhere(mb).mean(0)
    for d in np.arange(0, 900, 4):
        sy, sx = np.round(ca + d * u - cb).astype(int)
        yy, xx = ys + sy, xs + sx
        inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
        if inside.mean() < 0.95:
            return None
        if ma[yy[inside], xx[inside]].sum() <= 0.01 * len(ys):
            M = np.float32([[1, 0, sx], [0, 1, sy]])
            moved = cv2.warpAffine(b.image, M, (w, h))
            mask = cv2.warpAffine(mb.astype(np.uint8), M, (w, h)) > 0
            img = a.image.copy()
            img[mask] = moved[mask]
            return img
    return None


def test_touching_trusses_are_reported():
    pairs = [img for img in (touching_pair(s) for s in range(60)) if img is not None]
    assert len(pairs) >= 25
    flagged = [detect(img, PX_PER_MM).status == "several_trusses" for img in pairs]
    assert np.mean(flagged) >= 0.8, f"{sum(flagged)}/{len(flagged)} touching pairs reported"


@pytest.mark.parametrize("seed", range(200, 215))
def test_single_truss_is_not_reported_as_several(seed):
    t = generate_truss(seed)
    assert detect(t.image, t.px_per_mm).status == "ok"
