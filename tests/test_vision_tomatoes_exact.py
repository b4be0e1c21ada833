"""The vectorised parts of the tomato step against straightforward one-at-a-time references:
disk counts (:class:`~vinejax.vision.tomatoes.DiskRows`), the inward-edge table
(:class:`~vinejax.vision.tomatoes.RimLookup`), :func:`~vinejax.vision.tomatoes.best_radius`,
:func:`~vinejax.vision.tomatoes.choose_circles` and the vote grid of
:func:`~vinejax.vision.tomatoes.hidden_circles`. Each must give the reference's numbers
exactly (the same circles), on random circles with centres on the Hough lattice (quarter
pixels) and half-pixel radii, where rounding ties are common."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from reference_tomatoes import rim_support_by_sample

from vinejax.vision.params import VisionParams
from vinejax.vision.tomatoes import (
    DiskRows,
    RimLookup,
    _best_vote_cell,
    best_radius,
    choose_circles,
    disk_fraction,
    edge_padded,
    radius_support,
    rim_support,
)

T72 = np.linspace(0, 2 * np.pi, 72, endpoint=False)


def _image(rng, H, W):
    img = cv2.GaussianBlur(rng.integers(0, 255, (H, W)).astype(np.uint8), (0, 0), 2)
    img[: H // 5, : W // 5] = 90                          # a flat patch: zero gradients
    mask = np.where(img > 128, 255, 0).astype(np.uint8)
    edges = cv2.Canny(img, 10, 30)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))
    return img, mask, edge_dist, grad


def _circles(rng, n, H, W, rmax):
    c = np.c_[rng.uniform(-10, W + 10, n), rng.uniform(-10, H + 10, n), rng.uniform(2, rmax, n)]
    c[::2, :2] = np.round(c[::2, :2] * 4) / 4             # the gradient Hough's lattice
    c[::3, 2] = np.round(c[::3, 2] * 2) / 2
    return c


def _disk_by_point(mask, circles, stride, valid):
    """disk_fraction one grid point at a time, and each disk's in-image points in row order."""
    H, W = mask.shape
    frac, pts = [], []
    for x, y, r in circles:
        n = hit = 0
        mine = []
        for gy in range(int(np.floor(y - r)), int(np.ceil(y + r)) + 1, stride):
            for gx in range(int(np.floor(x - r)), int(np.ceil(x + r)) + 1, stride):
                if (gx - x) ** 2 + (gy - y) ** 2 > r * r:
                    continue
                inside = 0 <= gx < W and 0 <= gy < H
                if inside:
                    mine.append(gy * W + gx)
                if valid is not None and not (inside and valid[gy, gx] > 0):
                    continue
                n += 1
                hit += inside and mask[gy, gx] > 0
        frac.append(hit / max(n, 1))
        pts.append(np.array(mine, int))
    return np.array(frac), pts


def _rim_by_sample(edge_dist, grad, x, y, r, tol, valid):
    """rim_support of one circle, one rim sample at a time."""
    return float(rim_support_by_sample(edge_dist, grad, [(x, y, r)], tol, valid)[0])


@pytest.mark.parametrize("seed", range(3))
def test_disk_rows_match_a_per_point_count(seed):
    rng = np.random.default_rng(seed)
    H, W = 70, 110
    _, mask, _, _ = _image(rng, H, W)
    valid = np.where(rng.random((H, W)) < 0.9, 255, 0).astype(np.uint8)
    circles = _circles(rng, 30, H, W, 35)
    for stride in (1, 2, 3):
        rows = DiskRows(circles, stride, mask.shape)
        for v in (None, valid):
            ref, pts = _disk_by_point(mask, circles, stride, v)
            assert np.array_equal(rows.fraction(mask, v), ref)
            assert np.array_equal(rows.fraction_by_points(mask, v), ref)
            assert np.array_equal(disk_fraction(mask, circles, stride, v), ref)
        for i in range(len(circles)):
            assert np.array_equal(rows.points(i), pts[i])


def test_rim_lookup_matches_the_per_sample_test():
    rng = np.random.default_rng(5)
    _, _, edge_dist, grad = _image(rng, 80, 120)
    tol = 1.3
    lk = RimLookup(edge_dist, grad, tol)
    near = np.flatnonzero(edge_dist.reshape(-1) <= tol)
    g1, g2 = grad[0].reshape(-1)[near], grad[1].reshape(-1)[near]
    assert ((g1 == 0) & (g2 == 0)).any()                  # the flat patch is tested too
    for j, (ux, uy) in enumerate(zip(np.cos(T72), np.sin(T72))):
        want = -(g1 * ux + g2 * uy) >= 0.7 * np.hypot(g1, g2)
        got = lk.table[lk.framed(0)[near] + j]
        assert np.array_equal(got, want)
    far = np.flatnonzero(edge_dist.reshape(-1) > tol)
    assert not lk.table[lk.framed(0)[far][:, None] + np.arange(72)].any()
    # the opposite look-up is the outward test: the per-sample test of the negated gradient
    out = lk.opposite()
    for j, (ux, uy) in enumerate(zip(np.cos(T72), np.sin(T72))):
        want = (g1 * ux + g2 * uy) >= 0.7 * np.hypot(g1, g2)
        assert np.array_equal(out.table[out.framed(0)[near] + j], want)
    assert not out.table[out.framed(0)[far][:, None] + np.arange(72)].any()


def test_edge_padded_is_numpys_edge_pad():
    rng = np.random.default_rng(6)
    for dtype in (np.int32, np.int64, np.uint8):
        for shape, m in [((1, 1), 3), ((7, 5), 1), ((40, 90), 37), ((3, 200), 150)]:
            a = rng.integers(0, 100, shape).astype(dtype)
            got = edge_padded(a, m)
            assert got.dtype == a.dtype and np.array_equal(got, np.pad(a, m, mode="edge"))


@pytest.mark.parametrize("with_valid", [False, True])
def test_best_radius_and_rim_support_match_per_circle_references(with_valid):
    rng = np.random.default_rng(7)
    H, W = 90, 130
    _, _, edge_dist, grad = _image(rng, H, W)
    valid = np.where(rng.random((H, W)) < 0.9, 255, 0).astype(np.uint8) if with_valid else None
    p = VisionParams(radius_min_mm=10.0, radius_max_mm=16.0)
    ppm = 1.5
    # Centres on the quarter-pixel lattice, many sharing a fractional part (and one alone),
    # radii 15, 16, ... and rims at +-1.5: rounding ties at many rim angles.
    cand = np.c_[np.round(rng.uniform(-5, W + 5, (15, 2)) * 4) / 4, np.zeros(15)]
    cand[-1, :2] += [0.1, 0.3]
    radii = np.arange(p.radius_min_mm * ppm, p.radius_max_mm * ppm + 1.0, 1.0)
    sup = np.array([[_rim_by_sample(edge_dist, grad, x, y, r, ppm, valid) for r in radii] for x, y, _ in cand])
    assert np.array_equal(radius_support(cand, radii, RimLookup(edge_dist, grad, ppm), valid), sup)
    want = radii[np.argmax(sup * radii ** p.score_radius_power, axis=1)]
    got = best_radius(cand, edge_dist, grad, ppm, p, valid)
    assert np.array_equal(got[:, :2], cand[:, :2]) and np.array_equal(got[:, 2], want)
    circles = np.c_[cand[:, :2], want]
    ref = [_rim_by_sample(edge_dist, grad, x, y, r, ppm, valid) for x, y, r in circles]
    assert np.array_equal(rim_support(edge_dist, grad, circles, ppm, valid), ref)


def _choose_reference(cand, tomato, edge_dist, grad, ppm, p, valid, fruit, inside):
    """choose_circles written out one candidate (and one grid point) at a time."""
    def frac(mask, c, v):
        return _disk_by_point(mask, c[None], 2, v)[0][0]
    on_tomato = np.array([frac(tomato, c, valid) for c in cand])
    on_mask = np.array([frac(fruit, c, valid) for c in cand])
    support = np.array([_rim_by_sample(edge_dist, grad, *c, ppm, valid) for c in cand])
    seen = np.array([frac(valid if inside is None else inside, c, None) for c in cand]) \
        if valid is not None else np.ones(len(cand))
    score = support * cand[:, 2] ** p.score_radius_power * np.sqrt(seen)
    free_t, free_f = tomato.copy(), fruit.copy()
    chosen: list[int] = []
    for i in np.argsort(-score):
        need = p.min_rim_support if on_tomato[i] >= p.min_overlap else \
            p.hidden_rim_support if on_tomato[i] >= p.min_tomato_share else np.inf
        if on_mask[i] < p.min_overlap or support[i] < need or seen[i] < p.min_seen:
            continue
        x, y, r = cand[i]
        if any(np.hypot(x - cand[j, 0], y - cand[j, 1]) < 0.7 * (r + cand[j, 2]) for j in chosen):
            continue
        if frac(free_t, cand[i], valid) < p.min_overlap * on_tomato[i] or frac(free_f, cand[i], valid) < p.min_overlap:
            continue
        chosen.append(int(i))
        for m in (free_t, free_f):
            cv2.circle(m, (int(round(x)), int(round(y))), int(round(r)), 0, -1)
    return np.array(chosen, int)


@pytest.mark.parametrize("with_valid", [False, True])
def test_choose_circles_matches_a_one_at_a_time_reference(with_valid):
    # Overlapping bright discs, their Hough-like candidates jittered on the lattice.
    rng = np.random.default_rng(11)
    H, W = 120, 170
    truth = np.array([[50.0, 50.0, 22.0], [92.0, 55.0, 22.0], [70.0, 90.0, 20.0], [130.0, 80.0, 24.0]])
    img = np.full((H, W), 20, np.uint8)
    for x, y, r in truth:
        cv2.circle(img, (int(x), int(y)), int(r), 150, -1, cv2.LINE_AA)
        cv2.circle(img, (int(x), int(y)), int(r), 60, 2, cv2.LINE_AA)
    tomato = np.where(img > 100, 255, 0).astype(np.uint8)
    fruit = tomato.copy()
    tomato[40:60, 85:100] = 0                           # a calyx over one fruit
    edges = cv2.Canny(img, 20, 40)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(img, cv2.CV_32F, 1, 0), cv2.Sobel(img, cv2.CV_32F, 0, 1))
    cand = np.repeat(truth, 6, axis=0) + np.c_[rng.normal(0, 3, (24, 2)), rng.normal(0, 4, 24)]
    cand[:, :2] = np.round(cand[:, :2] * 4) / 4
    valid = inside = None
    if with_valid:
        inside = np.zeros((H, W), np.uint8)
        inside[:, :150] = 255
        valid = cv2.erode(inside, np.ones((5, 5), np.uint8))
    p, ppm = VisionParams(), 1.5
    got = choose_circles(cand, tomato, edge_dist, grad, ppm, p, valid, fruit, inside)
    want = _choose_reference(cand, tomato, edge_dist, grad, ppm, p, valid, fruit, inside)
    assert len(want) >= 3 and np.array_equal(got, want)


def _vote_cell_reference(ix, iy, ir, shape, r_acc, power):
    """The dense vote grid of hidden_circles, smoothed by shifted sums, and its argmax."""
    R, ny, nx = shape
    acc = np.bincount((ir * ny + iy) * nx + ix, minlength=R * ny * nx).reshape(R, ny, nx).astype(np.float32)
    acc = acc[:-2] + acc[1:-1] + acc[2:]
    for axis in (1, 2):
        a = acc.copy()
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[axis], hi[axis] = slice(1, None), slice(None, -1)
        a[tuple(lo)] += acc[tuple(hi)]
        a[tuple(hi)] += acc[tuple(lo)]
        acc = a
    frac = acc / (3 * 2 * np.pi * r_acc[:, None, None])
    j, jy, jx = np.unravel_index(np.argmax(frac * r_acc[:, None, None] ** power), frac.shape)
    return None if frac[j, jy, jx] < 0.1 else (int(j), int(jy), int(jx))


@pytest.mark.parametrize("seed", range(4))
def test_best_vote_cell_matches_the_dense_argmax(seed):
    rng = np.random.default_rng(seed)
    R, ny, nx = 9, 23, 31
    r_acc = np.arange(1, R - 1) * 2.0 + 10
    n = 40 if seed == 3 else 3000                       # seed 3: too few votes (None)
    # Votes bunched around a few cells (ties between cells and radii are common).
    k = rng.integers(0, 4, n)
    ix = np.clip(rng.integers(0, nx, 4)[k] + rng.integers(-2, 3, n), 0, nx - 1)
    iy = np.clip(rng.integers(0, ny, 4)[k] + rng.integers(-2, 3, n), 0, ny - 1)
    ir = np.clip(rng.integers(0, R, 4)[k] + rng.integers(-1, 2, n), 0, R - 1)
    want = _vote_cell_reference(ix, iy, ir, (R, ny, nx), r_acc, 0.5)
    assert _best_vote_cell(ix, iy, ir, (R, ny, nx), r_acc, 0.5) == want
    assert (want is None) == (seed == 3)


@pytest.mark.parametrize("seed", range(3))
def test_refine_circles_matches_a_one_circle_at_a_time_reference(seed):
    """The refit of all circles at once (pixel windows per row, then one fit per circle) equals
    the refit of each circle alone over every edge pixel: on integer edge pixels in raster
    order, and on pixels out of order or off the integer grid (the other windows)."""
    from reference_tomatoes import refine_circles_by_circle

    from vinejax.vision.tomatoes import _nonzero, refine_circles

    rng = np.random.default_rng(seed)
    H, W = 160, 220
    truth = np.c_[rng.uniform(0, W, 9), rng.uniform(0, H, 9), rng.uniform(12, 40, 9)]
    img = np.full((H, W), 30, np.uint8)
    for x, y, r in truth:
        cv2.circle(img, (int(x), int(y)), int(r), int(rng.integers(120, 220)), -1, cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    ys, xs = _nonzero(cv2.Canny(img, 20, 40))
    at = ys * W + xs
    g = np.stack([cv2.Sobel(img, cv2.CV_32F, 1, 0).reshape(-1)[at],
                  cv2.Sobel(img, cv2.CV_32F, 0, 1).reshape(-1)[at]], 1)
    g /= np.maximum(np.linalg.norm(g, axis=1), 1e-9)[:, None]
    xy = np.stack([xs, ys], 1).astype(float)
    start = truth + np.c_[rng.normal(0, 2, (9, 2)), rng.normal(0, 2, 9)]
    start = np.vstack([start, [[-30.0, 10.0, 20.0], [W + 5.0, H + 5.0, 25.0]]])   # off the image
    ref = refine_circles_by_circle(start, xy, g)
    assert not np.array_equal(ref, start)                    # refits were taken
    assert np.array_equal(refine_circles(start, xy, g), ref)
    perm = rng.permutation(len(xy))                          # out of order
    assert np.array_equal(refine_circles(start, xy[perm], g[perm]), refine_circles_by_circle(start, xy[perm], g[perm]))
    off = xy + [0.25, 0.0]                                   # off the grid, rows sorted
    assert np.array_equal(refine_circles(start, off, g), refine_circles_by_circle(start, off, g))


def test_window_pairs_are_the_points_within_reach():
    """refine_circles' (circle, point) pairs: exactly the points within reach in x and y, by
    circle, then point index, on each of its three ways (integer raster order, rows sorted,
    any order)."""
    from vinejax.vision.tomatoes import _nonzero, _window_pairs

    rng = np.random.default_rng(4)
    ys, xs = _nonzero(rng.random((90, 130)) < 0.2)
    pts = np.stack([xs, ys], 1).astype(float)
    cx, cy = np.round(rng.uniform(-20, 150, 25) * 4) / 4, np.round(rng.uniform(-20, 110, 25) * 4) / 4
    reach = np.round(rng.uniform(1, 40, 25) * 2) / 2               # ends on the pixel grid too
    for p in (pts, pts + [0.5, 0.0], pts[rng.permutation(len(pts))]):
        cid, pix = _window_pairs(p[:, 0], p[:, 1], cx, cy, reach)
        want = [(i, k) for i in range(25) for k in range(len(p))
                if abs(p[k, 0] - cx[i]) <= reach[i] and abs(p[k, 1] - cy[i]) <= reach[i]]
        assert list(zip(cid.tolist(), pix.tolist())) == want


def test_median_without_each_is_numpys():
    """retest_odd_sizes' median of the other radii equals np.median(np.delete(v, i)), ties and
    even and odd counts included."""
    from vinejax.vision.tomatoes import _median_without_each

    rng = np.random.default_rng(2)
    for n in range(2, 14):
        for v in (rng.uniform(10, 60, n), np.round(rng.uniform(10, 14, n)), 33.3 + 0.1 * rng.integers(0, 2, n)):
            want = [float(np.median(np.delete(v, i))) for i in range(n)]
            assert _median_without_each(v) == want
