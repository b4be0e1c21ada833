"""Image scale (px per mm at the truss) when none is given: from the camera, its depth, or the
tomatoes' own size.

A pinhole camera at distance ``Z`` mm from the truss sees ``fx / Z`` px per mm. Without a camera
model, the scale follows from the fruit: the distance transform of the truss segment peaks near
each fruit's centre at roughly the fruit's radius in px (touching fruits meet along a narrow
neck, so each keeps a peak of its own); the median peak, against a typical diameter, is a first
guess good to a factor of about 1.5, which :func:`vinejax.vision.detect` then refines with the
radii of the circles it finds. Vine tomatoes vary by about ±15 % around 60 mm, and so does the
scale.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from vinejax.errors import InputError
from vinejax.jsonio import read_json
from vinejax.vision.colour import fit_colour_model


def info_file(image: Path) -> Path:
    """``<id>_info.json`` beside ``image`` (``<id>.png``): where a data set records its scale."""
    return image.with_name(image.stem + "_info.json")


def scale_from_info(image: Path) -> float | None:
    """px/mm from the ``px_per_mm`` of :func:`info_file` beside ``image``, or None without one.

    Raises:
        InputError: the file is not JSON, has no number ``px_per_mm``, or it is not finite.
    """
    info = info_file(image)
    if not info.is_file():
        return None
    d = read_json(info, "image info file")
    try:
        value = float(d["px_per_mm"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{info}: needs {{\"px_per_mm\": <number>}}") from None
    if not math.isfinite(value):
        raise InputError(f"{info}: px_per_mm is not finite")
    return value


def scale_from_camera(fx_px: float, distance_mm: float) -> float:
    """px/mm of a pinhole camera with focal length ``fx_px`` (px) at ``distance_mm`` from the truss."""
    fx, z = float(fx_px), float(distance_mm)
    if not (math.isfinite(fx) and math.isfinite(z) and fx > 0 and z > 0):
        raise InputError(f"camera scale needs a positive focal length and distance, got fx={fx_px}, "
                         f"distance={distance_mm} mm")
    return fx / z


def scale_from_depth(fx_px: float, depth_m: np.ndarray, mask: np.ndarray | None = None) -> float:
    """px/mm from a depth image ``(H, W)`` in metres (0 = no reading): ``fx`` over the median depth
    of the valid pixels (inside ``mask`` when given, e.g. the truss segment)."""
    d = np.asarray(depth_m, float)
    sel = np.isfinite(d) & (d > 0)
    if mask is not None:
        sel &= np.asarray(mask) > 0
    if sel.sum() < 10:
        raise InputError("depth image has no valid readings at the truss")
    return scale_from_camera(fx_px, 1e3 * float(np.median(d[sel])))


def tomato_radius_px(tomato_mask: np.ndarray, stem_mask: np.ndarray) -> float | None:
    """Typical tomato radius (px) from the tomato and stem segments ``(H, W)`` uint8 {0, 255}:
    the median of the distance-transform peaks of their union (the calyx on top of a fruit is
    stem-coloured) on tomato pixels, of those at least half as high as the highest; None
    without fruit."""
    u = cv2.morphologyEx(cv2.bitwise_or(tomato_mask, stem_mask), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    u = cv2.morphologyEx(u, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    dist = cv2.distanceTransform(u, cv2.DIST_L2, 5)
    if dist.max() < 4.0:
        return None
    on_fruit = cv2.blur(tomato_mask, (9, 9)) > 128
    peaks = (dist >= cv2.dilate(dist, np.ones((9, 9), np.uint8))) & (dist >= 4.0) & on_fruit
    vals = dist[peaks]
    if len(vals) == 0:
        return None
    vals = vals[vals >= 0.5 * vals.max()]
    return float(np.median(vals))


def scale_from_tomatoes(rgb: np.ndarray, diameter_mm: float, long_side_px: int = 480) -> float | None:
    """px/mm of an RGB uint8 image ``(H, W, 3)`` from its tomatoes' size, assuming a typical
    diameter of ``diameter_mm``; None when no tomato-coloured region is found."""
    h, w = rgb.shape[:2]
    s = min(1.0, long_side_px / max(h, w))
    small = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1.0 else rgb
    tomato, stem = fit_colour_model(small).masks(small)
    r = tomato_radius_px(tomato, stem)
    if r is None:
        return None
    return r / s / (0.5 * float(diameter_mm))
