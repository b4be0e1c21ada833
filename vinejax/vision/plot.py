"""Paper-style drawing of detected features on the image.

Tomatoes as dashed circles, the centre of mass as a crossed circle, the peduncle dark green,
junctions purple, tails (peduncle ends) red, other stem branches thin green, the grasp as a red
box across the stem, grasp candidates as black lines.
"""

from __future__ import annotations

import cv2
import numpy as np

from vinejax.features import TrussFeatures

_WHITE = (255, 255, 255)
_DARK_GREEN = (0, 100, 0)
_LIGHT_GREEN = (120, 220, 120)
_PURPLE = (150, 40, 200)
_RED = (230, 30, 30)
_BLACK = (0, 0, 0)


def _pt(xy) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def dashed_circle(img: np.ndarray, center, radius: float, color, thickness: int = 2,
                  dashes: int = 24) -> None:
    """Draw a dashed circle in place (``dashes`` dashes, equal gaps)."""
    step = 360.0 / dashes
    for k in range(dashes):
        a0 = k * step
        cv2.ellipse(img, _pt(center), (int(round(radius)), int(round(radius))), 0.0, a0,
                    a0 + 0.55 * step, color, thickness, cv2.LINE_AA)


def draw_features(image_rgb: np.ndarray, features: TrussFeatures, *,
                  candidates: np.ndarray | None = None) -> np.ndarray:
    """Annotated copy of ``image_rgb`` (RGB uint8 ``(H, W, 3)``).

    Args:
        features: detection result in original-image pixels.
        candidates: optional grasp candidates ``(C, 2, 2)`` px, each a line segment (the
            fingers' closing segment), drawn in black.
    """
    img = np.ascontiguousarray(image_rgb).copy()
    scale = max(1, int(round(max(img.shape[:2]) / 720)))
    for b in features.branches:
        if len(b) > 1:
            cv2.polylines(img, [np.round(b).astype(np.int32)], False, _LIGHT_GREEN, scale, cv2.LINE_AA)
    for c, r in zip(features.centers, features.radii):
        dashed_circle(img, c, r, _WHITE, 2 * scale)
    if len(features.peduncle) > 1:
        cv2.polylines(img, [np.round(features.peduncle).astype(np.int32)], False, _DARK_GREEN,
                      3 * scale, cv2.LINE_AA)
    for j in features.junctions:
        cv2.circle(img, _pt(j), 5 * scale, _PURPLE, -1, cv2.LINE_AA)
    for e in features.ends:
        cv2.circle(img, _pt(e), 5 * scale, _RED, -1, cv2.LINE_AA)
    com = features.com
    if com is not None:
        r = 8 * scale
        cv2.circle(img, _pt(com), r, _WHITE, 2 * scale, cv2.LINE_AA)
        x, y = _pt(com)
        cv2.line(img, (x - r, y), (x + r, y), _WHITE, scale, cv2.LINE_AA)
        cv2.line(img, (x, y - r), (x, y + r), _WHITE, scale, cv2.LINE_AA)
    if candidates is not None:
        for seg in np.asarray(candidates, float).reshape(-1, 2, 2):
            cv2.line(img, _pt(seg[0]), _pt(seg[1]), _BLACK, scale, cv2.LINE_AA)
    g = features.grasp
    if g is not None and g.found:
        # A box: long side along the closing direction (finger opening), short side along the stem.
        w_px = float(g.extra.get("opening_px", 40.0 * features.px_per_mm / 1.7))
        h_px = float(g.extra.get("finger_px", 0.3 * w_px))
        box = cv2.boxPoints(((float(g.xy[0]), float(g.xy[1])), (w_px, h_px), np.rad2deg(g.angle)))
        cv2.polylines(img, [np.round(box).astype(np.int32)], True, _RED, 2 * scale, cv2.LINE_AA)
    return img
