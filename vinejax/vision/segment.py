"""Colour segmentation: background / stem / tomato from hue (an angle) and the a* of L*a*b*.

Thresholds are found per image by k-means, as in the paper, but on histograms rather than on
pixels: a 256-bin histogram holds every pixel at the cost of one pass, and Lloyd's iterations on
256 weighted bins take microseconds. Hue is clustered on the circle (it wraps at red), a* on the
line.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: OpenCV's ``COLOR_*2HSV_FULL`` maps hue 0..360 deg to 0..255.
_HUE_BINS = 256
_BIN_ANGLE = 2.0 * np.pi / _HUE_BINS


def circular_distance(a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
    """Absolute angle difference on the circle, radians in ``[0, pi]`` (any shapes that broadcast)."""
    d = np.mod(np.asarray(a) - np.asarray(b) + np.pi, 2.0 * np.pi) - np.pi
    return np.abs(d)


def circular_kmeans(weights: np.ndarray, angles: np.ndarray, k: int = 3, iters: int = 30) -> np.ndarray:
    """k-means of weighted angles on the unit circle.

    Args:
        weights: ``(B,)`` non-negative bin weights (histogram counts).
        angles: ``(B,)`` bin angles, radians.
        k: number of clusters.
    Returns:
        ``(k,)`` cluster centres, radians. Centre 0 starts at the weighted circular mean (the
        dominant colour, the belt); each further one at the bin with the largest
        ``weight * distance**2`` to the centres so far (k-means++ made deterministic), so small
        clusters far away (a thin green stem) are not missed.
    """
    w = np.asarray(weights, float)
    a = np.asarray(angles, float)
    z = np.exp(1j * a)
    centres = [float(np.angle((w * z).sum()))]
    for _ in range(1, k):
        d = circular_distance(a[:, None], np.array(centres)[None, :]).min(1)
        centres.append(float(a[np.argmax(w * d**2)]))
    c = np.array(centres)
    for _ in range(iters):
        assign = circular_distance(a[:, None], c[None, :]).argmin(1)
        new = c.copy()
        for j in range(k):
            sel = assign == j
            if (w * sel).sum() > 0:
                new[j] = np.angle((w * z * sel).sum())
        if np.all(circular_distance(new, c) < 1e-6):
            break
        c = new
    return c


def kmeans2_threshold(weights: np.ndarray, values: np.ndarray, iters: int = 50) -> tuple[float, float, float]:
    """Two-cluster k-means of weighted scalars; returns ``(low_centre, high_centre, threshold)``.

    The threshold is the midpoint of the two centres (the k-means decision boundary).
    """
    w = np.asarray(weights, float)
    v = np.asarray(values, float)
    if w.sum() <= 0:
        return 0.0, 0.0, 0.0
    cdf = np.cumsum(w) / w.sum()
    lo, hi = float(v[np.searchsorted(cdf, 0.25)]), float(v[np.searchsorted(cdf, 0.75)])
    if lo == hi:
        hi = lo + 1.0
    wv = w * v
    if (np.all(np.diff(v) > 0) and np.array_equal(w, np.round(w)) and np.array_equal(wv, np.round(wv))
            and np.abs(wv).sum() < 2.0**52 and w.sum() < 2.0**52):
        # Integer counts of increasing integer values (a histogram): every sum below is an
        # integer under 2**52, exact in any order, so prefix sums give the very same centres
        # as the masked sums, without a pass over the bins per iteration.
        cw, cwv = np.cumsum(w), np.cumsum(wv)
        tw, twv = float(cw[-1]), float(cwv[-1])
        for _ in range(iters):
            t = 0.5 * (lo + hi)
            k = int(np.searchsorted(v, t, side="right"))  # bins 0..k-1 have v <= t
            wl, swl = (float(cw[k - 1]), float(cwv[k - 1])) if k else (0.0, 0.0)
            wh, swh = tw - wl, twv - swl
            nlo = swl / wl if wl > 0 else lo
            nhi = swh / wh if wh > 0 else hi
            if abs(nlo - lo) < 1e-6 and abs(nhi - hi) < 1e-6:
                break
            lo, hi = float(nlo), float(nhi)
        return lo, hi, 0.5 * (lo + hi)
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


@dataclass(frozen=True)
class HueThreshold:
    """Belt-versus-truss decision on hue, found by circular k-means with three clusters
    (belt, tomato, stem).

    Attributes:
        belt_hue / truss_hue: belt centre and the non-belt centre farthest from it, radians.
        lut: ``(256,)`` uint8 look-up table, 255 for hue bins not nearest to the belt centre.
        centres: ``(3,)`` all cluster centres, radians (belt first).
    """

    belt_hue: float
    truss_hue: float
    lut: np.ndarray
    centres: np.ndarray

    @property
    def gap(self) -> float:
        """Angle between the belt and the truss centre, radians in ``[0, pi]``."""
        return float(circular_distance(self.belt_hue, self.truss_hue))


def hue_threshold(hsv: np.ndarray, min_saturation: int, stride: int = 2) -> HueThreshold:
    """Fit the belt/truss hue clusters of an HSV_FULL image ``(H, W, 3)`` uint8.

    Only pixels with saturation ``>= min_saturation`` vote (others have no meaningful hue);
    every ``stride``-th row and column is used (the histogram does not need them all).
    """
    sub = hsv[::stride, ::stride]
    sat_mask = (sub[..., 1] >= min_saturation).astype(np.uint8)
    hist = cv2.calcHist([sub], [0], sat_mask, [_HUE_BINS], [0, _HUE_BINS]).ravel()
    angles = (np.arange(_HUE_BINS) + 0.5) * _BIN_ANGLE
    centres = circular_kmeans(hist, angles, k=3)
    nearest = circular_distance(angles[:, None], centres[None, :]).argmin(1)
    # The belt is the heaviest cluster. k-means seeds it first, but with no green in view it can
    # drift onto a small fringe cluster, and the whole belt would be taken for the truss.
    weight = np.bincount(nearest, weights=hist, minlength=len(centres))
    order = np.argsort(-weight, kind="stable")
    centres, nearest = centres[order], np.argsort(order)[nearest]
    # Centre 0 is the belt; the truss hue reported is the non-belt centre farthest from it.
    others = centres[1:]
    truss = float(others[np.argmax(circular_distance(others, centres[0]))])
    return HueThreshold(float(centres[0]), truss, np.where(nearest != 0, 255, 0).astype(np.uint8),
                        centres)


def truss_mask(hsv: np.ndarray, thr: HueThreshold, min_saturation: int) -> np.ndarray:
    """Binary truss mask ``(H, W)`` uint8 {0, 255} of an HSV_FULL image, using ``thr``."""
    hue_ok = cv2.LUT(hsv[..., 0], thr.lut)
    sat_ok = cv2.threshold(hsv[..., 1], min_saturation - 1, 255, cv2.THRESH_BINARY)[1]
    return cv2.bitwise_and(hue_ok, sat_ok)


def astar_threshold(a_channel: np.ndarray, mask: np.ndarray) -> tuple[float, float, float]:
    """k-means split of the a* channel (uint8, 128 = neutral) inside ``mask``: stem vs tomato.

    Returns ``(stem_centre, tomato_centre, threshold)`` in a* uint8 units.
    """
    hist = cv2.calcHist([a_channel], [0], mask, [256], [0, 256]).ravel()
    return kmeans2_threshold(hist, np.arange(256, dtype=float))


@dataclass
class Segmentation:
    """Binary masks of one (cropped) image, each ``(H, W)`` uint8 {0, 255}.

    Attributes:
        truss: tomato ∪ stem, after cleaning.
        tomato: tomato class.
        stem: stem class (peduncle, pedicels, calyxes).
        a_threshold: the a* value splitting stem from tomato (uint8 units).
    """

    truss: np.ndarray
    tomato: np.ndarray
    stem: np.ndarray
    a_threshold: float
