"""Straightforward whole-image versions of the colour steps that :mod:`vinejax.vision.colour`
computes on boxes, blocks and gathered pixels (for speed): the test reference.
``reference_round_fruit`` is the base version (commit 5b0c337) of the fruit-by-shape step.

The model fit, noise estimate, two-means split and crop helpers below are the base versions
(commit 3a2bc0f) of the steps now computed on look-up tables, gathered pixels, prefix sums and
boxes. ``reference_rg_chromaticity`` is the formula on the whole image at once; ``reference_shaded_fruit``
tests every pixel of the image (no bounding box, per-pixel fancy indexing), as the first version
of :func:`vinejax.vision.colour.shaded_fruit` did; both take the local reference colour from
:func:`vinejax.vision.colour.fruit_reference`.
"""

from __future__ import annotations

import cv2
import numpy as np

from vinejax.vision.colour import (
    _HUE_UNIT,
    _SIGNED_HUE,
    STEM,
    TOMATO,
    ColourModel,
    _hue_deg,
    apply_gains,
    fruit_disk_peaks,
    fruit_reference,
    rg_chromaticity,
    white_balance_gains,
)


def reference_rg_chromaticity(rgb: np.ndarray) -> np.ndarray:
    """``128 + 127 (R - G) / (R + G + B + 1)`` of an RGB uint8 image, float32, truncated to uint8."""
    f = rgb.astype(np.float32)
    s = f[..., 0] + f[..., 1] + f[..., 2] + 1.0
    return np.clip(128.0 + 127.0 * (f[..., 0] - f[..., 1]) / s, 0, 255).astype(np.uint8)


def _signed_hue_deg(h: np.ndarray) -> np.ndarray:
    deg = h / (256.0 / 360.0)
    return np.where(deg > 180.0, deg - 360.0, deg).astype(np.float32)


def reference_shaded_fruit(rgb: np.ndarray, cls: np.ndarray, model: ColourModel, fruit_radius_px: float, *,
                           hue_tol_deg: float = 10.0, sat_tol: float = 30.0, min_support: float = 0.15,
                           chroma_factor: float = 0.5) -> np.ndarray:
    """:func:`vinejax.vision.colour.shaded_fruit`, every pixel of the image tested."""
    tomato = np.where(cls == TOMATO, 255, 0).astype(np.uint8)
    if not tomato.any():
        return cls
    h, w = cls.shape
    local = fruit_reference(rgb, tomato, model, fruit_radius_px, min_support)  # shared: not what is sped up
    if local is None:
        return cls
    size, near_small, ref = local
    near = cv2.resize(near_small, (w, h), interpolation=cv2.INTER_NEAREST) > 0
    bal = model.balance(rgb)
    hsv = cv2.cvtColor(bal, cv2.COLOR_RGB2HSV_FULL).astype(np.int32)
    redder = bal[..., 0].astype(int) > np.maximum(bal[..., 1], bal[..., 2])
    rows = np.minimum(np.arange(h) * size[1] // h, size[1] - 1)
    cols = np.minimum(np.arange(w) * size[0] // w, size[0] - 1)
    ref_up = ref[rows][:, cols].astype(np.int32)                      # (H, W, 3)
    hue, sat = hsv[..., 0], hsv[..., 1]
    shaded = (near & redder & (tomato == 0) & (model.table[hue, sat] > 0)
              & (sat >= model.min_tomato_saturation)
              & (sat * hsv[..., 2] >= 255 * chroma_factor * model.min_chroma)
              & (np.abs(_signed_hue_deg(hue) - _signed_hue_deg(ref_up[..., 0])) <= hue_tol_deg)
              & (sat >= ref_up[..., 1] - sat_tol))
    out = cls.copy()
    out[shaded] = TOMATO
    return out


# ---------------------------------------------------------------- model fit, noise, crops
# The base versions (commit 3a2bc0f) of the steps that vinejax.vision.colour / crop / segment
# now compute on (256,) tables, gathered pixels, prefix sums and boxes.

def reference_fit_colour_model(rgb: np.ndarray, *, tomato_hue_deg: tuple[float, float] = (-30.0, 45.0),
                     stem_hue_deg: float = 150.0, a_range: tuple[float, float] = (138.0, 158.0),
                     rg_range: tuple[float, float] = (160.0, 180.0), min_a_gap: float = 15.0,
                     min_tomato_saturation: int = 110, min_stem_saturation: int = 55,
                     olive_hue_deg: float = 40.0,
                     min_value: int = 35, min_chroma: int = 22, noise: float = 0.0,
                     noise_chroma: float = 3.5, background_share: float = 0.2) -> ColourModel:
    """:func:`vinejax.vision.colour.fit_colour_model` as first written: every test a per-pixel
    int64 / float64 chain on the whole subsampled image, a* and chromaticity of every pixel."""
    step = max(1, int(round(max(rgb.shape[:2]) / 320)))
    small = np.ascontiguousarray(rgb[::step, ::step])
    gains = white_balance_gains(small) * reference_exposure_gain(small)
    bal = apply_gains(small, gains)
    min_chroma = max(min_chroma, int(round(noise_chroma * noise * float(np.max(gains)))))
    hsv = cv2.cvtColor(bal, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(int)
    coloured = (hsv[:, 2] >= min_value) & (hsv[:, 1] * hsv[:, 2] >= 255 * min_chroma)
    hue = _hue_deg(hsv[:, 0])
    signed = np.where(hue > 180.0, hue - 360.0, hue)  # red wraps: -30..0..45

    # Background mode inside the truss colours (wood, cardboard, a green board).
    bg_mode = None
    warm = coloured & (signed >= tomato_hue_deg[0]) & (signed < stem_hue_deg)
    hist = cv2.calcHist([hsv[:, :2].astype(np.uint8).reshape(-1, 1, 2)], [0, 1], None,
                        [64, 32], [0, 256, 0, 256])
    hist = cv2.GaussianBlur(hist, (5, 5), 0)
    hi, si = np.unravel_index(int(np.argmax(hist)), hist.shape)
    mode_h, mode_s = (hi + 0.5) * 4.0, (si + 0.5) * 8.0
    near = coloured & (np.abs(((hsv[:, 0] - mode_h + 128) % 256) - 128) <= 12) & (np.abs(hsv[:, 1] - mode_s) <= 40)
    mode_signed = float(np.where(_hue_deg(mode_h) > 180, _hue_deg(mode_h) - 360, _hue_deg(mode_h)))
    # A background surrounds the truss: it holds most of the image border (a close-up of
    # tightly packed tomatoes can fill a large share of the image, but not of its border).
    border = np.zeros(small.shape[:2], bool)
    border[:2], border[-2:], border[:, :2], border[:, -2:] = True, True, True, True
    on_border = near.reshape(small.shape[:2])[border].mean()
    if (near.mean() >= background_share and on_border >= 0.5
            and tomato_hue_deg[0] <= mode_signed < stem_hue_deg):
        dh = float(np.clip(2.5 * np.std(((hsv[near, 0] - mode_h + 128) % 256) - 128), 6, 20))
        ds = float(np.clip(2.5 * np.std(hsv[near, 1]), 20, 60))
        bg_mode = (mode_signed, mode_s, dh, ds)

    table = np.zeros((256, 256), np.float32)
    h_deg = _hue_deg(np.arange(256) + 0.5)
    h_signed = np.where(h_deg > 180.0, h_deg - 360.0, h_deg)
    sat = np.arange(256)
    truss_h = (h_signed >= tomato_hue_deg[0]) & (h_signed < stem_hue_deg)
    table[np.ix_(truss_h, sat >= min_stem_saturation)] = 1
    table[np.ix_(truss_h & (h_signed < olive_hue_deg), sat < min_tomato_saturation)] = 0
    if bg_mode is not None:
        mh, ms, dh, ds = bg_mode
        hh = np.abs(((np.arange(256) - mh * _HUE_UNIT + 128) % 256) - 128) <= dh
        table[np.ix_(hh, np.abs(sat - ms) <= ds)] = 0

    # Tomato / stem boundary in a*: two-means of the truss pixels' a*, bounded.
    truss_px = warm & (hsv[:, 1] >= min_stem_saturation)
    if bg_mode is not None:
        truss_px &= ~_reference_in_mode(hsv, bg_mode)
    # Fruit and stem are two modes far apart; one colour split at its median (skin, a board,
    # loose fruit) keeps the fixed boundary.
    a = cv2.cvtColor(bal, cv2.COLOR_RGB2Lab)[..., 1].reshape(-1)[truss_px]
    a_thr = _reference_two_means(a, a_range, min_a_gap)
    rg_thr = _reference_two_means(rg_chromaticity(bal).reshape(-1)[truss_px], rg_range, min_a_gap)
    return ColourModel(gains, a_thr, rg_thr, table, min_value, min_chroma, min_tomato_saturation,
                       None if bg_mode is None else (bg_mode[0], bg_mode[1]))


def _reference_in_mode(hsv: np.ndarray, mode) -> np.ndarray:
    mh, ms, dh, ds = mode
    return (np.abs(((hsv[:, 0] - mh * _HUE_UNIT + 128) % 256) - 128) <= dh) & (np.abs(hsv[:, 1] - ms) <= ds)


def _reference_two_means(values: np.ndarray, bounds: tuple[float, float], min_gap: float) -> float:
    """The two-means boundary of uint8 ``values`` clipped to ``bounds``; the middle of the
    bounds when the two means lie less than ``min_gap`` apart (one colour) or too few values."""
    if len(values) <= 50:
        return 0.5 * sum(bounds)
    lo, hi, t = reference_kmeans2_threshold(np.bincount(values, minlength=256).astype(float), np.arange(256.0))
    return float(np.clip(t, *bounds)) if hi - lo >= min_gap else 0.5 * sum(bounds)


def reference_exposure_gain(rgb_small: np.ndarray, dim: float = 160.0, target: float = 220.0,
                  max_gain: float = 3.0) -> float:
    """:func:`vinejax.vision.colour.exposure_gain` with NumPy's percentile on every image."""
    brightest = np.maximum(np.maximum(rgb_small[..., 0], rgb_small[..., 1]), rgb_small[..., 2])
    top = float(np.percentile(brightest, 99))
    return 1.0 if top >= dim else float(np.clip(target / max(top, 1.0), 1.0, max_gain))


def reference_kmeans2_threshold(weights: np.ndarray, values: np.ndarray, iters: int = 50) -> tuple[float, float, float]:
    """:func:`vinejax.vision.segment.kmeans2_threshold` by masked sums over every bin per iteration."""
    w = np.asarray(weights, float)
    v = np.asarray(values, float)
    if w.sum() <= 0:
        return 0.0, 0.0, 0.0
    cdf = np.cumsum(w) / w.sum()
    lo, hi = float(v[np.searchsorted(cdf, 0.25)]), float(v[np.searchsorted(cdf, 0.75)])
    if lo == hi:
        hi = lo + 1.0
    for _ in range(iters):
        t = 0.5 * (lo + hi)
        below = v <= t
        wl, wh = (w * below).sum(), (w * ~below).sum()
        nlo = (w * v * below).sum() / wl if wl > 0 else lo
        nhi = (w * v * ~below).sum() / wh if wh > 0 else hi
        if abs(nlo - lo) < 1e-6 and abs(nhi - hi) < 1e-6:
            break
        lo, hi = float(nlo), float(nhi)
    return lo, hi, 0.5 * (lo + hi)


def reference_noise_sigma(rgb: np.ndarray, row_step: int = 16) -> float:
    """:func:`vinejax.vision.colour.noise_sigma` in int16 NumPy arithmetic and bincount."""
    rows = np.ascontiguousarray(rgb[::row_step]).reshape(-1, rgb.shape[1] * rgb.shape[2])
    d = rows[:, 6:].astype(np.int16) - 2 * rows[:, 3:-3].astype(np.int16) + rows[:, :-6]
    hist = np.bincount(np.minimum(np.abs(d), 255).ravel(), minlength=256)
    med = int(np.searchsorted(np.cumsum(hist), 0.5 * hist.sum()))
    return med / (0.6745 * np.sqrt(6.0))


def reference_drop_small(mask: np.ndarray, min_area_px: float) -> np.ndarray:
    """:func:`vinejax.vision.crop.drop_small` by one label look-up over the whole mask."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.concatenate([[0], np.where(areas >= min_area_px, 255, 0)]).astype(np.uint8)
    return keep[labels]


def reference_fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """:func:`vinejax.vision.crop.fill_small_holes` by one label look-up over the whole mask."""
    inv = cv2.bitwise_not(mask)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    H, W = mask.shape
    x, y, w, h, area = (stats[:, i] for i in range(5))
    inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H) & (area < max_area_px)
    inner[0] = False
    fill = np.where(inner, 255, 0).astype(np.uint8)[labels]
    return cv2.bitwise_or(mask, fill)


def reference_rotated_crop_points(blob: np.ndarray) -> np.ndarray:
    """The outline points that :func:`vinejax.vision.crop.rotated_crop` fits its rectangle to,
    traced on the whole image."""
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return np.vstack(contours)


def reference_area_resize(image: np.ndarray, size: tuple[int, int], mask: np.ndarray) -> np.ndarray:
    """:func:`vinejax.vision.crop.area_resize`: OpenCV's own area resize of the masked image."""
    return cv2.resize(cv2.bitwise_and(image, image, mask=mask), size, interpolation=cv2.INTER_AREA)


def reference_redness(model: ColourModel, rgb: np.ndarray) -> np.ndarray:
    """:meth:`vinejax.vision.colour.ColourModel.redness` as ``max(0, R - max(G, B))`` in int."""
    b = model.balance(rgb).astype(int)
    return np.clip(b[..., 0] - np.maximum(b[..., 1], b[..., 2]), 0, 255).astype(np.uint8)


def reference_round_fruit(rgb: np.ndarray, cls: np.ndarray, model: ColourModel, radius_min_px: float,
                          radius_max_px: float, *, min_depth: float = 0.8, min_share: float = 0.45,
                          hue_tol_deg: float = 15.0, sat_tol: float = 40.0,
                          ring: tuple[float, float] = (1.15, 1.35), max_ring_share: float = 0.35) -> np.ndarray:
    """:func:`vinejax.vision.colour.round_fruit` as at commit 5b0c337, on the same candidate disks
    (:func:`~vinejax.vision.colour.fruit_disk_peaks`): every peak tested on its own, the disk's
    pixels gathered (boolean indexing) for the shares, colours and medians."""
    found = fruit_disk_peaks(cls, radius_min_px, radius_max_px, min_depth)  # the same disks
    if found is None:
        return cls
    x, y, down, stem_share, depth, peak = found
    stem_share = stem_share.astype(np.float32) / 255.0
    size = stem_share.shape[::-1]
    out = cls
    for cy, cx in zip(*np.nonzero(peak)):
        r = float(depth[cy, cx])
        # Most peaks are red fruit: the stem share on the small copy first (in the disk's own
        # box: the same pixels in the same order as on the whole small copy, at a fraction).
        q = int(r / down) + 1
        wy0, wx0 = max(0, cy - q), max(0, cx - q)
        wy, wx = np.arange(wy0, min(size[1], cy + q + 1)), np.arange(wx0, min(size[0], cx + q + 1))
        win = stem_share[wy0:wy0 + len(wy), wx0:wx0 + len(wx)]
        if win[(wy[:, None] - cy) ** 2 + (wx[None, :] - cx) ** 2 <= (r / down) ** 2].mean() < 0.8 * min_share:
            continue
        fx, fy = x + (cx + 0.5) * down - 0.5, y + (cy + 0.5) * down - 0.5
        bx0, by0 = int(max(0, fx - r)), int(max(0, fy - r))
        bx1, by1 = int(min(cls.shape[1], fx + r + 1)), int(min(cls.shape[0], fy + r + 1))
        yy, xx = np.ogrid[by0:by1, bx0:bx1]  # broadcast: the same values as a full grid
        disk_ = (xx - fx) ** 2 + (yy - fy) ** 2 <= r * r
        c = cls[by0:by1, bx0:bx1][disk_]
        if (c == STEM).mean() < min_share:
            continue
        # A fruit's outline is a circle: just outside it lie the background or other fruit,
        # crossed by thin stems at most; a hand or a board goes on in stem colour.
        r2 = ring[1] * r
        rx0, ry0 = int(max(0, fx - r2)), int(max(0, fy - r2))
        rx1, ry1 = int(min(cls.shape[1], fx + r2 + 1)), int(min(cls.shape[0], fy + r2 + 1))
        ry, rx = np.ogrid[ry0:ry1, rx0:rx1]
        d2 = (rx - fx) ** 2 + (ry - fy) ** 2
        band = (d2 >= (ring[0] * r) ** 2) & (d2 <= r2 * r2)
        if not band.any() or (cls[ry0:ry1, rx0:rx1][band] == STEM).mean() > max_ring_share:
            continue
        hsv = cv2.cvtColor(model.balance(rgb[by0:by1, bx0:bx1][disk_][:, None, :]), cv2.COLOR_RGB2HSV_FULL)[:, 0]
        hue, sat = _SIGNED_HUE[np.asarray(hsv[:, 0], dtype=np.intp)], hsv[:, 1].astype(np.int32)
        ref = (c == TOMATO) if np.count_nonzero(c == TOMATO) >= 0.1 * len(c) else slice(None)
        change = ((c == STEM) & (np.abs(hue - float(np.median(hue[ref]))) <= hue_tol_deg)
                  & (sat >= float(np.median(sat[ref])) - sat_tol))
        if out is cls:
            out = cls.copy()
        sub = out[by0:by1, bx0:bx1]
        vals = sub[disk_]
        vals[change] = TOMATO
        sub[disk_] = vals
    return out
