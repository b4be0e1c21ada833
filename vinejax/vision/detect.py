"""One RGB image → :class:`~vinejax.features.TrussFeatures` of every truss in view (scale, colour
classes, truss blobs, and per blob: rotated crop, tomatoes, peduncle)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vinejax import checks, polyline
from vinejax.checks import PX_PER_MM_RANGE
from vinejax.errors import ImageError, InputError
from vinejax.features import Grasp2D, TrussFeatures, with_chosen_truss
from vinejax.vision.colour import (
    STEM,
    TOMATO,
    ColourModel,
    denoised,
    fit_colour_model,
    on_truss_background,
    round_fruit,
    shaded_fruit,
)
from vinejax.vision.crop import (
    RotatedCrop,
    components,
    dilate_disk,
    disk,
    drop_small,
    equal_to,
    fill_small_holes,
    label_areas,
    open_close,
    rotated_crop,
)
from vinejax.vision.params import VisionParams
from vinejax.vision.peduncle import PeduncleResult, find_peduncle
from vinejax.vision.scale import scale_from_tomatoes
from vinejax.vision.segment import (
    Segmentation,
    astar_threshold,
    hue_threshold,
    truss_mask,
)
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
    if is_greyscale(image) and not is_featureless(image):
        raise ImageError("greyscale image (R = G = B); detection needs colour")
    return image


def is_featureless(image: np.ndarray, min_step: float = 5.0, max_share: float = 0.002) -> bool:
    """True when almost no pixel of an RGB uint8 image ``(H, W, 3)`` (less than ``max_share``)
    has a brightness gradient above ``min_step`` levels per pixel (at about 320 px across, after
    a 1 px blur): a plain surface and nothing on it. A dark sheet of paper can come out of a
    JPEG with R = G = B exactly (its chroma quantised away); with nothing in view it is an
    empty scene (``no_truss``), not a greyscale photo, which shows objects' edges."""
    g = image[..., 1]
    step = max(1, int(round(max(g.shape) / 320)))
    g = cv2.GaussianBlur(np.ascontiguousarray(g[::step, ::step]).astype(np.float32), (0, 0), 1.0)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return float(np.mean(cv2.magnitude(gx, gy) > 8.0 * min_step)) < max_share


def is_greyscale(image: np.ndarray) -> bool:
    """True when an RGB uint8 image ``(H, W, 3)`` has R = G = B at every pixel: a greyscale image
    stored as RGB (a grey PNG or JPEG read as colour). A colour photo of a near-neutral scene
    (grey, white or black paper) is not: noise, demosaicing and white balance leave the channels
    a little apart, and such an image is examined (and gives ``no_truss`` when nothing is there);
    :func:`check_image` refuses only a greyscale image that is not :func:`is_featureless`."""
    sub = image[::7, ::7]
    if not (np.array_equal(sub[..., 0], sub[..., 1]) and np.array_equal(sub[..., 1], sub[..., 2])):
        return False  # the quick answer for any colour photo
    return bool(np.array_equal(image[..., 0], image[..., 1]) and np.array_equal(image[..., 1], image[..., 2]))


def check_px_per_mm(px_per_mm: Any, image_shape: tuple[int, ...], p: VisionParams) -> float:
    """Validate the image scale; raises :class:`InputError` for a non-number, a value outside
    :data:`~vinejax.checks.PX_PER_MM_RANGE`, or one that makes the smallest tomato larger than the image."""
    ppm = checks.px_per_mm(px_per_mm)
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
    """Masks of a cropped RGB image by the hue / a* k-means baseline (uint8 {0, 255}, crop frame)."""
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


def segment_crop_colour(crop_cls: np.ndarray, region: np.ndarray, a_threshold: float, ppm: float,
                        p: VisionParams) -> Segmentation:
    """Masks of a crop from its colour classes ``crop_cls`` (uint8, :mod:`vinejax.vision.colour`),
    restricted to ``region`` (the truss's own blob, so a neighbour reaching into the rotated
    rectangle is left out); crop frame."""
    tomato_raw = cv2.bitwise_and(equal_to(crop_cls, TOMATO), region)
    stem_raw = cv2.bitwise_and(equal_to(crop_cls, STEM), region)
    truss = open_close(cv2.bitwise_or(tomato_raw, stem_raw), p.open_mm * ppm, p.close_mm * ppm)
    tomato = open_close(cv2.bitwise_and(tomato_raw, truss), p.tomato_open_mm * ppm, p.close_mm * ppm)
    # Dark or blurred stem pixels (a thin pedicel in shade) lack a trusted hue: inside the
    # closed truss, whatever is not tomato-red is stem.
    stem = cv2.bitwise_and(cv2.bitwise_and(truss, region), cv2.bitwise_not(tomato_raw))
    stem = drop_small(open_close(stem, 0.5 * ppm, 0.7 * ppm), p.stem_min_area_mm2 * ppm**2)
    stem = fill_small_holes(stem, 0.5 * p.stem_min_area_mm2 * ppm**2)
    return Segmentation(truss, tomato, stem, a_threshold)


@dataclass
class _Blob:
    """One truss-coloured blob of the working image (all masks uint8 {0, 255}, working frame).

    ``mask``: its truss pixels; ``region``: the blob grown by half the blob gap (tomato pixels
    come from here); ``owner``: the part whose stem and tomato centres belong to this truss
    (the region itself, or its share when touching trusses were separated); ``stem``: the stem
    class inside the region; ``split``: made by :func:`_split_by_stems`; ``box``: ``(rows,
    cols)`` slices holding every non-zero pixel of the region (None: the whole image).
    """

    mask: np.ndarray
    region: np.ndarray
    owner: np.ndarray
    stem: np.ndarray
    area: int
    split: bool = False
    box: tuple[slice, slice] | None = None

    def rect(self, mask: np.ndarray) -> tuple[int, int, int, int]:
        """``cv2.boundingRect`` ``(x, y, w, h)`` of one of the blob's masks, found in its box."""
        x, y, w, h = cv2.boundingRect(mask if self.box is None else mask[self.box])
        if self.box is None:
            return x, y, w, h
        return (x + self.box[1].start, y + self.box[0].start, w, h) if w else (0, 0, 0, 0)


def _colour_blobs(work: np.ndarray, ppm: float, p: VisionParams, shared: dict | None = None, noise: float = 0.0
                  ) -> tuple[list[_Blob], ColourModel, np.ndarray, np.ndarray | None]:
    """Truss blobs of the working image by the colour classes, largest first (at most
    ``max_trusses``; a blob needs half a small tomato's worth of solid tomato pixels), the
    model, and the working image's class map and redness (both uint8 ``(H, W)``). ``noise``:
    the noise left in a smoothed noisy image (:func:`~vinejax.vision.colour.denoised`).

    ``shared``: a dict kept between calls on the same image at several scales; the colour model,
    classes and redness depend on the working image alone, and are computed once while the
    working image is that same array (an image at or below the working resolution)."""
    if shared is not None and shared.get("work") is work:
        model, cls, warm = shared["model"], shared["cls"], shared["warm"]
    else:
        model = fit_colour_model(work, noise=noise)
        bal = model.balance(work)
        warm = model.warm_box(bal)  # outside it, class 0 and redness 0
        cls = model.classes(bal, warm)
        if shared is not None:
            shared.clear()
            shared.update(work=work, model=model, cls=cls, warm=warm)
    raw_full = equal_to(cls, 0, cv2.CMP_NE)
    n_raw = int(np.count_nonzero(raw_full))
    if n_raw > p.max_speckle_share * raw_full.size:
        # Truss colour in a large share of the image that an opening removes: speckle (sensor
        # noise, clutter), not fruit and stems, which are solid.
        n_solid = int(np.count_nonzero(cv2.morphologyEx(raw_full, cv2.MORPH_OPEN, disk(p.open_mm * ppm))))
        if n_solid < 0.5 * n_raw:
            return [], model, cls, None
    cls = shaded_fruit(work, cls, model, p.radius_min_mm * ppm)
    cls = round_fruit(work, cls, model, p.radius_min_mm * ppm, p.radius_max_mm * ppm)
    raw_full = equal_to(cls, 0, cv2.CMP_NE)
    # The morphology and components run on the truss colours' bounding box, grown by the reach
    # of the operations (the same masks as on the whole image, at a fraction of the cost).
    box = _grown_box(raw_full, [p.close_mm * ppm, p.close_mm * ppm, p.open_mm * ppm, p.open_mm * ppm,
                                0.5 * p.blob_gap_mm * ppm, p.tomato_open_mm * ppm, p.tomato_open_mm * ppm])
    sub = cls[box]
    tomato, stem = equal_to(sub, TOMATO), equal_to(sub, STEM)
    truss = open_close(raw_full[box], p.open_mm * ppm, p.close_mm * ppm)
    grown = dilate_disk(truss, 0.5 * p.blob_gap_mm * ppm)
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    n -= 1
    areas = np.bincount(labels[truss > 0], minlength=n + 1)[1:]
    # Fruit are solid: only tomato pixels that survive the tomato mask's own opening (as each
    # crop's is opened) count; a lattice of tomato-coloured specks (a brown floor seen through
    # a crate wall's holes, wood grain in dim light) holds none.
    solid = open_close(tomato, p.tomato_open_mm * ppm, p.close_mm * ppm)
    tom_areas = np.bincount(labels[(solid > 0) & (truss > 0)], minlength=n + 1)[1:]
    min_area = p.min_truss_area_mm2 * ppm**2
    min_tomato = 0.5 * np.pi * (p.radius_min_mm * ppm) ** 2
    keep = [i for i in np.argsort(-areas) if areas[i] >= min_area and tom_areas[i] >= min_tomato]
    blobs, pieces = [], []
    for i in keep[:p.max_trusses]:
        region = equal_to(labels, int(i) + 1)
        x, y, w, h = cv2.boundingRect(region)  # the blob's own box within the box
        bb = (slice(y, y + h), slice(x, x + w))
        region = region[bb]
        masks = [np.zeros(cls.shape, np.uint8) for _ in range(3)]
        at = (slice(box[0].start + y, box[0].start + y + h), slice(box[1].start + x, box[1].start + x + w))
        for full, part in zip(masks, (cv2.bitwise_and(truss[bb], region), region,
                                      cv2.bitwise_and(stem[bb], region))):
            full[at] = part
        pieces.append((at, masks[0][at]))
        blobs.append(_Blob(masks[0], masks[1], masks[1], masks[2], int(areas[i]), box=at))
    if shared is None:
        redness = model.redness(work, warm)
    else:
        if "redness" not in shared:
            shared["redness"] = model.redness(work, warm)
        redness = shared["redness"]
    if model.background_mode is not None and blobs:
        # A wooden bench is about as red as a fruit's shaded side: off the truss segment the
        # circle search's channel is dimmed, so the fruit's outline stays an edge there.
        redness = on_truss_background(redness, pieces, np.pi * (p.radius_min_mm * ppm) ** 2,
                                      p.bench_redness_factor)
    return blobs, model, cls, redness


def _grown_box(mask: np.ndarray, radii_px: list[float]) -> tuple[slice, slice]:
    """Bounding box of the non-zero pixels of ``mask`` (H, W), grown on every side by more than
    the reach of the chained morphological operations with disks of ``radii_px``, clipped to
    the image, its corner at even coordinates. Closings, openings and dilations, and the
    connected components' order (raster order of 2×2 blocks), are then the same in the box as
    on the whole image: nothing outside it can be reached."""
    x, y, w, h = cv2.boundingRect(mask)
    m = 2 * sum(max(1, int(round(r))) for r in radii_px) + 2
    x0, y0 = max(0, x - m) // 2 * 2, max(0, y - m) // 2 * 2
    return slice(y0, min(mask.shape[0], y + h + m)), slice(x0, min(mask.shape[1], x + w + m))


def _split_by_stems(blob: _Blob, ppm: float, p: VisionParams) -> list[_Blob]:
    """Touching trusses of one blob, separated by their stems: every stem component of at least
    ``min_peduncle_area_mm2`` and ``second_stem_mm`` long (a peduncle with its pedicels and
    calyxes) seeds one truss, and each pixel of the blob belongs to the nearest seed. Empty when
    fewer than two seeds (the stems touch, or there is one truss)."""
    x, y, w, h = blob.rect(blob.region)
    box = (slice(y, y + h), slice(x, x + w))
    stem = open_close(blob.stem[box], 0.5 * ppm, 0.7 * ppm)
    n, labels = cv2.connectedComponents(stem, connectivity=8)
    # The boxes of the components large enough to seed a truss (a few), each from its own mask.
    large = np.flatnonzero(label_areas(labels, n)[1:] >= p.min_peduncle_area_mm2 * ppm**2)
    rects = {int(i): cv2.boundingRect(equal_to(labels, int(i) + 1)) for i in large}
    big = [i for i, (_, _, w, h) in rects.items() if np.hypot(w, h) >= p.second_stem_mm * ppm]
    if len(big) < 2:
        return []
    not_seed = np.full(n, 255, np.uint8)  # 0 for the seeds' labels (a look-up, not isin)
    not_seed[np.asarray(big) + 1] = 0
    # Nearest seed of every pixel: distance transform of the non-seed pixels, labelled by the
    # connected component of seed pixels it is nearest to.
    _, nearest = cv2.distanceTransformWithLabels(not_seed[np.asarray(labels, dtype=np.int32)],
                                                 cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_CCOMP)
    out = []
    for i in big:
        sx, sy, sw, sh = rects[i]  # the seed's own box: its pixels' votes
        k = int(np.bincount(nearest[sy:sy + sh, sx:sx + sw][labels[sy:sy + sh, sx:sx + sw] == i + 1]).argmax())
        # The part's masks are empty outside the blob's box: they are made in it.
        mine = cv2.bitwise_and(blob.region[box], equal_to(nearest, k))
        owner, mask, stem = (np.zeros_like(blob.region) for _ in range(3))
        owner[box] = mine
        mask[box] = cv2.bitwise_and(blob.mask[box], mine)
        stem[box] = cv2.bitwise_and(blob.stem[box], mine)
        out.append(_Blob(mask, blob.region, owner, stem, cv2.countNonZero(mask[box]), split=True, box=box))
    return out


def _hue_blobs(work: np.ndarray, ppm: float, p: VisionParams, warnings: list[str]):
    """The baseline's truss blob: the largest non-belt hue blob (one per image)."""
    hsv = cv2.cvtColor(work, cv2.COLOR_RGB2HSV_FULL)
    thr = hue_threshold(hsv, p.min_saturation)
    min_area = p.min_truss_area_mm2 * ppm**2
    if np.rad2deg(thr.gap) < p.min_hue_gap_deg:
        return [], thr
    coarse = open_close(truss_mask(hsv, thr, p.min_saturation), p.open_mm * ppm, p.close_mm * ppm)
    # Parts closer than blob_gap_mm belong together (a tomato whose pedicel is hidden).
    labels, _ = components(dilate_disk(coarse, 0.5 * p.blob_gap_mm * ppm))
    areas = np.bincount(labels[coarse > 0], minlength=labels.max() + 1)[1:]
    if not len(areas) or areas.max() < min_area:
        return [], thr
    order = np.argsort(-areas)
    if len(areas) > 1 and areas[order[1]] >= max(min_area, 0.3 * areas[order[0]]):
        warnings.append("several trusses in view; features of the largest")
    blob = np.where(labels == 1 + order[0], coarse, 0).astype(np.uint8)
    everywhere = np.full_like(blob, 255)
    return [_Blob(blob, everywhere, everywhere, np.zeros_like(blob), int(areas[order[0]]))], thr


def detect(image_rgb: np.ndarray, px_per_mm: float | None = None, *, image_name: str | None = None,
           params: VisionParams | dict | None = None, debug: dict | None = None,
           scale_source: str = "given") -> TrussFeatures:
    """Detect every truss in one image.

    Args:
        image_rgb: RGB uint8 ``(H, W, 3)``.
        px_per_mm: image scale at the truss, px/mm; None: estimated from the tomatoes' size
            (``params.tomato_diameter_mm``), ``scale_source`` then ``tomato_prior``.
        image_name: stored in the result (``features.image``).
        params: :class:`VisionParams` or a dict of overrides.
        debug: if a dict is given, it receives the intermediate results of the chosen truss
            (crop, masks, candidates) and ``blobs``.
        scale_source: where a given ``px_per_mm`` came from (``given``, ``camera``, ``depth``),
            reported as ``extra["scale_source"]``.
    Returns:
        :class:`TrussFeatures` in original-image pixels. ``trusses`` holds one record per truss
        found (tomatoes in a blob of their own), each with its own ``status``; the top-level
        fields describe the one to pick first (:func:`vinejax.features.choose_truss`, reason in
        ``extra["chosen"]``). ``status`` is one of ``ok``, ``no_truss``, ``no_tomatoes``,
        ``no_peduncle``, ``several_trusses`` (two trusses touch and could not be separated:
        features of one, ``extra["warnings"]`` says so) or ``too_complex`` (a work cap was hit:
        a frame of clutter or noise); ``timing_ms`` per step (``segment``, ``tomatoes``,
        ``peduncle``). ``grasp`` is not planned.
    Raises:
        ImageError: not an RGB uint8 image, greyscale, or smaller than 64 px.
        InputError: px_per_mm not a plausible number; unknown parameter.
    """
    p = params if isinstance(params, VisionParams) else VisionParams.from_dict(params)
    if p.segmentation not in ("colour", "hue_kmeans"):
        raise InputError(f"segmentation must be 'colour' or 'hue_kmeans', got {p.segmentation!r}")
    check_image(image_rgb)
    if px_per_mm is not None:
        ppm = check_px_per_mm(px_per_mm, image_rgb.shape, p)
        return _detect_at(image_rgb, ppm, p, image_name, debug, scale_source, [])
    # No scale: a first guess from the tomato segment, then the area-weighted median radius of
    # the fruit found against the prior diameter, until the scale settles (at most three passes).
    t0 = time.perf_counter()
    ppm = initial_scale(image_rgb, p)
    shared: dict = {}  # the passes' work that does not depend on the scale
    for _ in range(3):
        warning = (f"no scale given: {ppm:.3g} px/mm estimated from the tomatoes' size, assuming "
                   f"{p.tomato_diameter_mm:g} mm fruit (give px_per_mm, the camera set-up, or "
                   f"the tomato diameter)")
        out = _detect_at(image_rgb, ppm, p, image_name, debug, "tomato_prior", [warning], shared)
        radii = np.concatenate([np.asarray(t.radii)[~np.asarray(t.truncated, bool)]
                                if len(t.truncated) == len(t.radii) else np.asarray(t.radii)
                                for t in (out.trusses or [out])])
        if len(radii) == 0:
            break
        new = _clip_scale(area_median(radii) / (0.5 * p.tomato_diameter_mm), image_rgb.shape, p)
        if abs(new / ppm - 1.0) < 0.08:
            break
        ppm = new
    out.timing_ms["scale"] = 1e3 * (time.perf_counter() - t0) - sum(out.timing_ms.values())
    return out


def area_median(radii: np.ndarray) -> float:
    """The radius (px) of the circle at the middle of the tomato area: the median of ``radii``
    ``(N,)`` weighted by ``r²``. At a scale that is too coarse the fruit are larger than the
    radius range and come out as several smaller circles each; the weighting lets the circles
    that explain most of the fruit set the scale, not the fragments."""
    r = np.sort(np.asarray(radii, float))
    w = np.cumsum(r * r)
    return float(r[np.searchsorted(w, 0.5 * w[-1])])


def _clip_scale(ppm: float, shape: tuple[int, ...], p: VisionParams) -> float:
    lo, hi = PX_PER_MM_RANGE
    return float(min(np.clip(ppm, lo, hi), min(shape[:2]) / (2 * p.radius_min_mm)))


def initial_scale(image_rgb: np.ndarray, p: VisionParams) -> float:
    """A first scale guess for an image without one (see :mod:`vinejax.vision.scale`); an image
    without fruit gets a scale at which a typical fruit spans 1/8 of the short side."""
    est = scale_from_tomatoes(image_rgb, p.tomato_diameter_mm)
    if est is None:
        est = min(image_rgb.shape[:2]) / (8 * p.tomato_diameter_mm)
    return _clip_scale(est, image_rgb.shape, p)


def _detect_at(image_rgb: np.ndarray, ppm: float, p: VisionParams, image_name: str | None,
               debug: dict | None, scale_source: str, warnings: list[str],
               shared: dict | None = None) -> TrussFeatures:
    """:func:`detect` at a known scale (``ppm`` checked). ``shared``: kept between the passes
    of one image at several scales (see :func:`_colour_blobs`)."""
    timer = _Timer()
    h, w = image_rgb.shape[:2]

    def record() -> TrussFeatures:
        t = TrussFeatures(px_per_mm=ppm, image=image_name, image_size=(w, h),
                          grasp=Grasp2D(False, reason="not planned"))
        t.extra["scale_source"] = scale_source
        return t

    # Work at a resolution fixed by the scale (phone photos are shrunk), report in original px.
    f = min(1.0, p.work_px_per_mm / ppm)
    if f < 0.95:
        work = cv2.resize(image_rgb, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        f = work.shape[1] / w
    else:
        f, work = 1.0, image_rgb
    wppm = ppm * f
    planes = None
    if p.segmentation == "colour":
        work, noise = denoised(work, wppm)  # a noisy (dim, high-gain) photo: colour per pixel is noise
        blobs, model, *planes = _colour_blobs(work, wppm, p, shared, noise)
    else:
        blobs, model = _hue_blobs(work, wppm, p, warnings)
    timer.lap("segment")
    if not blobs:
        out = record()
        out.status, out.timing_ms = "no_truss", timer.ms
        out.extra["reason"] = ("truss colours only as speckle (noise or clutter)" if planes and planes[1] is None
                               else "no truss-coloured blob with tomato colour large enough")
        if warnings:
            out.extra["warnings"] = warnings
        return out

    trusses, debugs = [], []
    typical = float(np.median([b.area for b in blobs]))
    for blob in blobs:
        # Touching trusses are separated by their own stems where those do not touch: at once
        # for a blob much larger than the image's typical one, else when the blob's own result
        # says two trusses may touch (tomatoes far from the peduncle, a second long stem, or
        # fruit enough for two trusses).
        big = len(blobs) >= 3 and blob.area >= 1.6 * typical
        parts = _split_by_stems(blob, wppm, p) if planes and big else []
        res = _detect_parts(parts, work, planes, f, model, ppm, wppm, p, timer, record)
        if res is None:
            t, dbg = _detect_blob(work, planes, f, blob, model, ppm, wppm, p, timer, record())
            signs = t.status == "several_trusses" or bool(t.extra.get("notes"))
            touching = signs or len(t.radii) >= 2 * p.min_split_tomatoes
            tried = bool(planes) and big  # a split tried above found nothing or no trusses
            parts = _split_by_stems(blob, wppm, p) if touching and planes and not tried else []
            res = _detect_parts(parts, work, planes, f, model, ppm, wppm, p, timer, record,
                                whole=None if signs else t) or [(t, dbg)]
        for r, d in res:
            trusses.append(r)
            debugs.append(d)
    with_fruit = [i for i, t in enumerate(trusses) if len(t.radii)]
    idx = with_fruit or [0]
    trusses, debugs = [trusses[i] for i in idx], [debugs[i] for i in idx]
    if warnings:
        for t in trusses:
            t.extra["warnings"] = warnings + t.extra.get("warnings", [])
    if len(trusses) > 1:
        out = with_chosen_truss(TrussFeatures(px_per_mm=ppm, trusses=trusses))
        best = out.extra["chosen"]["index"]
    else:
        out, best = trusses[0], 0
    out.timing_ms = timer.ms
    if debug is not None:
        debug.update(debugs[best])
        debug.update(blobs=blobs, model=model, work_scale=f, hue=model)
    return out


def _detect_parts(parts: list[_Blob], work, planes, f, model, ppm, wppm, p, timer, record,
                  whole: TrussFeatures | None = None):
    """Results of the parts of a separated blob, or None when there are none or a part is no
    truss of its own: a vine truss has several fruit, so a part with fewer than
    ``min_split_tomatoes`` (or without a peduncle) is a piece of one truss whose peduncle a
    fruit hides, and so are parts whose peduncles meet end to end (:func:`_peduncles_meet`).
    ``whole``: the whole blob's result when it shows no sign of two trusses (the split was
    tried for its fruit count alone); then parts whose peduncles its one peduncle runs along
    are one truss too (:func:`_one_peduncle_along`)."""
    if not parts:
        return None
    res = [_detect_blob(work, planes, f, b, model, ppm, wppm, p, timer, record()) for b in parts]
    if not all(len(r.radii) >= p.min_split_tomatoes and len(r.peduncle) > 0 for r, _ in res):
        return None
    if _peduncles_meet([r.peduncle for r, _ in res], p.radius_min_mm * ppm):
        return None
    if whole is not None and _one_peduncle_along(whole.peduncle, [r.peduncle for r, _ in res],
                                                 0.5 * p.max_stem_width_mm * ppm):
        return None
    for r, _ in res:
        r.extra.setdefault("notes", []).append("separated from a touching truss by its stem")
    return res


def _peduncles_meet(paths: list[np.ndarray], gap_px: float) -> bool:
    """True when an end of one peduncle polyline ``(M, 2)`` px lies within ``gap_px`` of an end of
    another's: one peduncle, broken where a fruit or a colour break hid it and cut in two by the
    separation, not the stems of two trusses."""
    ends = [np.asarray(q, float)[[0, -1]] for q in paths]
    for i in range(len(ends)):
        for j in range(i + 1, len(ends)):
            if np.linalg.norm(ends[i][:, None] - ends[j][None], axis=2).min() <= gap_px:
                return True
    return False


def _one_peduncle_along(path: np.ndarray, paths: list[np.ndarray], tol_px: float) -> bool:
    """True when polyline ``path (K, 2)`` px runs along at least half the length of every one of
    ``paths`` (each ``(M, 2)`` px, any frame), within ``tol_px``: the whole blob's peduncle search
    found one stem path through the stems that seeded the parts, so these are the pieces of one
    peduncle that a fruit hides in between, not the peduncles of two trusses (each of which
    would leave the other's fruit far from a single path, or a second long stem beside it)."""
    path = np.asarray(path, float)
    if len(path) < 2:
        return False
    for q in paths:
        q = np.asarray(q, float)
        if len(q) < 2:
            return False
        seg = np.diff(polyline.cumulative_length(q))                            # (M-1,)
        near = polyline.distance(path, 0.5 * (q[1:] + q[:-1])) <= tol_px        # (M-1,)
        if seg[near].sum() < 0.5 * seg.sum():
            return False
    return True


def _detect_blob(work: np.ndarray, planes: list | None, f: float, blob: _Blob, model, ppm: float,
                 wppm: float, p: VisionParams, timer: _Timer,
                 out: TrussFeatures) -> tuple[TrussFeatures, dict]:
    """Tomatoes and peduncle of one blob of the working image, into ``out`` (original px).
    ``planes``: the working image's colour classes and redness (None for the baseline)."""
    hw, ww = work.shape[:2]
    bx, by, bw, bh = rect = blob.rect(blob.mask)
    at_border = bx <= 1 or by <= 1 or bx + bw - 1 >= ww - 2 or by + bh - 1 >= hw - 2
    # A fruit cut by the border has its centre near (or beyond) the border: leave room for it.
    margin = p.crop_margin_mm * wppm + (0.8 * p.radius_max_mm * wppm if at_border or blob.split else 0.0)
    crop = rotated_crop(blob.mask, margin, rect)
    crop_rgb = None
    valid = crop.warp(np.full(work.shape[:2], 255, np.uint8), nearest=True) if at_border else None
    owner = crop.warp(blob.owner, nearest=True) if blob.split else None
    if planes:
        region = crop.warp(blob.region, nearest=True)
        seg = segment_crop_colour(crop.warp(planes[0], nearest=True), region, model.a_threshold, wppm, p)
        if owner is not None:  # a split blob: the stem of this truss only; tomatoes from the whole blob
            seg.stem = cv2.bitwise_and(seg.stem, owner)
        # The photo's border must not look like a fruit's rim to the circle search; mirrored,
        # a fruit cut by it keeps a round outline.
        channel = crop.warp(planes[1], mirror=at_border)
    else:
        crop_rgb = crop.warp(work)
        seg = segment_crop(crop_rgb, model, wppm, p)
        channel = np.ascontiguousarray(crop_rgb[..., 0])
    timer.lap("segment")

    # 1. Tomatoes: bright in the channel against the background, the stem and their shadows.
    toms = detect_tomatoes(channel, seg.tomato, wppm, p, valid, fruit=seg.truss)
    if owner is not None and len(toms.radii):  # circles centred in a neighbour's share are its own
        xy = np.clip(np.round(toms.centers).astype(int), 0, [owner.shape[1] - 1, owner.shape[0] - 1])
        mine = owner[xy[:, 1], xy[:, 0]] > 0
        toms = TomatoResult(toms.centers[mine], toms.radii[mine], toms.candidates, toms.truncated[mine])
    timer.lap("tomatoes")

    # 2. Peduncle on the stem skeleton, within the work caps.
    to_orig = RotatedCrop(crop.M * np.array([f, f, 1.0]), crop.size, crop.angle)
    warnings: list[str] = []
    stem_px = int(np.count_nonzero(seg.stem))
    if stem_px > p.max_stem_area_mm2 * wppm**2:
        ped = PeduncleResult(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
        out.status = "too_complex"
        out.extra["reason"] = (f"stem segment of {stem_px / wppm**2:.0f} mm² exceeds the cap of "
                               f"{p.max_stem_area_mm2:g} mm² (clutter or noise, not a truss)")
    else:
        ped = find_peduncle(seg.stem, toms.centers, toms.radii, wppm, p)
        if ped.too_complex:
            out.status = "too_complex"
            out.extra["reason"] = (f"stem skeleton has more than {p.max_skeleton_vertices} "
                                   "vertices (clutter or noise, not a truss)")
    timer.lap("peduncle")

    _to_original(out, to_orig, toms, ped)
    out.truncated = np.asarray(toms.truncated, bool)
    if out.status == "too_complex":
        return out, {"crop": crop, "crop_rgb": crop_rgb, "seg": seg, "tomatoes": toms, "peduncle": ped}
    if _second_peduncle(ped, wppm, p):  # a hint only: a broken or forked stem looks alike
        out.extra.setdefault("notes", []).append("a long stem besides the peduncle: two trusses may touch")
    n_far = _tomatoes_far_from_peduncle(out, p.foreign_gap_mm * ppm)
    if n_far >= p.foreign_count:
        warnings.append(f"{n_far} tomatoes hang more than {p.foreign_gap_mm:g} mm from the "
                        "peduncle: two trusses touch; features of one of them")
    if len(out.radii) == 0:
        out.status, out.extra["reason"] = "no_tomatoes", "no circle passed the tomato tests"
    elif len(out.peduncle) == 0:
        out.status = "no_peduncle"
        out.extra["reason"] = ("no stem path found" if ped.width_px <= p.max_stem_width_mm * wppm else
                               f"the longest stem-coloured path is {ped.width_px / wppm:.0f} mm wide: not a stem")
    elif warnings:
        out.status = "several_trusses"
    if warnings:
        out.extra["warnings"] = warnings
    return out, {"crop": crop, "crop_rgb": crop_rgb, "seg": seg, "tomatoes": toms, "peduncle": ped}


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
