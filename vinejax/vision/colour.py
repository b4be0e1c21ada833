"""Per-pixel colour model: tomato (red to orange) and stem (green to olive-brown) by what they are.

1. Exposure and white balance: an under-exposed image is brightened until its brightest pixels
   are normally exposed; when a large share of the image is nearly grey (paper, a bench in white
   light), its median colour is taken as the illuminant and every channel is scaled so that it
   becomes grey (a von Kries correction). Both are one ``(256,)`` look-up table per channel. A
   coloured background (a blue belt or crate) gives no grey reference and keeps its colour.
2. Hue and saturation (HSV) are ratios of the channels, so they do not change with the amount of
   light: uneven light, vignetting and shadows move V, not H or S. A pixel has a colour only when
   it is saturated and bright enough for its hue to be trusted (dark noise has random hue).
3. Truss colours by hue: from magenta-red through red, orange and olive-yellow to green; blue,
   cyan and violet are never truss. Among them, tomato and stem differ in the red-green opponent
   a* of L*a*b* (red and orange fruit: strongly positive; green, olive and brown stem, and the
   olive-brown rim where a sepal lies on a fruit: near zero or negative). The boundary is placed
   per image between the two a* modes of the truss pixels (k-means), bounded to a band that
   keeps orange fruit tomato and brown stem stem.
4. Background mode: if the image's dominant colour itself lies in the tomato or stem range (a
   wooden bench, brown cardboard), the pixels within its spread in (hue, saturation) are
   background.

The classes are one ``(256, 256)`` (hue, saturation) table applied with ``cv2.calcBackProject``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.vision.crop import (
    area_resize_pair,
    area_resize_rgb_mask,
    equal_to,
    fill_small_holes,
    nearest_source,
)
from vinejax.vision.segment import kmeans2_threshold

#: OpenCV's ``*2HSV_FULL`` hue units per degree.
_HUE_UNIT = 256.0 / 360.0

BACKGROUND, TOMATO, STEM = 0, 1, 2

#: The ``COLOR_RGB2HSV_FULL`` hues of the colours whose blue channel is larger than the red and
#: the green (180 to 300 deg; ``tests/test_vision_colour_fast.py`` checks every colour).
_BLUE_HUES = slice(128, 214)

#: Share of their bounding box above which :meth:`ColourModel.classify` tests the truss-hue
#: pixels on the whole box rather than gathered (a gathered pixel costs a few box pixels).
_DENSE_SHARE = 0.25


@dataclass(frozen=True)
class ColourModel:
    """The colour classes of one image.

    Attributes:
        gains: ``(3,)`` RGB white-balance gains (ones when the background is not grey).
        a_threshold: a* (uint8 units, 128 = neutral) between stem (below) and tomato.
        rg_threshold: red-green chromaticity ``128 + 127 (R - G) / (R + G + B)`` between stem
            (below) and tomato: a pixel above either boundary is tomato. a* keeps orange fruit
            tomato; the chromaticity, which does not fall with the light, keeps the dark shaded
            side of a red fruit tomato.
        table: ``(256, 256)`` 1 for (hue, saturation) pairs of truss colours, HSV_FULL units.
        min_tomato_saturation: least HSV saturation (0..255) of a tomato pixel.
        min_value: darkest V (0..255) whose hue is trusted.
        min_chroma: least ``max - min`` of the RGB channels (0..255) for a coloured pixel.
        background_mode: ``(hue_deg, saturation)`` of a truss-coloured background excluded, or None.
    """

    gains: np.ndarray
    a_threshold: float
    rg_threshold: float
    table: np.ndarray
    min_value: int
    min_chroma: int
    min_tomato_saturation: int
    background_mode: tuple[float, float] | None = None

    def balance(self, rgb: np.ndarray) -> np.ndarray:
        """White-balanced copy of an RGB uint8 image ``(H, W, 3)``; see :func:`apply_gains`."""
        if self._unit_gains:
            return rgb
        return apply_gains(rgb, self.gains)

    @functools.cached_property
    def _unit_gains(self) -> bool:
        """Gains close to 1 (``np.allclose``): no balance (tested once per model, not per call)."""
        return bool(np.allclose(self.gains, 1.0))

    def classify(self, rgb: np.ndarray) -> np.ndarray:
        """Class per pixel ``(H, W)`` uint8: 0 background, 1 tomato, 2 stem."""
        bal = self.balance(rgb)
        return self.classes(bal, self.warm_box(bal))

    def warm_box(self, bal: np.ndarray) -> tuple[slice, slice]:
        """``(rows, cols)`` slices of the balanced RGB uint8 image ``bal`` ``(H, W, 3)``: the
        bounding box of the pixels whose blue channel is not the largest. Every other pixel has
        a blue hue (:data:`_BLUE_HUES`), class 0 and redness 0. The whole image when the table
        holds a blue hue (no table of :func:`fit_colour_model`'s: truss is never blue)."""
        if self.table[_BLUE_HUES].any():
            return slice(0, bal.shape[0]), slice(0, bal.shape[1])
        r, g, b = cv2.split(bal)
        x, y, w, h = cv2.boundingRect(cv2.compare(b, cv2.max(r, g), cv2.CMP_LE))
        return slice(y, y + h), slice(x, x + w)

    def classes(self, bal: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
        """:meth:`classify` of the balanced image ``bal`` ``(H, W, 3)`` with its
        :meth:`warm_box`: the classes of the box (on a blue belt, the truss's box), 0 elsewhere."""
        return _in_box(self._classes, bal, box)

    def _classes(self, bal: np.ndarray) -> np.ndarray:
        """:meth:`classify` of the balanced RGB uint8 image ``bal`` ``(H, W, 3)``."""
        hue, sat, val = cv2.split(cv2.cvtColor(bal, cv2.COLOR_RGB2HSV_FULL))
        thr = _saturation_floor(self.table)
        if thr is None:
            truss = cv2.calcBackProject([cv2.merge([hue, sat])], [0, 1], self.table, [0, 256, 0, 256], 255)
        else:  # the table as "saturation above a floor per hue": one look-up and one compare
            truss = cv2.compare(sat, cv2.LUT(hue, thr), cv2.CMP_GT)
        cls = np.zeros(truss.shape, np.uint8)
        x, y, w, h = cv2.boundingRect(truss)
        if w == 0:
            return cls
        if cv2.countNonZero(truss) > _DENSE_SHARE * w * h:
            # Truss hues fill much of their box (a close-up): the further tests on the whole box.
            return self._classify_box(bal, sat, val, truss, (x, y, w, h), cls)
        # Every further test is per pixel, and only pixels of truss hue need it (most of a frame
        # is background): they run on those pixels gathered into one row, ``(1, N)``.
        found = cv2.findNonZero(truss)
        idx = np.asarray(found, np.intp).reshape(-1, 2)
        flat = idx[:, 1] * truss.shape[1] + idx[:, 0]                                     # (N,)
        s, v = sat.reshape(-1).take(flat)[None], val.reshape(-1).take(flat)[None]
        # chroma = S * V / 255: both a bright-enough and a saturated-enough pixel.
        ok = cv2.bitwise_and(cv2.threshold(v, self.min_value - 1, 255, cv2.THRESH_BINARY)[1],
                             cv2.threshold(cv2.multiply(s, v, scale=1 / 255.0),
                                           self.min_chroma - 1, 255, cv2.THRESH_BINARY)[1])
        keep = np.flatnonzero(ok.reshape(-1))
        if not len(keep):
            return cls
        flat, s = flat.take(keep), s.reshape(-1).take(keep)[None]
        px = bal.reshape(-1, 3).take(flat, axis=0)[None]                                  # (1, N, 3)
        red = self._red(px, s, None)
        # STEM (2) where truss and not red, TOMATO (1) where truss and red.
        cls.reshape(-1)[flat] = np.where(red.reshape(-1) > 0, TOMATO, STEM).astype(np.uint8)
        return cls

    def _classify_box(self, bal: np.ndarray, sat: np.ndarray, val: np.ndarray, truss: np.ndarray,
                      rect: tuple[int, int, int, int], cls: np.ndarray) -> np.ndarray:
        """:meth:`classify`'s per-pixel tests on the bounding box ``rect`` (x, y, w, h) of the
        truss-hue pixels ``truss`` (uint8 {0, 255} ``(H, W)``), into ``cls``; ``bal`` the
        balanced image, ``sat`` / ``val`` its HSV saturation and value planes."""
        x, y, w, h = rect
        box = (slice(y, y + h), slice(x, x + w))
        # chroma = S * V / 255: both a bright-enough and a saturated-enough pixel.
        s, v = sat[box], val[box]
        ok = cv2.bitwise_and(cv2.threshold(v, self.min_value - 1, 255, cv2.THRESH_BINARY)[1],
                             cv2.threshold(cv2.multiply(s, v, scale=1 / 255.0),
                                           self.min_chroma - 1, 255, cv2.THRESH_BINARY)[1])
        t = cv2.bitwise_and(truss[box], ok)
        x1, y1, w, h = cv2.boundingRect(t)
        if w == 0:
            return cls
        t = t[y1:y1 + h, x1:x1 + w]
        box = (slice(y + y1, y + y1 + h), slice(x + x1, x + x1 + w))
        red = self._red(bal[box], sat[box], t)
        # STEM (2) where truss and not red, TOMATO (1) where truss and red.
        tt, r = np.asarray(t, np.uint8), np.asarray(red, np.uint8)
        cls[box] = cv2.subtract(tt & STEM, tt & r & (STEM - TOMATO))
        return cls

    def _red(self, rgb: np.ndarray, sat: np.ndarray, truss: np.ndarray | None) -> np.ndarray:
        """uint8 {0, 255} ``(H, W)``: tomato-red pixels of the balanced RGB uint8 ``rgb``
        ``(H, W, 3)`` (a box, or pixels gathered into one row) with HSV saturation ``sat``
        ``(H, W)``: a* or red-green chromaticity above its boundary, and saturated enough;
        exact where ``truss`` (uint8 ``(H, W)``, None: everywhere) is non-zero, 0 elsewhere
        outside the chromaticity test. a* (the costly L*a*b* conversion) is computed only
        where it decides: on saturated pixels that the chromaticity leaves below its boundary."""
        rg = rg_above(rgb, self.rg_threshold)
        sat_ok = cv2.threshold(sat, self.min_tomato_saturation - 1, 255, cv2.THRESH_BINARY)[1]
        red = cv2.bitwise_and(rg, sat_ok)
        need = cv2.bitwise_and(sat_ok, cv2.bitwise_not(rg))
        if truss is not None:
            need = cv2.bitwise_and(need, truss)
        found = cv2.findNonZero(need)
        if found is None:
            return red
        idx = np.asarray(found, np.intp).reshape(-1, 2)
        flat = idx[:, 1] * rgb.shape[1] + idx[:, 0]                                       # (N,)
        # The conversion is per pixel: gathered into one row (flat gathers), the same a* as in place.
        px = np.ascontiguousarray(rgb).reshape(-1, 3).take(flat, axis=0)[None]            # (1, N, 3)
        a = cv2.cvtColor(px, cv2.COLOR_RGB2Lab)[..., 1]
        red.reshape(-1)[flat] = cv2.threshold(a, self.a_threshold, 255, cv2.THRESH_BINARY)[1].reshape(-1)
        return red

    def masks(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(tomato, stem)`` uint8 {0, 255} masks ``(H, W)``."""
        cls = self.classify(rgb)
        return (np.where(cls == TOMATO, 255, 0).astype(np.uint8),
                np.where(cls == STEM, 255, 0).astype(np.uint8))

    def redness(self, rgb: np.ndarray, box: tuple[slice, slice] | None = None) -> np.ndarray:
        """``R - max(G, B)`` of the balanced image, uint8 ``(H, W)``: tomatoes are bright in it
        on any background (paper, belt, crate, wood), and the shadow lines between touching
        tomatoes are dark. ``box``: the balanced image's :meth:`warm_box` (0 outside it: blue
        is the largest channel there), or None (the whole image)."""
        bal = self.balance(rgb)
        return _redness(bal) if box is None else _in_box(_redness, bal, box)


def _in_box(fn, image: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
    """``fn`` (an image ``(h, w, 3)`` → uint8 ``(h, w)``) of ``image`` in the ``(rows, cols)``
    slices ``box``, 0 elsewhere (``fn`` of the whole image when the box covers it)."""
    rows, cols = box
    if rows.stop - rows.start == image.shape[0] and cols.stop - cols.start == image.shape[1]:
        return fn(image)
    out = np.zeros(image.shape[:2], np.uint8)
    if rows.stop > rows.start:
        out[box] = fn(np.ascontiguousarray(image[box]))
    return out


def _redness(bal: np.ndarray) -> np.ndarray:
    """``R - max(G, B)`` (saturated) of an RGB uint8 image ``(H, W, 3)``, uint8 ``(H, W)``."""
    r, g, b = cv2.split(bal)  # contiguous planes (channel views are copied anyway)
    return cv2.subtract(r, cv2.max(g, b, dst=g), dst=r)  # in place: no more whole-image buffers


def _saturation_floor(table: np.ndarray) -> np.ndarray | None:
    """``(256,)`` uint8 ``floor`` such that ``table[h, s] > 0`` exactly when ``s > floor[h]``
    (255 for a hue without truss colours), for a 0 / 1 ``(256, 256)`` (hue, saturation) table
    whose rows are each one run of ones up to saturation 255 (every table without a background
    mode); None for any other table (then :meth:`ColourModel.classify` back-projects it)."""
    on = table > 0
    if not np.all((table == 0) | (table == 1)):
        return None
    rows = on.any(axis=1)
    first = np.where(rows, on.argmax(axis=1), 256)
    runs_to_255 = on.sum(axis=1) == 256 - first
    if not np.all(runs_to_255[rows] & (first[rows] >= 1)):
        return None
    return np.where(rows, first - 1, 255).astype(np.uint8)


def apply_gains(rgb: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``rgb`` (uint8 ``(H, W, 3)``) times the ``(3,)`` channel gains, as uint8. A pixel that a
    gain pushes past 255 is scaled down as a whole until its brightest channel is 255: clipping
    the channels one by one would cut a bright fruit's red and not its green, and turn red and
    orange toward yellow (the stem's olive). Such a pixel keeps the hue and saturation that the
    gains give it."""
    gains = np.asarray(gains, float)
    channels = cv2.split(rgb)
    luts = [np.clip(np.arange(256) * g, 0, 255).astype(np.uint8) for g in gains]
    out = cv2.merge([cv2.LUT(c, lut) for c, lut in zip(channels, luts)])
    over = None
    for c, g in zip(channels, gains):
        if g * 255.0 > 255.5:  # this channel can pass 255
            m = cv2.threshold(c, 255.0 / g, 255, cv2.THRESH_BINARY)[1]
            over = m if over is None else cv2.bitwise_or(over, m)
    found = None if over is None else cv2.findNonZero(over)
    if found is not None:
        xs, ys = np.asarray(found, dtype=np.intp).reshape(-1, 2).T
        px = rgb[ys, xs].astype(np.float32) * gains.astype(np.float32)
        px *= (255.0 / np.maximum(px.max(axis=1), 255.0))[:, None]
        out[ys, xs] = np.round(px).astype(np.uint8)
    return out


def rg_chromaticity(rgb: np.ndarray) -> np.ndarray:
    """``128 + 127 (R - G) / (R + G + B)`` of an RGB uint8 image, uint8 ``(H, W)``."""
    out = np.empty(rgb.shape[:2], np.uint8)
    # In blocks of rows: the float temporaries of a whole photo would not stay in the cache.
    step = max(1, 32768 // max(1, rgb.shape[1]))
    for i in range(0, rgb.shape[0], step):
        f = rgb[i:i + step].astype(np.float32)
        s = f[..., 0] + f[..., 1] + f[..., 2] + 1.0
        out[i:i + step] = np.clip(128.0 + 127.0 * (f[..., 0] - f[..., 1]) / s, 0, 255).astype(np.uint8)
    return out


def rg_above(rgb: np.ndarray, threshold: float) -> np.ndarray:
    """uint8 {0, 255} ``(H, W)``: ``cv2.threshold(rg_chromaticity(rgb), threshold, 255,
    cv2.THRESH_BINARY)`` of an RGB uint8 image ``(H, W, 3)``, bit for bit, as one linear test
    of the channels (no float image).

    The uint8 chromaticity lies above ``threshold`` exactly when the formula's value reaches
    ``k = floor(threshold) + 1``, that is when the integer ``127 (R - G) - (k - 128) (R + G + B
    + 1)`` is at least 0: where it is not 0, the real value lies at least ``1 / (R + G + B + 1)``
    from ``k``, far more than the float32 roundings of the formula move it (checked for every
    colour and threshold by ``tests/test_vision_colour_fast.py``). The integer plus one,
    saturated to uint8 by ``cv2.transform`` (exact in float: at most 24 bits), is non-zero
    exactly then. A threshold outside ``[0, 255)`` takes the formula."""
    k = int(np.floor(threshold)) + 1
    if not 1 <= k <= 255:
        return cv2.threshold(rg_chromaticity(rgb), threshold, 255, cv2.THRESH_BINARY)[1]
    c = k - 128
    lin = cv2.transform(rgb, np.array([[127 - c, -(127 + c), -c, 1 - c]], np.float64))
    return cv2.threshold(lin.reshape(rgb.shape[:2]), 0, 255, cv2.THRESH_BINARY)[1]


def _two_means(values: np.ndarray, bounds: tuple[float, float], min_gap: float) -> float:
    """The two-means boundary of uint8 ``values`` clipped to ``bounds``; the middle of the
    bounds when the two means lie less than ``min_gap`` apart (one colour) or too few values."""
    if len(values) <= 50:
        return 0.5 * sum(bounds)
    lo, hi, t = kmeans2_threshold(np.bincount(values, minlength=256).astype(float), np.arange(256.0))
    return float(np.clip(t, *bounds)) if hi - lo >= min_gap else 0.5 * sum(bounds)


def subsample(rgb: np.ndarray, step: int) -> np.ndarray:
    """``rgb[::step, ::step]`` (an RGB uint8 image ``(H, W, 3)``) as a contiguous array."""
    h, w = rgb.shape[:2]
    if step & (step - 1) == 0 and h % step == 0 and w % step == 0:
        # Nearest-neighbour resizing by a power of two picks exactly every step-th pixel (the
        # source coordinate x * step is exact in floating point), at a fifth of a strided copy.
        return cv2.resize(rgb, (w // step, h // step), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(rgb[::step, ::step])


def exposure_gain(rgb_small: np.ndarray, dim: float = 160.0, target: float = 220.0,
                  max_gain: float = 3.0) -> float:
    """Gain that brings the 99th percentile of an under-exposed image's brightest channel (below
    ``dim``) to ``target``, else 1: in a dim photo every colour difference shrinks with the
    light, and the class boundaries are set for a normally exposed one. (Pixels the gain would
    push past 255 keep their hue: :meth:`ColourModel.balance`.)"""
    brightest = np.maximum(np.maximum(rgb_small[..., 0], rgb_small[..., 1]), rgb_small[..., 2])
    # The 99th percentile lies between the order statistics at floor(0.99 (n - 1)) and the next:
    # when the one just below those is bright enough, so is the percentile (most images; the
    # histogram's count is cheaper than the partial sort of np.percentile).
    cum = np.cumsum(np.bincount(brightest.reshape(-1), minlength=256))
    k = max(0, int(np.floor(0.99 * (cum[-1] - 1))) - 1)
    if int(np.searchsorted(cum, k, side="right")) >= dim:  # the k-th smallest value (0-based)
        return 1.0
    top = float(np.percentile(brightest, 99))
    return 1.0 if top >= dim else float(np.clip(target / max(top, 1.0), 1.0, max_gain))


def white_balance_gains(rgb_small: np.ndarray, max_saturation: int = 50, min_share: float = 0.2,
                        max_gain: float = 1.6, hsv: np.ndarray | None = None) -> np.ndarray:
    """``(3,)`` gains that make the nearly grey part of the image grey, or ones when less than
    ``min_share`` of the (bright enough) pixels is nearly grey. ``hsv``: the image's
    ``COLOR_RGB2HSV_FULL`` conversion, when made already."""
    hsv = (cv2.cvtColor(rgb_small, cv2.COLOR_RGB2HSV_FULL) if hsv is None else hsv).reshape(-1, 3)
    px = rgb_small.reshape(-1, 3)
    lit = hsv[:, 2] >= 40
    grey = lit & (hsv[:, 1] <= max_saturation)
    if grey.sum() < min_share * max(lit.sum(), 1):
        return np.ones(3)
    med = np.median(px[grey].astype(float), axis=0)
    if med.min() < 1.0:
        return np.ones(3)
    gains = med.mean() / med
    return np.clip(gains, 1.0 / max_gain, max_gain)


def _hue_deg(h_units: np.ndarray | float) -> np.ndarray:
    return np.asarray(h_units, float) / _HUE_UNIT


@functools.lru_cache(maxsize=16)
def _truss_table(first_hue_deg: float, stem_hue_deg: float, olive_hue_deg: float, min_stem_saturation: int,
                 min_tomato_saturation: int) -> np.ndarray:
    """:func:`fit_colour_model`'s ``(256, 256)`` float32 (hue, saturation) table before a
    background mode is taken out: 1 for the truss hues from ``first_hue_deg`` to
    ``stem_hue_deg`` at ``min_stem_saturation`` or more (``min_tomato_saturation`` below
    ``olive_hue_deg``). Read only: shared by the models of every image."""
    units = np.arange(256)
    table = np.zeros((256, 256), np.float32)
    h_deg = _hue_deg(units + 0.5)
    h_signed = np.where(h_deg > 180.0, h_deg - 360.0, h_deg)
    truss_h = (h_signed >= first_hue_deg) & (h_signed < stem_hue_deg)
    table[np.ix_(truss_h, units >= min_stem_saturation)] = 1
    table[np.ix_(truss_h & (h_signed < olive_hue_deg), units < min_tomato_saturation)] = 0
    table.flags.writeable = False
    return table


def fit_colour_model(rgb: np.ndarray, *, tomato_hue_deg: tuple[float, float] = (-30.0, 45.0),
                     stem_hue_deg: float = 150.0, a_range: tuple[float, float] = (138.0, 158.0),
                     rg_range: tuple[float, float] = (160.0, 180.0), min_a_gap: float = 15.0,
                     min_tomato_saturation: int = 110, min_stem_saturation: int = 55,
                     olive_hue_deg: float = 40.0,
                     min_value: int = 35, min_chroma: int = 22, noise: float = 0.0,
                     noise_chroma: float = 3.5, background_share: float = 0.2) -> ColourModel:
    """Fit the colour model of one RGB uint8 image ``(H, W, 3)`` (see module docstring).

    Args:
        tomato_hue_deg: the truss hues start at the first (degrees, negative = below 360:
            magenta-red); the second is unused.
        stem_hue_deg: the truss hues end here (green; cyan and blue are background).
        a_range: the per-image a* boundary between stem and tomato stays in this band.
        rg_range: the same for the red-green chromaticity (see :class:`ColourModel`).
        min_a_gap: the two modes must be this far apart to place the boundary between them;
            otherwise it is the middle of the band.
        min_tomato_saturation: least HSV saturation (0..255) of a tomato pixel, and of any truss
            pixel with a hue below ``olive_hue_deg``: red and orange fruit and brown stem are
            saturated, skin and wood of the same hues are not.
        min_stem_saturation: least saturation of an olive-to-green stem pixel.
        min_value / min_chroma: see :class:`ColourModel`.
        noise / noise_chroma: the least chroma is at least ``noise_chroma`` times ``noise``
            (the noise left in a smoothed noisy image, 0..255 units; :func:`denoised`) times the
            largest gain: the chroma (channel range) of noise alone on a dark or grey surface
            stays below about 3.5 sigma.
        background_share: a truss-coloured colour mode covering at least this share of the image
            is background.
    """
    step = max(1, int(round(max(rgb.shape[:2]) / 320)))
    small = subsample(rgb, step)
    hsv_small = cv2.cvtColor(small, cv2.COLOR_RGB2HSV_FULL)
    gains = white_balance_gains(small, hsv=hsv_small) * exposure_gain(small)
    min_chroma = max(min_chroma, int(round(noise_chroma * noise * float(np.max(gains)))))
    if np.all(gains == 1.0):  # (gains of exactly 1 change no pixel: the image and its conversion)
        bal, hsv_img = small, hsv_small
    else:
        bal = apply_gains(small, gains)
        hsv_img = cv2.cvtColor(bal, cv2.COLOR_RGB2HSV_FULL)
    # Every test below is a function of a pixel's hue or saturation (256 values each), taken
    # from a (256,) table, or of (S, V) in int32: the same values as per-pixel float64 chains.
    hsv = hsv_img.reshape(-1, 3)
    hue_u, sat_u = np.asarray(hsv[:, 0], np.uint8), np.asarray(hsv[:, 1], np.uint8)
    sat, val = sat_u.astype(np.int32), hsv[:, 2].astype(np.int32)
    coloured = (val >= min_value) & (sat * val >= 255 * min_chroma)
    units = np.arange(256)
    hue_deg = _hue_deg(units)
    signed_lut = np.where(hue_deg > 180.0, hue_deg - 360.0, hue_deg)  # red wraps: -30..0..45

    # Background mode inside the truss colours (wood, cardboard, a green board).
    bg_mode = None
    warm = coloured & ((signed_lut >= tomato_hue_deg[0]) & (signed_lut < stem_hue_deg)).take(hue_u)
    hist = cv2.calcHist([hsv_img], [0, 1], None, [64, 32], [0, 256, 0, 256])
    hist = cv2.GaussianBlur(hist, (5, 5), 0)
    hi, si = np.unravel_index(int(np.argmax(hist)), hist.shape)
    mode_h, mode_s = (hi + 0.5) * 4.0, (si + 0.5) * 8.0
    dhue_lut = ((units - mode_h + 128) % 256) - 128  # hue difference to the mode, HSV units
    mode_signed = float(np.where(_hue_deg(mode_h) > 180, _hue_deg(mode_h) - 360, _hue_deg(mode_h)))
    if tomato_hue_deg[0] <= mode_signed < stem_hue_deg:  # (a blue belt's mode: none of the rest)
        near = coloured & (np.abs(dhue_lut) <= 12).take(hue_u) & (np.abs(units - mode_s) <= 40).take(sat_u)
        # A background surrounds the truss: it holds most of the image border (a close-up of
        # tightly packed tomatoes can fill a large share of the image, but not of its border).
        border = np.zeros(small.shape[:2], bool)
        border[:2], border[-2:], border[:, :2], border[:, -2:] = True, True, True, True
        if near.mean() >= background_share and near.reshape(small.shape[:2])[border].mean() >= 0.5:
            dh = float(np.clip(2.5 * np.std(dhue_lut.take(hue_u[near])), 6, 20))
            ds = float(np.clip(2.5 * np.std(sat[near]), 20, 60))
            bg_mode = (mode_signed, mode_s, dh, ds)

    table = _truss_table(tomato_hue_deg[0], stem_hue_deg, olive_hue_deg, min_stem_saturation, min_tomato_saturation)
    if bg_mode is not None:
        table = table.copy()
        mh, ms, dh, ds = bg_mode
        hh = np.abs(((units - mh * _HUE_UNIT + 128) % 256) - 128) <= dh
        table[np.ix_(hh, np.abs(units - ms) <= ds)] = 0

    # Tomato / stem boundary in a*: two-means of the truss pixels' a*, bounded.
    truss_px = warm & (sat >= min_stem_saturation)
    if bg_mode is not None:
        mh, ms, dh, ds = bg_mode
        truss_px &= ~((np.abs(((units - mh * _HUE_UNIT + 128) % 256) - 128) <= dh).take(hue_u)
                      & (np.abs(units - ms) <= ds).take(sat_u))
    # Fruit and stem are two modes far apart; one colour split at its median (skin, a board,
    # loose fruit) keeps the fixed boundary. Only the truss pixels' own a* and chromaticity are
    # needed: they are computed on those pixels, gathered into one row.
    px = bal.reshape(-1, 3)[truss_px][None]                                          # (1, N, 3)
    a = cv2.cvtColor(px, cv2.COLOR_RGB2Lab)[0, :, 1] if px.shape[1] else np.zeros(0, np.uint8)
    a_thr = _two_means(a, a_range, min_a_gap)
    rg_thr = _two_means(rg_chromaticity(px).reshape(-1), rg_range, min_a_gap)
    return ColourModel(gains, a_thr, rg_thr, table, min_value, min_chroma, min_tomato_saturation,
                       None if bg_mode is None else (bg_mode[0], bg_mode[1]))


#: Signed hue in degrees (-180..180, red at 0) of each OpenCV HSV_FULL hue unit.
_SIGNED_HUE = np.where(np.arange(256) / _HUE_UNIT > 180.0, np.arange(256) / _HUE_UNIT - 360.0,
                       np.arange(256) / _HUE_UNIT).astype(np.float32)
#: The hue units in the order of their signed hue.
_SIGNED_HUE_ORDER = np.argsort(_SIGNED_HUE, kind="stable")
#: A saturation code's value as :func:`numpy.median` averages integers (in float64), and the
#: codes in their order.
_SAT_VALUE, _SAT_ORDER = np.arange(256, dtype=np.float64), np.arange(256)


def _median_of_codes(codes: np.ndarray, values: np.ndarray, order: np.ndarray) -> float:
    """``float(np.median(values[codes]))``, bit for bit, of uint8 ``codes`` ``(N,)`` (N >= 1)
    and a ``(256,)`` float table ``values`` (``order``: the codes sorted by their value), from
    the codes' counts: the middle value, or the mean of the middle two as NumPy takes it (their
    sum in the table's dtype, halved)."""
    cum = np.cumsum(np.bincount(codes, minlength=256).take(order))
    n = int(cum[-1])
    lo = values[order[np.searchsorted(cum, (n - 1) // 2 + 1)]]  # the (n - 1) // 2-th smallest
    if n % 2:
        return float(lo)
    return float((lo + values[order[np.searchsorted(cum, n // 2 + 1)]]) / 2)


def shaded_fruit(rgb: np.ndarray, cls: np.ndarray, model: ColourModel, fruit_radius_px: float, *,
                 hue_tol_deg: float = 10.0, sat_tol: float = 30.0, min_support: float = 0.15,
                 chroma_factor: float = 0.5) -> np.ndarray:
    """Class map ``(H, W)`` uint8 with the shaded side of each fruit given back to the tomato class.

    Shading (uneven light, light falling off to a corner, a fruit's own dark side, vignetting)
    scales a pixel's channels: hue and saturation stay, but a* shrinks with the light, and
    shadows lit only by the cooler light of the room or sky turn a little bluish, so the dark
    side of an orange fruit falls below the tomato boundaries of :class:`ColourModel` (into stem),
    and its darkest rim below the brightness a hue is trusted at (into background). The fruit's
    own lit side is the local reference: a pixel is tomato when it lies among tomato pixels
    (share of tomato pixels in a square five fruit radii wide at least ``min_support``),
    has a truss colour, at least the tomato saturation, a chroma of at least ``chroma_factor``
    times the model's least, and the hue (within ``hue_tol_deg``) and saturation (within
    ``sat_tol`` below) of the tomato pixels around it. Stems keep their class: green and olive
    stems differ in hue from the fruit they lie on, brown ones are less saturated.

    Args:
        rgb: the RGB uint8 image ``(H, W, 3)`` that ``cls`` was computed from.
        cls: :meth:`ColourModel.classify` of ``rgb``.
        model: the image's colour model.
        fruit_radius_px: a small fruit's radius, px (the neighbourhood's scale).
    Returns:
        a new class map (``cls`` is not changed).
    """
    tomato = cv2.compare(cls, TOMATO, cv2.CMP_EQ)  # type: ignore[call-overload]  # a scalar is fine
    if not cv2.countNonZero(tomato):
        return cls
    h, w = cls.shape
    local = fruit_reference(rgb, tomato, model, fruit_radius_px, min_support)
    if local is None:
        return cls
    size, near_small, ref = local
    # Only pixels near fruit are tested: the per-pixel work runs in the bounding box of those,
    # ``near_small`` resized to the image (nearest pixel) in that box alone: the full-size
    # pixels whose nearest small pixel lies in the small copy's box of ``near``.
    col, row = nearest_source(size[0], w), nearest_source(size[1], h)
    sx, sy, sw, sh = cv2.boundingRect(near_small)
    xs, ys = np.flatnonzero((col >= sx) & (col < sx + sw)), np.flatnonzero((row >= sy) & (row < sy + sh))
    x0, y0, bw, bh = int(xs[0]), int(ys[0]), len(xs), len(ys)
    roi = (slice(y0, y0 + bh), slice(x0, x0 + bw))
    # Across, OpenCV's own nearest resize of the rows taken (its column map depends on the
    # widths alone: ``col``), cut to the box: the same pixels as taking the columns.
    near_roi = cv2.resize(near_small.take(row[ys], axis=0), (w, bh), interpolation=cv2.INTER_NEAREST)[:, x0:x0 + bw]
    # Red the largest channel (every truss hue from -30 to 45 deg), and not tomato yet.
    bal = np.ascontiguousarray(model.balance(rgb[roi]))
    r, g, b = cv2.split(bal)  # one pass (OpenCV copies each strided channel view on its own)
    redder = cv2.compare(r, cv2.max(g, b, dst=g), cv2.CMP_GT)
    found = cv2.findNonZero(cv2.bitwise_and(cv2.bitwise_and(near_roi, redder), cv2.bitwise_not(tomato[roi])))
    if found is None:
        return cls
    xs, ys = np.asarray(found, np.intp).reshape(-1, 2).T
    # The candidates' colours as one row of pixels (flat gathers; a column of single-pixel
    # rows is slow to convert).
    hsv = cv2.cvtColor(bal.reshape(-1, 3).take(ys * bw + xs, axis=0)[None],
                       cv2.COLOR_RGB2HSV_FULL)[0].astype(np.int32)
    xs, ys = xs + x0, ys + y0
    # The small copy's pixel of each candidate, by row and column tables; the reference's hue
    # and saturation as planes of the small copy, gathered.
    rs = np.minimum(np.arange(h) * size[1] // h, size[1] - 1).take(ys)
    cs = np.minimum(np.arange(w) * size[0] // w, size[0] - 1).take(xs)
    at = rs * size[0] + cs
    ref_hue = _SIGNED_HUE.take(ref[..., 0].reshape(-1).astype(np.intp)).take(at)
    ref_sat = ref[..., 1].reshape(-1).astype(np.int32).take(at)
    hue, sat = hsv[:, 0], hsv[:, 1]
    shaded = ((model.table.reshape(-1).take(hue * 256 + sat) > 0) & (sat >= model.min_tomato_saturation)
              & (sat * hsv[:, 2] >= 255 * chroma_factor * model.min_chroma)
              & (np.abs(_SIGNED_HUE.take(hue) - ref_hue) <= hue_tol_deg) & (sat >= ref_sat - sat_tol))
    out = cls.copy()
    out[ys[shaded], xs[shaded]] = TOMATO
    return out


def fruit_reference(rgb: np.ndarray, tomato: np.ndarray, model: ColourModel, fruit_radius_px: float,
                    min_support: float) -> tuple[tuple[int, int], np.ndarray, np.ndarray] | None:
    """The local reference colour of :func:`shaded_fruit`: the mean colour of the tomato pixels
    (``tomato`` uint8 ``(H, W)`` {0, 255}) in a square five fruit radii wide (normalised
    convolution), on a copy of the image a few times smaller.

    Returns:
        ``(size, near, ref)``: the small copy's ``(width, height)``; ``near`` uint8 (its shape)
        255 where at least ``min_support`` of that square is tomato; ``ref`` its balanced HSV
        (``COLOR_RGB2HSV_FULL``) reference colour. None when no pixel is near fruit.
    """
    h, w = tomato.shape
    down = max(1, int(fruit_radius_px / 4))
    size = (max(1, w // down), max(1, h // down))
    box = 2 * int(2.5 * fruit_radius_px / down) + 1  # a square five fruit radii wide

    def local(x: np.ndarray) -> np.ndarray:  # x where tomato, area-resized, summed where fruit reach
        return cv2.blur(x.astype(np.float32), (box, box))

    small_rgb, small_tomato = area_resize_rgb_mask(rgb, tomato, size)
    support = local(small_tomato) / 255.0
    near = np.where(support >= min_support, 255, 0).astype(np.uint8)
    if not near.any():
        return None
    mean = local(small_rgb) / np.maximum(support, 1e-6)[..., None]
    ref = cv2.cvtColor(model.balance(np.clip(mean, 0, 255).astype(np.uint8)), cv2.COLOR_RGB2HSV_FULL)
    return size, near, ref


def noise_sigma(rgb: np.ndarray, row_step: int = 16) -> float:
    """Sensor noise of an RGB uint8 image ``(H, W, 3)``: the standard deviation (0..255 units)
    of pixel-to-pixel noise, from the median absolute second difference ``x[i-1] - 2 x[i] +
    x[i+1]`` along every ``row_step``-th row of every channel (``sqrt(6) sigma`` for white
    noise; the median ignores edges and texture, which hold a minority of the pixels)."""
    rows = np.ascontiguousarray(rgb[::row_step]).reshape(-1, rgb.shape[1] * rgb.shape[2])
    if rows.shape[1] <= 6:
        return 0.0
    # The second difference in int16 (exact), |d| saturated to 255 as uint8, counted by
    # calcHist: the histogram of int16 NumPy arithmetic and bincount, in fewer passes.
    mid = rows[:, 3:-3]
    d = cv2.subtract(cv2.add(rows[:, 6:], rows[:, :-6], dtype=cv2.CV_16S), cv2.add(mid, mid, dtype=cv2.CV_16S))
    hist = cv2.calcHist([cv2.convertScaleAbs(d)], [0], None, [256], [0, 256]).ravel().astype(np.int64)
    med = int(np.searchsorted(np.cumsum(hist), 0.5 * hist.sum()))
    return med / (0.6745 * np.sqrt(6.0))


def denoised(rgb: np.ndarray, ppm: float, *, max_noise: float = 4.0, target: float = 2.0,
             max_sigma_mm: float = 0.75) -> tuple[np.ndarray, float]:
    """``(image, noise_left)``: ``rgb`` (uint8 ``(H, W, 3)``) smoothed when it is noisy (a dim
    photo brightened by the camera, a small sensor at high gain) and the white noise left in it
    (0..255 units), else ``(rgb, 0.0)``.

    Noise has a random hue in every pixel: on grey paper it scatters stem and fruit colours
    everywhere (taken for speckle, the truss lost), on wood it hides the background's colour
    mode. Fruit and stems are millimetres wide, noise is per pixel: a Gaussian of sigma
    ``s`` divides white noise by ``2 sqrt(pi) s``, chosen to bring :func:`noise_sigma` from
    above ``max_noise`` down to ``target``, at most ``max_sigma_mm`` (a thin stem stays).
    """
    sigma = noise_sigma(rgb)
    if sigma <= max_noise:
        return rgb, 0.0
    s = max(min(sigma / (2.0 * np.sqrt(np.pi) * target), max_sigma_mm * ppm), 0.5)
    return cv2.GaussianBlur(rgb, (0, 0), s), float(sigma / (2.0 * np.sqrt(np.pi) * s))




def small_disk_share_at_least(share: np.ndarray, cys: np.ndarray, cxs: np.ndarray, radii: list[float],
                              threshold: float) -> np.ndarray:
    """``(P,)`` bool: for each disk ``p`` (centre ``(cys[p], cxs[p])`` px, radius ``radii[p]`` px,
    a float), whether ``(share / 255)`` (uint8 ``share`` ``(H, W)`` converted to float32) has a
    float32 mean (:meth:`numpy.ndarray.mean`) of at least ``threshold`` over the pixels of the
    image with ``dy² + dx² <= radius²``; bit for bit that test, for every disk at once.

    The exact mean ``S / (255 n)`` (at most 1) comes from integer row sums (prefix sums along
    the rows; each row of the disk is one run, its half-width the integer square root of
    ``floor(radius²) - dy²``). The float32 mean differs from it by less than ``(n + 3) 2^-24``:
    each value ``k / 255`` is rounded once (``2^-24`` of it), any order of ``n - 1`` float32
    additions errs by at most about ``(n - 1) 2^-24`` of the sum, and the division by ``n``
    once more. Where the exact mean lies within four times that of ``threshold``, the float32
    mean itself decides, computed as stated."""
    h, w = share.shape
    r2 = [r ** 2 for r in radii]                      # as the test itself squares each radius
    lim = np.floor(np.asarray(r2, np.float64)).astype(np.int64)  # integer m <= r2 <=> m <= floor(r2)
    q = int(np.sqrt(max(lim.max(initial=0), 0))) + 1
    dy = np.arange(-q, q + 1)
    t = lim[:, None] - dy[None, :] ** 2                                               # (P, 2q + 1)
    a = np.floor(np.sqrt(np.maximum(t, 0))).astype(np.int64)  # half-width of the row, then exact
    a -= a * a > t
    a += (a + 1) ** 2 <= t
    rows = cys[:, None] + dy[None, :]
    lo, hi = np.maximum(cxs[:, None] - a, 0), np.minimum(cxs[:, None] + a, w - 1)
    ok = (t >= 0) & (rows >= 0) & (rows < h) & (lo <= hi)
    csum = np.zeros((h, w + 1), np.int64)
    np.cumsum(share, axis=1, out=csum[:, 1:])
    rr = np.clip(rows, 0, h - 1)
    sums = np.where(ok, csum[rr, np.clip(hi + 1, 0, w)] - csum[rr, np.clip(lo, 0, w)], 0).sum(axis=1)
    n = np.where(ok, hi - lo + 1, 0).sum(axis=1)
    mean = sums / (255.0 * np.maximum(n, 1))
    margin = (n + 3) * 2.0 ** -22
    out = mean >= threshold
    for p in np.flatnonzero(np.abs(mean - threshold) <= margin):  # too close to tell: the float32 mean
        cy, cx, r = int(cys[p]), int(cxs[p]), radii[p]
        k = int(r) + 1
        wy, wx = np.arange(max(0, cy - k), min(h, cy + k + 1)), np.arange(max(0, cx - k), min(w, cx + k + 1))
        win = share[wy[0]:wy[-1] + 1, wx[0]:wx[-1] + 1].astype(np.float32) / 255.0
        out[p] = not win[(wy[:, None] - cy) ** 2 + (wx[None, :] - cx) ** 2 <= r ** 2].mean() < threshold
    return out


def fruit_disk_peaks(cls: np.ndarray, radius_min_px: float, radius_max_px: float, min_depth: float
                     ) -> tuple[int, int, int, np.ndarray, np.ndarray, np.ndarray] | None:
    """The candidate fruit disks of :func:`round_fruit`, found on a copy of the truss mask's box
    shrunk ``down`` times (about 6 px per least radius: fruit are large): ``(x, y, down,
    stem_share, depth, peak)``, the box's corner px, the shrink factor, the small copy's stem
    share (uint8, 255 = all stem), its depth (float32 distance to the background, px of the
    full image) and its peaks (bool: local maxima from ``min_depth`` times ``radius_min_px``
    to ``radius_max_px``), all ``(h, w)``; None where ``cls`` holds no truss pixel."""
    truss = cv2.threshold(cls, 0, 255, cv2.THRESH_BINARY)[1]
    x, y, w, h = cv2.boundingRect(truss)
    if w == 0:
        return None
    down = max(1, int(radius_min_px / 6.0))
    size = (max(1, w // down), max(1, h // down))
    small, stem_share = area_resize_pair(truss[y:y + h, x:x + w], equal_to(cls[y:y + h, x:x + w], STEM), size)
    small = cv2.threshold(small, 127, 255, cv2.THRESH_BINARY)[1]
    # Specks without colour inside a fruit (its highlight, dim or unsaturated skin) would cut
    # its depth: enclosed holes smaller than half the least fruit's area count as fruit.
    small = fill_small_holes(small, 0.5 * np.pi * (radius_min_px / down) ** 2)
    depth = cv2.distanceTransform(np.pad(small, 1), cv2.DIST_L2, 3)[1:-1, 1:-1] * down
    k = 2 * max(1, int(0.5 * radius_min_px / down)) + 1
    peak = (depth >= cv2.dilate(depth, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))) & \
        (depth >= min_depth * radius_min_px) & (depth <= radius_max_px)
    return x, y, down, stem_share, depth, peak


def round_fruit(rgb: np.ndarray, cls: np.ndarray, model: ColourModel, radius_min_px: float,
                radius_max_px: float, *, min_depth: float = 0.8, min_share: float = 0.45,
                hue_tol_deg: float = 15.0, sat_tol: float = 40.0, ring: tuple[float, float] = (1.15, 1.35),
                max_ring_share: float = 0.35) -> np.ndarray:
    """Class map ``(H, W)`` uint8 with fruit of stem colour given back to the tomato class.

    Colour alone cannot tell an under-ripe yellow-orange fruit (hue 30–45 deg, a* low) from an
    olive stem; shape can. A stem (peduncle, pedicel, sepal, calyx) is a few millimetres thick;
    a fruit is a solid disk at least ``radius_min_px`` in radius with a circular outline. The fruit disks are the local
    maxima of the truss mask's (stem or tomato class) distance to the background (enclosed specks
    without colour, under half the least fruit's area, filled first) that reach
    ``min_depth`` times the least radius and stay below the largest (a board is not a fruit),
    with that distance as radius. A disk mostly of stem colour (at least ``min_share``; a red
    fruit with its calyx and pedicel on it has less) and whose surroundings (the ring from
    ``ring[0]`` to ``ring[1]`` radii) hold at most ``max_ring_share`` of stem colour (thin stems
    crossing it; a hand or a board goes on) is a stem-coloured fruit: its stem pixels
    within ``hue_tol_deg`` of the disk's fruit hue and at most ``sat_tol`` below its saturation
    become tomato (the fruit colour: the median of the disk's tomato pixels, or of all its pixels
    when it has few); a green or olive sepal or stem lying on the fruit differs in hue, a khaki
    or brown one in saturation, and stays stem.

    Args:
        rgb: the RGB uint8 image ``(H, W, 3)`` that ``cls`` was computed from.
        cls: class map of ``rgb`` (:meth:`ColourModel.classify`).
        model: the image's colour model.
        radius_min_px / radius_max_px: fruit radius range, px.
    Returns:
        ``cls`` itself when no such fruit is found, else a new class map.
    """
    found = fruit_disk_peaks(cls, radius_min_px, radius_max_px, min_depth)
    if found is None:
        return cls
    x, y, down, stem_share, depth, peak = found
    cys, cxs = np.nonzero(peak)
    radii = [float(v) for v in depth[cys, cxs]]
    # Most peaks are red fruit: the stem share on the small copy first, of every peak at once.
    stemmy = small_disk_share_at_least(stem_share, cys, cxs, [r / down for r in radii], 0.8 * min_share)
    out = cls
    for cy, cx, r in zip(cys[stemmy], cxs[stemmy], np.asarray(radii)[stemmy].tolist()):
        fx, fy = x + (cx + 0.5) * down - 0.5, y + (cy + 0.5) * down - 0.5
        bx0, by0 = int(max(0, fx - r)), int(max(0, fy - r))
        bx1, by1 = int(min(cls.shape[1], fx + r + 1)), int(min(cls.shape[0], fy + r + 1))
        box = (slice(by0, by1), slice(bx0, bx1))
        yy, xx = np.ogrid[box]  # broadcast: the same values as a full grid
        disk_ = (xx - fx) ** 2 + (yy - fy) ** 2 <= r * r
        # Shares as counts over the masks (the mean of a boolean array is its count over its
        # size, in float64: the same value), without gathering the pixels first.
        n_disk = np.count_nonzero(disk_)
        if not n_disk or np.count_nonzero(disk_ & (cls[box] == STEM)) / n_disk < min_share:
            continue
        # A fruit's outline is a circle: just outside it lie the background or other fruit,
        # crossed by thin stems at most; a hand or a board goes on in stem colour.
        r2 = ring[1] * r
        rx0, ry0 = int(max(0, fx - r2)), int(max(0, fy - r2))
        rx1, ry1 = int(min(cls.shape[1], fx + r2 + 1)), int(min(cls.shape[0], fy + r2 + 1))
        ry, rx = np.ogrid[ry0:ry1, rx0:rx1]
        d2 = (rx - fx) ** 2 + (ry - fy) ** 2
        band = (d2 >= (ring[0] * r) ** 2) & (d2 <= r2 * r2)
        n_band = np.count_nonzero(band)
        if not n_band or np.count_nonzero(band & (cls[ry0:ry1, rx0:rx1] == STEM)) / n_band > max_ring_share:
            continue
        c = cls[box][disk_]
        # The colour of the disk's box, then its pixels: the conversion and the balance are per
        # pixel (the same values as of the pixels gathered), and a (row-major) boolean gather of
        # one plane is far cheaper than of three-channel pixels.
        hsv = cv2.cvtColor(model.balance(np.ascontiguousarray(rgb[box])), cv2.COLOR_RGB2HSV_FULL)
        hue_px, sat_px = cv2.split(hsv)[:2]
        hue, sat = hue_px[disk_], sat_px[disk_]  # uint8 codes (N,)
        ref = (c == TOMATO) if np.count_nonzero(c == TOMATO) >= 0.1 * len(c) else slice(None)
        # The tests per code (256 of them), then looked up: the same comparisons per pixel.
        hue_ok = np.abs(_SIGNED_HUE - _median_of_codes(hue[ref], _SIGNED_HUE, _SIGNED_HUE_ORDER)) <= hue_tol_deg
        sat_ok = _SAT_VALUE >= _median_of_codes(sat[ref], _SAT_VALUE, _SAT_ORDER) - sat_tol
        change = (c == STEM) & hue_ok.take(hue) & sat_ok.take(sat)
        if out is cls:
            out = cls.copy()
        sub = out[by0:by1, bx0:bx1]
        vals = sub[disk_]
        vals[change] = TOMATO
        sub[disk_] = vals
    return out


def on_truss_background(redness: np.ndarray, pieces: list[tuple[tuple[slice, slice], np.ndarray]],
                        max_hole_px: float, factor: float = 0.0) -> np.ndarray:
    """The circle-search channel ``(H, W)`` uint8 of an image whose background has a truss
    colour (a wooden bench, brown cardboard): ``redness`` (``R - max(G, B)``) kept on the truss
    segment and scaled by ``factor`` off it.

    Wood is orange-brown: its ``R - max(G, B)`` is about that of a fruit's shaded side, so the
    fruit's outline fades into it where the light falls off, and the circles shrink toward the
    lit side or miss a fruit in shade. The colour classes tell the two apart (wood is far less
    saturated, and it is the background mode), so off the segment the channel is dimmed; on it
    the redness is kept, with its dark lines between touching fruit. Holes of the segment
    smaller than ``max_hole_px`` (a highlight, a gap between three fruit) count as segment:
    there the channel stays as it was.

    Args:
        redness: :meth:`ColourModel.redness` of the working image, uint8 ``(H, W)``.
        pieces: the truss segment as ``(box, mask)`` pairs: ``box`` the ``(rows, cols)``
            slices of a part of the image, ``mask`` uint8 {0, 255} of the box's shape (a truss
            blob's pixels); off every box nothing is truss.
        max_hole_px: largest hole area (px) filled (holes touching a box's edge are not holes).
        factor: the channel off the segment is ``factor`` times the redness.
    Returns:
        a new uint8 ``(H, W)`` image.
    """
    out = np.zeros_like(redness) if factor <= 0 else \
        cv2.convertScaleAbs(redness, alpha=float(factor))
    for box, mask in pieces:
        keep = fill_small_holes(mask, max_hole_px)
        np.copyto(out[box], redness[box], where=keep > 0)
    return out
