"""Two trusses that touch each other: separated by their stems into two trusses, each with its
own tomatoes, or reported as ``several_trusses``; single trusses are neither."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.synth import generate_truss
from vinejax.vision import detect

PX_PER_MM = 1.7


def touching_pair(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Paste a second synthetic truss (its stem and tomato pixels) next to the first, moved
    along a random direction until the two touch (≤ 1 % of its pixels overlap): ``(image,
    tomato centres of the first, of the second)``; None when it would leave the frame."""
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
            return img, a.truth.centers, b.truth.centers + [sx, sy]
    return None


def _own_tomatoes(t, truths, tol_px: float = 8.0) -> bool:
    """Every tomato of truss record ``t`` lies on one source truss's tomatoes."""
    near = [np.linalg.norm(t.centers[:, None] - c[None], axis=2).min(1) < tol_px for c in truths]
    return len(t.radii) > 0 and any(n.all() for n in near)


def test_touching_trusses_are_separated_or_reported():
    pairs = [p for p in (touching_pair(s) for s in range(60)) if p is not None]
    assert len(pairs) >= 25
    separated, flagged, wrong = 0, 0, 0
    for img, ca, cb in pairs:
        f = detect(img, PX_PER_MM)
        if len(f.trusses) == 2 and all(_own_tomatoes(t, (ca, cb)) for t in f.trusses):
            separated += 1
        elif f.status == "several_trusses":
            flagged += 1
        elif f.status == "ok" and not _own_tomatoes(f, (ca, cb)):
            wrong += 1  # one truss confidently reported with the other's tomatoes
    n = len(pairs)
    assert (separated + flagged) / n >= 0.8, f"{separated} separated, {flagged} flagged of {n}"
    assert wrong <= 0.1 * n, f"{wrong}/{n} pairs reported as one truss with both trusses' tomatoes"


@pytest.mark.parametrize("seed", range(200, 215))
def test_single_truss_is_not_reported_as_several(seed):
    t = generate_truss(seed)
    assert detect(t.image, t.px_per_mm).status == "ok"


def test_a_peduncle_cut_in_two_by_the_separation_is_one_truss():
    from vinejax.vision.detect import _peduncles_meet

    t = np.linspace(0, 1, 50)[:, None]
    a = np.array([400.0, 120.0]) + t * np.array([-180.0, 50.0])         # ends at (220, 170)
    b = np.array([212.0, 160.0]) + t * np.array([-150.0, 80.0])         # starts 12.8 px on
    far = np.array([220.0, 330.0]) + t * np.array([-150.0, 80.0])       # a truss lying beside it
    assert _peduncles_meet([a, b], 15.0)
    assert not _peduncles_meet([a, far], 15.0)
    assert not _peduncles_meet([a, b], 10.0)


def test_one_peduncle_along_the_parts_means_one_truss():
    from vinejax.vision.detect import _one_peduncle_along

    t = np.linspace(0, 1, 60)[:, None]
    a = np.array([400.0, 120.0]) + t * np.array([-180.0, 50.0])          # ends at (220, 170)
    b = np.array([200.0, 140.0]) + t * np.array([-150.0, 80.0])          # 36 px on, bent
    whole = np.vstack([a, np.array([[210.0, 150.0]]), b])                 # one path through both
    beside = np.array([220.0, 330.0]) + t * np.array([-150.0, 80.0])     # a truss lying beside
    assert _one_peduncle_along(whole, [a, b], 5.0)
    assert not _one_peduncle_along(a, [a, b], 5.0)                        # only one part's stem
    assert not _one_peduncle_along(whole, [a, beside], 5.0)
    # Along under half of a part's length: that part has a stem of its own.
    half = np.vstack([a, b[:25]])
    assert not _one_peduncle_along(half, [a, b], 5.0)
    assert _one_peduncle_along(np.vstack([a, b[:35]]), [a, b], 5.0)
    assert not _one_peduncle_along(np.zeros((0, 2)), [a, b], 5.0)


def test_scale_from_the_area_weighted_median_radius():
    from vinejax.vision.detect import area_median

    # Three whole fruit of 60 px and five fragments of 20 px: the fruit hold 9/10 of the area.
    assert area_median(np.array([20.0] * 5 + [60.0] * 3)) == 60.0
    assert area_median(np.array([30.0])) == 30.0
    # Equal radii: the plain median.
    assert area_median(np.array([29.0, 30.0, 31.0])) == 30.0
