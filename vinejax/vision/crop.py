"""Truss blob, rotated-rectangle crop, and the exact map between crop and original pixels.

The crop is an affine warp ``p_crop = M @ [x, y, 1]`` of the original image; every point found in
the crop goes back through the inverse of the same ``M``, so outputs land exactly in the original
frame. Masks are never interpolated: they are computed in the crop from the warped colour image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def disk(radius_px: float) -> np.ndarray:
    """Elliptic structuring element of the given radius (at least 3×3), uint8."""
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def open_close(mask: np.ndarray, open_px: float, close_px: float) -> np.ndarray:
    """Closing (fills highlights and small gaps) then opening (drops specks); uint8 {0, 255}."""
    out = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, disk(close_px)) if close_px >= 0.5 else mask
    return cv2.morphologyEx(out, cv2.MORPH_OPEN, disk(open_px)) if open_px >= 0.5 else out


def equal_to(image: np.ndarray, value: int, op: int = cv2.CMP_EQ) -> np.ndarray:
    """uint8 {0, 255} mask of the pixels of a one-channel ``image`` equal to ``value`` (or in
    the relation ``op``, a ``cv2.CMP_*`` flag)."""
    return cv2.compare(image, value, op)  # type: ignore[call-overload]  # a scalar is fine


def components(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Connected components (8-connected) of a binary mask: ``(labels (H, W) int32, areas (n,))``
    with label 0 = background and ``areas[i]`` the pixel count of label ``i + 1``."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return labels, stats[1:, cv2.CC_STAT_AREA].astype(np.int64)


def drop_small(mask: np.ndarray, min_area_px: float) -> np.ndarray:
    """``mask`` without its connected components smaller than ``min_area_px`` pixels."""
    labels, areas = components(mask)
    keep = np.concatenate([[0], np.where(areas >= min_area_px, 255, 0)]).astype(np.uint8)
    return keep[labels]


@dataclass(frozen=True)
class RotatedCrop:
    """An affine crop of an image.

    Attributes:
        M: ``(2, 3)`` float64 map from original to crop pixels, ``p_crop = M[:, :2] @ p + M[:, 2]``.
        size: crop ``(width, height)`` in px.
        angle: rotation of the crop relative to the original, radians.
    """

    M: np.ndarray
    size: tuple[int, int]
    angle: float

    @property
    def M_inv(self) -> np.ndarray:
        """``(2, 3)`` map from crop to original pixels."""
        return cv2.invertAffineTransform(self.M)

    def to_crop(self, pts: np.ndarray) -> np.ndarray:
        """Original ``(N, 2)`` px → crop ``(N, 2)`` px."""
        p = np.asarray(pts, float).reshape(-1, 2)
        return p @ self.M[:, :2].T + self.M[:, 2]

    def to_original(self, pts: np.ndarray) -> np.ndarray:
        """Crop ``(N, 2)`` px → original ``(N, 2)`` px (exact inverse of :meth:`to_crop`)."""
        Mi = self.M_inv
        p = np.asarray(pts, float).reshape(-1, 2)
        return p @ Mi[:, :2].T + Mi[:, 2]

    def warp(self, image: np.ndarray, nearest: bool = False, mirror: bool = False) -> np.ndarray:
        """The crop of ``image`` (any channel count). Pixels outside the image are black (no
        hue, so background), never copies of a truss cut by the image border; with ``mirror``,
        the image mirrored at its border (for a grey image in which a fruit cut by the border
        should keep a round outline, not end on a straight edge)."""
        flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        mode = cv2.BORDER_REFLECT if mirror else cv2.BORDER_CONSTANT
        return cv2.warpAffine(image, self.M, self.size, flags=flags, borderMode=mode, borderValue=0)


def rotated_crop(blob: np.ndarray, margin_px: float) -> RotatedCrop:
    """Crop aligned with the minimum-area rectangle of the non-zero pixels of ``blob`` (H, W).

    The rectangle's long side becomes the crop's x axis; ``margin_px`` is added on every side.
    """
    # The outlines are traced in the blob's bounding box, one pixel larger on every side
    # (background all round: the same outlines, in the same order, as on the whole image).
    bx, by, bw, bh = cv2.boundingRect(blob)
    x0, y0 = max(0, bx - 1), max(0, by - 1)
    sub = blob[y0:min(blob.shape[0], by + bh + 1), x0:min(blob.shape[1], bx + bw + 1)]
    contours, _ = cv2.findContours(np.ascontiguousarray(sub), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE,
                                   offset=(x0, y0))
    (cx, cy), (w, h), ang_deg = cv2.minAreaRect(np.vstack(contours))
    if h > w:  # make the long side horizontal
        w, h, ang_deg = h, w, ang_deg - 90.0
    ang_deg = (ang_deg + 90.0) % 180.0 - 90.0  # a rectangle is symmetric: keep |angle| <= 90 deg
    ang = np.deg2rad(ang_deg)
    W, H = int(np.ceil(w + 2 * margin_px)), int(np.ceil(h + 2 * margin_px))
    c, s = np.cos(ang), np.sin(ang)
    # Rotate by -ang about the rectangle centre, then move that centre to the crop centre.
    R = np.array([[c, s], [-s, c]])
    t = np.array([W / 2.0, H / 2.0]) - R @ np.array([cx, cy])
    return RotatedCrop(np.hstack([R, t[:, None]]), (W, H), float(ang))


def fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """``mask`` with its enclosed holes smaller than ``max_area_px`` filled (uint8 {0, 255}).

    A ring in the stem segment (a calyx around a speck of red) would otherwise skeletonise into
    a loop.
    """
    inv = cv2.bitwise_not(mask)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    H, W = mask.shape
    x, y, w, h, area = (stats[:, i] for i in range(5))
    inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H) & (area < max_area_px)
    inner[0] = False
    fill = np.where(inner, 255, 0).astype(np.uint8)[np.asarray(labels, dtype=np.int32)]
    return cv2.bitwise_or(mask, fill)
