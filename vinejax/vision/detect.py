"""One RGB image → :class:`~vinejax.features.TrussFeatures` (segment, crop, tomatoes, peduncle)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vinejax import polyline
from vinejax.checks import PX_PER_MM_RANGE
from vinejax.errors import ImageError, InputError
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.vision.crop import (
    RotatedCrop,
    components,
    disk,
    drop_small,
    fill_small_holes,
    open_close,
    rotated_crop,
)
from vinejax.vision.params import VisionParams
from vinejax.vision.peduncle import PeduncleResult, find_peduncle
from vinejax.vision.segment import Segmentation, astar_threshold, hue_threshold, truss_mask
from vinejax.vision.tomatoes import TomatoResult, detect_tomatoes

#: Smallest image side accepted, px.
MIN_SIDE_PX = 64


def load_image(path: str | Path) -> np.ndarray:
    """Read an image file as RGB uint8 ``(H, W, 3)``, turned upright by its EXIF orientation tag
    (a phone JPEG; camera PNGs have none), 16-bit images scaled to 8 bits, alpha dropped.

    Raises:
        ImageError: missing or unreadable file, greyscale image, or smaller than 64 px.
    """
    p = Path(path)
    if p.is_dir():
        raise ImageError(f"{p}: is a folder, not an image file")
    if not p.is_file():
        raise ImageError(f"{p}: no such file")
    data = np.fromfile(str(p), dtype=np.uint8)
    # OpenCV logs its own "[ERROR] ... broken or malformed" line for corrupt files; ours says it.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        # IMREAD_COLOR applies the EXIF orientation (IMREAD_UNCHANGED would not); ANYDEPTH keeps
        # 16 bits. Greyscale files come back as R = G = B and are refused by check_image.
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH) if data.size else None
    finally:
        cv2.utils.logging.setLogLevel(level)
    if bgr is None:
        raise ImageError(f"{p}: not a readable image")
    if bgr.ndim == 2 or (bgr.ndim == 3 and bgr.shape[2] == 1):
        raise ImageError(f"{p}: greyscale image; detection needs colour (RGB)")
    if bgr.dtype != np.uint8:  # 16-bit PNGs: scale to 8 bits
        bgr = (bgr.astype(np.float64) / np.iinfo(bgr.dtype).max * 255).round().astype(np.uint8)
    rgb = cv2.cvtColor(bgr[..., :3], cv2.COLOR_BGR2RGB)
    try:
        check_image(rgb)
    except ImageError as e:
        raise ImageError(f"{p}: {e}") from None
    return rgb


def check_image(image: Any) -> np.ndarray:
    """Validate an RGB uint8 ``(H, W, 3)`` array; raises :class:`ImageError` naming the problem."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        raise ImageError("greyscale image; detection needs colour (RGB)")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8, got {image.dtype}")
    h, w = image.shape[:2]
    if min(h, w) < MIN_SIDE_PX:
        raise ImageError(f"image too small ({w}×{h} px; at least {MIN_SIDE_PX} px per side)")
    sub = image[::7, ::7].astype(np.int16)
    if np.abs(sub[..., 0] - sub[..., 1]).max() <= 2 and np.abs(sub[..., 1] - sub[..., 2]).max() <= 2:
        raise ImageError("greyscale image (R = G = B); detection needs colour")
    return image


def check_px_per_mm(px_per_mm: Any, image_shape: tuple[int, ...], p: VisionParams) -> float:
    """Validate the image scale; raises :class:`InputError` for a non-number or absurd value."""
    try:
        ppm = float(px_per_mm)
    except (TypeError, ValueError):
        raise InputError(f"px_per_mm must be a number, got {px_per_mm!r}") from None
    lo, hi = PX_PER_MM_RANGE
    if not (math.isfinite(ppm) and lo <= ppm <= hi):
        raise InputError(f"px_per_mm = {px_per_mm} is outside the plausible range {lo}–{hi} px/mm")
    if 2 * p.radius_min_mm * ppm > min(image_shape[:2]):
        raise InputError(f"px_per_mm = {ppm:g} makes the smallest tomato ({2 * p.radius_min_mm:g} mm) "
                         f"larger than the image")
    return ppm


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        t = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (t - self._t)
        self._t = t


def segment_crop(crop_rgb: np.ndarray, thr, ppm: float, p: VisionParams) -> Segmentation:
    """Masks of a cropped RGB image (uint8 {0, 255}, crop frame)."""
    hsv = cv2.cvtColor(crop_rgb, cv2.COLOR_RGB2HSV_FULL)
    truss = open_close(truss_mask(hsv, thr, p.min_saturation), p.open_mm * ppm, p.close_mm * ppm)
    labels, areas = components(truss)
    if len(areas):
        truss = np.where(labels == 1 + int(np.argmax(areas)), 255, 0).astype(np.uint8)
    a = cv2.cvtColor(crop_rgb, cv2.COLOR_RGB2Lab)[..., 1]
    _, _, a_thr = astar_threshold(a, truss)
    red = cv2.threshold(a, a_thr, 255, cv2.THRESH_BINARY)[1]
    tomato = open_close(cv2.bitwise_and(red, truss), p.tomato_open_mm * ppm, p.close_mm * ppm)
    stem = cv2.bitwise_and(truss, cv2.bitwise_not(red))
    stem = drop_small(open_close(stem, 0.5 * ppm, 0.7 * ppm), p.stem_min_area_mm2 * ppm**2)
    stem = fill_small_holes(stem, 0.5 * p.stem_min_area_mm2 * ppm**2)
    return Segmentation(truss, tomato, stem, a_thr)


def detect(image_rgb: np.ndarray, px_per_mm: float, *, image_name: str | None = None,
           params: VisionParams | dict | None = None, debug: dict | None = None) -> TrussFeatures:
    """Detect the truss in one image.

    Args:
        image_rgb: RGB uint8 ``(H, W, 3)``.
        px_per_mm: image scale at the truss, px/mm.
        image_name: stored in the result (``features.image``).
        params: :class:`VisionParams` or a dict of overrides.
        debug: if a dict is given, it receives the intermediate results (crop, masks, candidates).
    Returns:
        :class:`TrussFeatures` in original-image pixels, ``status`` one of ``ok``, ``no_truss``,
        ``no_tomatoes``, ``no_peduncle``, ``several_trusses`` (separate trusses in view:
        features of the largest one, ``extra["warnings"]`` says so), with
        ``timing_ms`` per step (``segment``, ``tomatoes``, ``peduncle``). ``grasp`` is not planned.
    Raises:
        ImageError: not an RGB uint8 image, greyscale, or smaller than 64 px.
        InputError: px_per_mm not a plausible number; unknown parameter.
    """
    p = params if isinstance(params, VisionParams) else VisionParams.from_dict(params)
    check_image(image_rgb)
    ppm = check_px_per_mm(px_per_mm, image_rgb.shape, p)
    h, w = image_rgb.shape[:2]
    out = TrussFeatures(px_per_mm=ppm, image=image_name, image_size=(w, h),
                        grasp=Grasp2D(False, reason="not planned"))
    timer = _Timer()
    warnings: list[str] = []

    # 1. Truss blob on the full image (hue only), then a rotated crop around it.
    hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV_FULL)
    thr = hue_threshold(hsv, p.min_saturation)
    min_area = p.min_truss_area_mm2 * ppm**2
    blob = None
    if np.rad2deg(thr.gap) >= p.min_hue_gap_deg:
        coarse = open_close(truss_mask(hsv, thr, p.min_saturation), p.open_mm * ppm, p.close_mm * ppm)
        # Parts closer than blob_gap_mm belong together (a tomato whose pedicel is hidden).
        labels, _ = components(cv2.dilate(coarse, disk(0.5 * p.blob_gap_mm * ppm)))
        areas = np.bincount(labels[coarse > 0], minlength=labels.max() + 1)[1:]
        if len(areas) and areas.max() >= min_area:
            order = np.argsort(-areas)
            blob = np.where(labels == 1 + order[0], coarse, 0).astype(np.uint8)
            if len(areas) > 1 and areas[order[1]] >= max(min_area, 0.3 * areas[order[0]]):
                warnings.append("several trusses in view; features of the largest")
    if blob is None:
        timer.lap("segment")
        out.status, out.timing_ms = "no_truss", timer.ms
        out.extra["reason"] = "no truss-coloured blob large enough against the belt"
        return out
    crop = rotated_crop(blob, p.crop_margin_mm * ppm)
    crop_rgb = crop.warp(image_rgb)
    seg = segment_crop(crop_rgb, thr, ppm, p)
    timer.lap("segment")

    # 2. Tomatoes on the red channel (bright tomatoes, dark belt and stem, dark shadows between).
    toms = detect_tomatoes(np.ascontiguousarray(crop_rgb[..., 0]), seg.tomato, ppm, p)
    timer.lap("tomatoes")

    # 3. Peduncle on the stem skeleton.
    ped = find_peduncle(seg.stem, toms.centers, toms.radii, ppm, p)
    timer.lap("peduncle")

    _to_original(out, crop, toms, ped)
    if _second_peduncle(ped, ppm, p):  # a hint only: a broken or forked stem looks alike
        out.extra.setdefault("notes", []).append("a long stem besides the peduncle: two trusses may touch")
    n_far = _tomatoes_far_from_peduncle(out, p.foreign_gap_mm * ppm)
    if n_far >= p.foreign_count:
        warnings.append(f"{n_far} tomatoes hang more than {p.foreign_gap_mm:g} mm from the "
                        "peduncle: two trusses touch; features of one of them")
    if len(out.radii) == 0:
        out.status, out.extra["reason"] = "no_tomatoes", "no circle passed the tomato tests"
    elif len(out.peduncle) == 0:
        out.status, out.extra["reason"] = "no_peduncle", "no stem path found"
    elif warnings:
        out.status = "several_trusses"
    if warnings:
        out.extra["warnings"] = warnings
    out.timing_ms = timer.ms
    if debug is not None:
        debug.update(crop=crop, crop_rgb=crop_rgb, seg=seg, tomatoes=toms, peduncle=ped, hue=thr)
    return out


def _to_original(out: TrussFeatures, crop: RotatedCrop, toms: TomatoResult, ped: PeduncleResult) -> None:
    scale = float(np.sqrt(abs(np.linalg.det(crop.M[:, :2]))))  # 1 for a pure rotation
    out.centers = crop.to_original(toms.centers)
    out.radii = np.asarray(toms.radii, float) / scale
    out.peduncle = crop.to_original(ped.path)
    out.junctions = crop.to_original(ped.junctions)
    out.ends = crop.to_original(ped.ends)
    out.branches = [crop.to_original(b) for b in ped.branches]
    out.extra["tails"] = [[float(x), float(y)] for x, y in crop.to_original(ped.tails)]


def _tomatoes_far_from_peduncle(f: TrussFeatures, gap_px: float) -> int:
    """How many tomatoes have their rim more than ``gap_px`` from the peduncle polyline (px, any
    frame): they cannot hang from it on a pedicel."""
    path = np.asarray(f.peduncle, float)
    if len(path) < 2 or len(f.radii) == 0:
        return 0
    dist = polyline.distance(path, f.centers)                                  # (N,)
    return int(np.sum(dist - np.asarray(f.radii, float) > gap_px))


def _second_peduncle(ped: PeduncleResult, ppm: float, p: VisionParams) -> bool:
    """True when, without the peduncle, the stem graph still holds a peduncle-long path: the
    stem of a second truss touching this one (pedicels are shorter)."""
    if len(ped.path) == 0:
        return False
    main = polyline.length(ped.path)
    return ped.second_length >= max(p.second_stem_mm * ppm, 0.5 * main)
