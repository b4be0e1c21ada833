"""Tomato detection: circle Hough transform on a blurred grey image, then a choice of circles.

``cv2.HoughCircles`` is asked for many candidates (radius bounds in mm through ``px_per_mm``,
minimum centre distance). Each candidate is scored by how much of its rim lies on an edge
(Canny of the same image, or of the tomato segment's outline) and kept if at least half of its
disk lies on the tomato segment (the paper's filter). Candidates are then accepted greedily,
best rim support first, while they explain tomato pixels that no accepted circle explains yet:
a circle bridging two touching tomatoes covers little that is new and is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.vision.params import VisionParams

_RIM_SAMPLES = 72


@dataclass
class TomatoResult:
    """Detected tomatoes in crop pixels.

    Attributes:
        centers: ``(N, 2)`` px.
        radii: ``(N,)`` px.
        candidates: ``(C, 3)`` all Hough candidates ``(x, y, r)`` before the choice.
    """

    centers: np.ndarray
    radii: np.ndarray
    candidates: np.ndarray


def hough_candidates(grey: np.ndarray, px_per_mm: float, p: VisionParams) -> np.ndarray:
    """``(C, 3)`` circle candidates ``(x, y, r)`` px of a blurred uint8 image (H, W)."""
    rmin = int(np.floor(p.radius_min_mm * px_per_mm))
    rmax = int(np.ceil(p.radius_max_mm * px_per_mm))
    circles = cv2.HoughCircles(
        grey, cv2.HOUGH_GRADIENT, dp=p.hough_dp, minDist=p.min_dist_factor * rmin * 0.5,
        param1=p.canny_high, param2=p.hough_votes, minRadius=rmin, maxRadius=rmax,
    )
    if circles is None:
        return np.zeros((0, 3))
    return np.asarray(circles, float).reshape(-1, circles.shape[-1])[:, :3]


def disk_fraction(mask: np.ndarray, circles: np.ndarray, stride: int = 2) -> np.ndarray:
    """``(C,)`` fraction of each circle's disk (sampled on a ``stride`` grid) on ``mask`` != 0.

    Pixels outside the image count as off the mask.
    """
    H, W = mask.shape
    out = np.zeros(len(circles))
    for i, (x, y, r) in enumerate(circles):
        x0, x1 = int(np.floor(x - r)), int(np.ceil(x + r)) + 1
        y0, y1 = int(np.floor(y - r)), int(np.ceil(y + r)) + 1
        gx, gy = np.meshgrid(np.arange(x0, x1, stride), np.arange(y0, y1, stride))
        inside = (gx - x) ** 2 + (gy - y) ** 2 <= r * r
        n = inside.sum()
        ok = inside & (gx >= 0) & (gx < W) & (gy >= 0) & (gy < H)
        out[i] = (mask[gy[ok], gx[ok]] > 0).sum() / max(n, 1)
    return out


def rim_support(edge_dist: np.ndarray, circles: np.ndarray, tol_px: float) -> np.ndarray:
    """``(C,)`` fraction of rim samples within ``tol_px`` of an edge (``edge_dist`` = distance
    transform of the edge-free pixels, float32 (H, W))."""
    H, W = edge_dist.shape
    t = np.linspace(0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)
    xs = circles[:, :1] + circles[:, 2:3] * np.cos(t)[None]
    ys = circles[:, 1:2] + circles[:, 2:3] * np.sin(t)[None]
    xi = np.clip(np.round(xs).astype(int), 0, W - 1)
    yi = np.clip(np.round(ys).astype(int), 0, H - 1)
    return (edge_dist[yi, xi] <= tol_px).mean(1)


def choose_circles(candidates: np.ndarray, tomato: np.ndarray, edge_dist: np.ndarray,
                   px_per_mm: float, p: VisionParams) -> np.ndarray:
    """Indices of the accepted candidates (see module docstring)."""
    if len(candidates) == 0:
        return np.zeros(0, int)
    on_mask = disk_fraction(tomato, candidates)
    support = rim_support(edge_dist, candidates, 1.5 * px_per_mm)
    score = support * candidates[:, 2]  # edge pixels on the rim, like a Hough vote
    order = [i for i in np.argsort(-score) if on_mask[i] >= p.min_overlap]
    covered = np.zeros_like(tomato)
    chosen: list[int] = []
    for i in order:
        x, y, r = candidates[i]
        if any(np.hypot(x - candidates[j, 0], y - candidates[j, 1]) < 0.7 * (r + candidates[j, 2])
               for j in chosen):
            continue
        new = cv2.bitwise_and(tomato, cv2.bitwise_not(covered))
        if disk_fraction(new, candidates[i:i + 1])[0] < p.min_overlap:
            continue
        chosen.append(int(i))
        cv2.circle(covered, (int(round(x)), int(round(y))), int(round(r)), 255, -1)
    return np.array(chosen, int)


def detect_tomatoes(channel: np.ndarray, tomato: np.ndarray, px_per_mm: float,
                    p: VisionParams) -> TomatoResult:
    """Tomatoes of one crop.

    Args:
        channel: uint8 (H, W) grey image in which tomatoes are bright or dark against their
            surroundings (not a mask).
        tomato: uint8 (H, W) tomato segment {0, 255}.
        px_per_mm: image scale.
    """
    blurred = cv2.GaussianBlur(channel, (0, 0), p.blur_mm * px_per_mm)
    cand = hough_candidates(blurred, px_per_mm, p)
    edges = cv2.Canny(blurred, p.canny_high / 2, p.canny_high)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    idx = choose_circles(cand, tomato, edge_dist, px_per_mm, p)
    chosen = cand[idx] if len(idx) else np.zeros((0, 3))
    return TomatoResult(chosen[:, :2].copy(), chosen[:, 2].copy(), cand)
