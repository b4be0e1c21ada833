"""Grasp overlay like the paper's grasp figure: feasible candidates as black lines across the
stem, the chosen grasp as a red box (the two finger footprints), drawn with OpenCV."""

from __future__ import annotations

import math

import cv2
import numpy as np

from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry.gripper import GripperParams

_BLACK, _RED, _GREEN = (0, 0, 0), (220, 20, 20), (0, 100, 0)
_PURPLE, _GREY, _LIGHT = (128, 0, 160), (90, 90, 90), (80, 170, 80)


def _canvas(features: TrussFeatures) -> np.ndarray:
    if features.image_size is not None:
        w, h = features.image_size
    else:
        pts = [np.asarray(features.centers).reshape(-1, 2) + np.asarray(features.radii).reshape(-1, 1),
               np.asarray(features.peduncle).reshape(-1, 2)]
        hi = np.concatenate(pts).max(0) if sum(len(p) for p in pts) else np.array([640, 480])
        w, h = int(hi[0]) + 50, int(hi[1]) + 50
    return np.full((int(h), int(w), 3), 255, np.uint8)


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def finger_boxes(xy: np.ndarray, angle: float, gripper: GripperParams, px_per_mm: float) -> list[np.ndarray]:
    """Corners ``(4, 2)`` px of the two finger footprints of a grasp (closing direction ``angle``)."""
    n = np.array([math.cos(angle), math.sin(angle)])       # closing direction
    t = np.array([-n[1], n[0]])                             # along the stem
    hw = 0.5 * gripper.finger_width_mm * px_per_mm
    a = 0.5 * gripper.opening_mm * px_per_mm
    b = a + gripper.finger_thickness_mm * px_per_mm
    boxes = []
    for sgn in (1.0, -1.0):
        boxes.append(np.array([xy + u * t + sgn * v * n for u, v in ((-hw, a), (hw, a), (hw, b), (-hw, b))]))
    return boxes


def draw_grasp(image_rgb: np.ndarray | None, features: TrussFeatures, grasp: Grasp2D | None, *,
               candidates: tuple[np.ndarray, np.ndarray] | None = None,
               gripper: GripperParams | None = None) -> np.ndarray:
    """Draw the truss model, feasible candidates and the chosen grasp.

    Args:
        image_rgb: ``(H, W, 3)`` uint8 RGB to draw on (copied), or None for a white canvas.
        features: the truss (px).
        grasp: the chosen grasp (red box) or None.
        candidates: ``(xy (M, 2) px, angle (M,) rad)`` of feasible candidates (black lines).
        gripper: footprint for the box and line lengths; default PincherX 150.

    Returns:
        RGB uint8 image.
    """
    g = gripper or GripperParams.default()
    img = _canvas(features) if image_rgb is None else np.ascontiguousarray(image_rgb, np.uint8).copy()
    ppm = float(features.px_per_mm)
    for c, r in zip(np.asarray(features.centers).reshape(-1, 2), np.asarray(features.radii).reshape(-1)):
        cv2.circle(img, _pt(c), int(round(r)), _GREY, 1, cv2.LINE_AA)
    for b in features.branches:
        b = np.asarray(b).reshape(-1, 2)
        if len(b) >= 2:
            cv2.polylines(img, [np.round(b).astype(np.int32)], False, _LIGHT, 2, cv2.LINE_AA)
    ped = np.asarray(features.peduncle).reshape(-1, 2)
    if len(ped) >= 2:
        cv2.polylines(img, [np.round(ped).astype(np.int32)], False, _GREEN, 3, cv2.LINE_AA)
    for j in np.asarray(features.junctions).reshape(-1, 2):
        cv2.circle(img, _pt(j), 5, _PURPLE, -1, cv2.LINE_AA)
    com = features.com
    if com is not None:
        cv2.circle(img, _pt(com), 8, _BLACK, 2, cv2.LINE_AA)
        cv2.drawMarker(img, _pt(com), _BLACK, cv2.MARKER_CROSS, 16, 2)
    if candidates is not None:
        half = 0.5 * g.opening_mm * ppm
        for p, a in zip(*candidates):
            d = half * np.array([math.cos(a), math.sin(a)])
            cv2.line(img, _pt(p - d), _pt(p + d), _BLACK, 1, cv2.LINE_AA)
    if grasp is not None and grasp.found:
        opening = grasp.opening_mm
        if isinstance(opening, (int, float)) and 0 < opening <= g.opening_mm:
            g = g.with_(opening_mm=float(opening))      # the variant the planner chose
        xy = np.asarray(grasp.xy, float)
        for box in finger_boxes(xy, grasp.angle, g, ppm):   # the two fingers, filled
            cv2.fillPoly(img, [np.round(box).astype(np.int32)], _RED, cv2.LINE_AA)
        n = np.array([math.cos(grasp.angle), math.sin(grasp.angle)])
        t = np.array([-n[1], n[0]])
        hw = 0.5 * g.finger_width_mm * ppm
        b = (0.5 * g.opening_mm + g.finger_thickness_mm) * ppm
        outer = np.array([xy + u * t + v * n for u, v in ((-hw, -b), (hw, -b), (hw, b), (-hw, b))])
        cv2.polylines(img, [np.round(outer).astype(np.int32)], True, _RED, 2, cv2.LINE_AA)
    return img
