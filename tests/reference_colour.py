"""Straightforward whole-image versions of the colour steps that :mod:`vinejax.vision.colour`
computes on boxes, blocks and gathered pixels (for speed): the test reference.

``reference_rg_chromaticity`` is the formula on the whole image at once; ``reference_shaded_fruit``
tests every pixel of the image (no bounding box, per-pixel fancy indexing), as the first version
of :func:`vinejax.vision.colour.shaded_fruit` did; both take the local reference colour from
:func:`vinejax.vision.colour.fruit_reference`.
"""

from __future__ import annotations

import cv2
import numpy as np

from vinejax.vision.colour import TOMATO, ColourModel, fruit_reference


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
