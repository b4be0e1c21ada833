"""Truss blob, rotated-rectangle crop, and the exact map between crop and original pixels.

The crop is an affine warp ``p_crop = M @ [x, y, 1]`` of the original image; every point found in
the crop goes back through the inverse of the same ``M``, so outputs land exactly in the original
frame. Masks are never interpolated: they are computed in the crop from the warped colour image.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np


def disk(radius_px: float) -> np.ndarray:
    """Elliptic structuring element of the given radius (at least 3×3), uint8."""
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


#: Least :func:`disk` radius (px) and image size (px) at which :func:`erode_disk` /
#: :func:`dilate_disk` decompose the disk into rectangles (below them OpenCV's own element is
#: as fast, or the calls' overhead outweighs the gain). Only with OpenCV on one thread: with its
#: thread pool, one elliptic call spreads over the cores and the rectangles' several short calls
#: do not (the warm Planner's detect on 2 cores took 41-43 ms without them, 57-61 ms with them).
_RECTS_FROM_RADIUS = 5
_RECTS_FROM_PIXELS = 40_000


@functools.lru_cache(maxsize=64)
def disk_rectangles(radius_px: int) -> tuple[tuple[int, int], ...] | None:
    """:func:`disk` of ``radius_px`` (an int) as a union of centred rectangles ``(width,
    height)``: for every row width of the element, the rectangle over all the rows at least
    that wide. None when the element is not such a union (every row one centred run, the rows
    no wider away from the middle)."""
    k = disk(radius_px) > 0
    n = k.shape[0]
    widths = k.sum(axis=1)
    c = n // 2
    runs = all(row[c - w // 2:c + w // 2 + 1].all() and w % 2 == 1 for row, w in zip(k, widths))
    if not (runs and np.array_equal(widths, widths[::-1]) and np.all(np.diff(widths[:c + 1]) >= 0)):
        return None
    return tuple((int(w), int(np.count_nonzero(widths >= w))) for w in np.unique(widths))


@functools.lru_cache(maxsize=64)
def _rect_elements(radius_px: int) -> tuple[np.ndarray, ...] | None:
    rects = disk_rectangles(radius_px)
    return None if rects is None else tuple(np.ones((h, w), np.uint8) for w, h in rects)


def _disk_op(mask: np.ndarray, radius_px: float, op, combine) -> np.ndarray:
    r = max(1, int(round(radius_px)))
    big = r >= _RECTS_FROM_RADIUS and mask.size >= _RECTS_FROM_PIXELS
    rects = _rect_elements(r) if big and cv2.getNumThreads() <= 1 else None
    if rects is None:
        return op(mask, disk(r))
    # A minimum (maximum) over a union of windows is the minimum of the minima over each: the
    # rectangles are separable (row, then column), OpenCV's elliptic element is not, and
    # costs its number of points per pixel. Out-of-image pixels are ignored by both.
    first, *rest = rects
    out = op(mask, first)
    for k in rest:
        combine(out, op(mask, k), dst=out)
    return out


def erode_disk(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """``cv2.erode(mask, disk(radius_px))`` (uint8 ``(H, W)``), the same pixels, faster for
    large radii."""
    return _disk_op(mask, radius_px, cv2.erode, cv2.min)


def dilate_disk(mask: np.ndarray, radius_px: float) -> np.ndarray:
    """``cv2.dilate(mask, disk(radius_px))`` (uint8 ``(H, W)``), the same pixels, faster for
    large radii."""
    return _disk_op(mask, radius_px, cv2.dilate, cv2.max)


def open_close(mask: np.ndarray, open_px: float, close_px: float) -> np.ndarray:
    """Closing (fills highlights and small gaps) then opening (drops specks) with :func:`disk`
    elements; uint8 {0, 255}."""
    out = erode_disk(dilate_disk(mask, close_px), close_px) if close_px >= 0.5 else mask
    return dilate_disk(erode_disk(out, open_px), open_px) if open_px >= 0.5 else out


def equal_to(image: np.ndarray, value: int, op: int = cv2.CMP_EQ) -> np.ndarray:
    """uint8 {0, 255} mask of the pixels of a one-channel ``image`` equal to ``value`` (or in
    the relation ``op``, a ``cv2.CMP_*`` flag)."""
    return cv2.compare(image, value, op)  # type: ignore[call-overload]  # a scalar is fine


def components(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Connected components (8-connected) of a binary mask: ``(labels (H, W) int32, areas (n,))``
    with label 0 = background and ``areas[i]`` the pixel count of label ``i + 1``."""
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    return labels, label_areas(labels, n)[1:]


def label_areas(labels: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` int64 pixel count of each label ``0 .. n - 1`` of a label image ``(H, W)`` int32.

    ``cv2.connectedComponents`` gives the same labels as ``connectedComponentsWithStats`` at a
    fraction of the cost (the statistics take a second pass that updates seven sums per pixel,
    the background's included); the areas are one count of the labels, and a component's box,
    where it is needed, that of its own mask."""
    return np.bincount(labels.reshape(-1), minlength=n)


def drop_small(mask: np.ndarray, min_area_px: float) -> np.ndarray:
    """``mask`` without its connected components smaller than ``min_area_px`` pixels (uint8
    {0, 255}: every non-zero pixel of a component kept becomes 255)."""
    out = equal_to(mask, 0, cv2.CMP_NE)
    # The components are found in the mask's bounding box: the same components as on the
    # whole mask, without a pass over its empty rest.
    x, y, w, h = cv2.boundingRect(out)
    if w == 0:
        return out
    box = out[y:y + h, x:x + w]
    n, found = cv2.connectedComponents(box, connectivity=8)
    labels = np.asarray(found, np.int32)
    small = label_areas(labels, n) < min_area_px
    small[0] = False
    if small.any():
        keep = np.where(small, 0, 255).astype(np.uint8)
        keep[0] = 0
        box[...] = keep.take(labels)
    return out


def fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """``mask`` with its enclosed holes smaller than ``max_area_px`` filled (uint8 {0, 255}).

    A ring in the stem segment (a calyx around a speck of red) would otherwise skeletonise into
    a loop.
    """
    out = mask.copy()
    # Holes lie inside the mask's bounding box, and a background component (4-connected) that
    # reaches the box's edge reaches the image's border (every pixel outside the box is
    # background, connected to it in a straight line): in the box, the holes are the background
    # components that touch no edge of the box, with the same areas.
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0:
        return out
    box = (slice(y, y + h), slice(x, x + w))
    n, found = cv2.connectedComponents(cv2.bitwise_not(mask[box]), connectivity=4)
    labels = np.asarray(found, np.int32)
    inner = label_areas(labels, n) < max_area_px
    inner[0] = False
    inner[labels[0]] = inner[labels[-1]] = inner[labels[:, 0]] = inner[labels[:, -1]] = False
    if inner.any():
        out[box] = cv2.bitwise_or(out[box], np.where(inner, 255, 0).astype(np.uint8).take(labels))
    return out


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


def rotated_crop(blob: np.ndarray, margin_px: float, rect: tuple[int, int, int, int] | None = None) -> RotatedCrop:
    """Crop aligned with the minimum-area rectangle of the non-zero pixels of ``blob`` (H, W).

    The rectangle's long side becomes the crop's x axis; ``margin_px`` is added on every side.
    ``rect``: ``cv2.boundingRect(blob)`` when known.
    """
    # The outlines are traced in the blob's bounding box, one pixel larger on every side
    # (background all round: the same outlines, in the same order, as on the whole image).
    bx, by, bw, bh = cv2.boundingRect(blob) if rect is None else rect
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


@functools.lru_cache(maxsize=64)
def _area_tab(ssize: int, dsize: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's ``INTER_AREA`` weights from ``ssize`` to ``dsize`` px (a downscale by a factor
    that is not an integer): ``(index, weight)``, each ``(dsize, T)``, the source pixels and
    float32 weights of every output pixel in OpenCV's order (``computeResizeAreaTab``), padded
    with weight 0 (adding 0.0 changes no float sum)."""
    scale = 1.0 / (dsize / ssize)  # as cv::resize: 1 / inv_scale
    terms: list[list[tuple[int, float]]] = []
    for dx in range(dsize):
        fsx1 = dx * scale
        fsx2 = fsx1 + scale
        cell = min(scale, ssize - fsx1)
        sx1, sx2 = math.ceil(fsx1), math.floor(fsx2)
        sx2 = min(sx2, ssize - 1)
        sx1 = min(sx1, sx2)
        t = []
        if sx1 - fsx1 > 1e-3:
            t.append((sx1 - 1, (sx1 - fsx1) / cell))
        t.extend((sx, 1.0 / cell) for sx in range(sx1, sx2))
        if fsx2 - sx2 > 1e-3:
            t.append((sx2, min(min(fsx2 - sx2, 1.0), cell) / cell))
        terms.append(t)
    n = max(len(t) for t in terms)
    index = np.zeros((dsize, n), np.intp)
    weight = np.zeros((dsize, n), np.float32)
    for d, t in enumerate(terms):
        index[d] = [si for si, _ in t] + [t[-1][0]] * (n - len(t))
        weight[d, :len(t)] = [a for _, a in t]  # cast to float32, as OpenCV's table
    return index, weight


def area_resize_pair(a: np.ndarray, b: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.resize(x, size, interpolation=cv2.INTER_AREA)`` of two uint8 ``(H, W)`` images
    ``x = a, b``, bit for bit. By a factor that is not an integer, in one two-channel call:
    OpenCV's general area sums run per channel, each the same as on its own image, and the
    source rows are walked once (about 0.7 of two calls). By an integer factor, OpenCV's other
    path rounds a two-channel image differently: two calls."""
    (h, w), (dw, dh) = a.shape[:2], size
    if w % dw == 0 and h % dh == 0:
        return (cv2.resize(a, size, interpolation=cv2.INTER_AREA), cv2.resize(b, size, interpolation=cv2.INTER_AREA))
    both = cv2.resize(cv2.merge([a, b]), size, interpolation=cv2.INTER_AREA).reshape(dh, dw, 2)
    return np.ascontiguousarray(both[..., 0]), np.ascontiguousarray(both[..., 1])


@functools.lru_cache(maxsize=64)
def nearest_source(src_len: int, dst_len: int) -> np.ndarray:
    """``(dst_len,)`` intp: the source index that ``cv2.resize`` with ``INTER_NEAREST`` reads for
    each destination column (row) when resizing ``src_len`` columns (rows) to ``dst_len`` (the
    same for every row (column): OpenCV's map is separable), from OpenCV itself on an index
    row. ``out[y][:, x] = src[row[y]][:, col[x]]`` is then any box of the resized image."""
    idx = np.arange(src_len, dtype=np.int32)[None]
    out = np.asarray(cv2.resize(idx, (dst_len, 1), interpolation=cv2.INTER_NEAREST), np.intp).reshape(-1)
    out.flags.writeable = False  # shared by every call
    return out


#: Share of the image above which :func:`area_resize` leaves a mask's box to OpenCV.
_BOX_SHARE = 0.25


def area_resize_rgb_mask(rgb: np.ndarray, mask: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(area_resize(rgb, size, mask), area_resize(mask, size, mask))`` of an RGB uint8 image
    ``(H, W, 3)`` and a uint8 {0, 255} mask ``(H, W)``, bit for bit. Where both go to OpenCV
    by a factor that is not an integer, they are one four-channel call (the mask as alpha):
    OpenCV's general area sums run per channel, each the same as on its own image, and the
    source rows are walked once."""
    (h, w), (dw, dh) = mask.shape, size
    bx, by, bw, bh = cv2.boundingRect(mask)
    if bw * bh > _BOX_SHARE * h * w and (w % dw or h % dh) and dw <= w and dh <= h:
        rgba = cv2.cvtColor(rgb, cv2.COLOR_RGB2RGBA)  # alpha 255: masked, the mask itself
        out = cv2.resize(cv2.bitwise_and(rgba, rgba, mask=mask), size, interpolation=cv2.INTER_AREA)
        out = out.reshape(dh, dw, 4)
        return np.ascontiguousarray(out[..., :3]), np.ascontiguousarray(out[..., 3])
    if _area_by_box(mask.shape, (bx, by, bw, bh), size):  # the mask: a fourth channel of the same sums
        out = _area_resize_box(rgb, size, mask, (bx, by, bw, bh), with_mask=True)
        return np.ascontiguousarray(out[..., :3]), np.ascontiguousarray(out[..., 3])
    return area_resize(rgb, size, mask), area_resize(mask, size, mask)


def area_resize(image: np.ndarray, size: tuple[int, int], mask: np.ndarray | None = None) -> np.ndarray:
    """``cv2.resize(image & mask, size, interpolation=cv2.INTER_AREA)`` (uint8 ``(H, W)`` or
    ``(H, W, C)``; ``mask`` uint8 ``(H, W)`` {0, 255} or None), bit for bit.

    With a mask that covers a small part of the image, OpenCV's own area sums (the same float32
    products and sums in the same order, rounded half to even) run only for the output pixels
    that the mask's bounding box reaches: every other output pixel is a sum of zeros. Otherwise,
    and for integer factors (OpenCV's other, integer path), OpenCV itself."""
    if mask is None:
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    x, y, w, h = cv2.boundingRect(mask)
    rect = (x, y, w, h)
    if image.dtype != np.uint8 or not _area_by_box(mask.shape, rect, size):
        return cv2.resize(cv2.bitwise_and(image, image, mask=mask), size, interpolation=cv2.INTER_AREA)
    return _area_resize_box(image, size, mask, rect)


def _area_by_box(shape: tuple[int, ...], rect: tuple[int, int, int, int], size: tuple[int, int]) -> bool:
    """Whether :func:`area_resize` sums the mask's box ``rect`` (``cv2.boundingRect``) itself (a
    small box, a downscale by a factor that is not an integer) rather than leaving the whole
    image (``shape``) to OpenCV."""
    (h, w), (dw, dh), (_, _, bw, bh) = shape[:2], size, rect
    return not (bw * bh > _BOX_SHARE * h * w or (w % dw == 0 and h % dh == 0) or dw > w or dh > h)


def _area_resize_box(image: np.ndarray, size: tuple[int, int], mask: np.ndarray,
                     rect: tuple[int, int, int, int], with_mask: bool = False) -> np.ndarray:
    """:func:`area_resize` of a uint8 ``image`` by the sums over ``mask``'s box ``rect`` (see
    :func:`_area_by_box`); ``with_mask``: the mask's own resize as one more channel (each
    channel's sums are on their own: the same values as two calls)."""
    h, w = image.shape[:2]
    dw, dh = size
    bx, by, bw, bh = rect
    shape = image.shape[2:] if not with_mask else ((image.shape[2] if image.ndim == 3 else 1) + 1,)
    out = np.zeros((dh, dw) + shape, np.uint8)
    if bw == 0:
        return out
    xi, xw = _area_tab(w, dw)
    yi, yw = _area_tab(h, dh)
    # The output columns and rows with a term inside the box, and the source they read.
    cols = np.flatnonzero(((xi >= bx) & (xi < bx + bw) & (xw > 0)).any(axis=1))
    rows = np.flatnonzero(((yi >= by) & (yi < by + bh) & (yw > 0)).any(axis=1))
    c0, c1, r0, r1 = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
    xi, xw, yi, yw = xi[c0:c1], xw[c0:c1], yi[r0:r1], yw[r0:r1]
    sx0, sx1 = int(xi.min()), int(xi.max()) + 1
    sy0, sy1 = int(yi.min()), int(yi.max()) + 1
    part, mpart = image[sy0:sy1, sx0:sx1], np.ascontiguousarray(mask[sy0:sy1, sx0:sx1])
    src = cv2.bitwise_and(part, part, mask=mpart)
    if with_mask:
        src = cv2.merge([*cv2.split(src), mpart])
    cn = shape[0] if shape else 1
    flat = src.reshape(src.shape[0], -1)  # (rows, cols * channels)
    # Horizontal sums of every source row, term by term in OpenCV's order: the terms' source
    # pixels gathered at once (term-major), weighted at once, then added one after the other.
    nc, nt = xi.shape
    idx = ((xi - sx0).T[:, :, None] * cn + np.arange(cn)).reshape(nt, nc * cn)       # (T, nc * cn)
    prod = flat.take(idx, axis=1).astype(np.float32)                                  # (rows, T, nc * cn)
    prod *= np.repeat(xw.T, cn, axis=1)
    buf = prod[:, 0].copy()
    for k in range(1, nt):
        buf += prod[:, k]
    # Then the rows' weighted sums, the same way.
    prod = buf.take((yi - sy0).T, axis=0)                                             # (T, nr, nc * cn)
    prod *= yw.T[:, :, None]
    acc = prod[0].copy()
    for k in range(1, prod.shape[0]):
        acc += prod[k]
    acc = acc.reshape((len(yi), nc) + shape)
    out[r0:r1, c0:c1] = np.clip(np.rint(acc), 0, 255).astype(np.uint8)
    return out
