"""Tomato detection: circle Hough transform on a blurred grey image, then a choice of circles.

``cv2.HoughCircles`` is asked for many candidates (radius bounds in mm through ``px_per_mm``,
minimum centre distance). Each candidate is scored by how much of its rim lies on an edge
(Canny of the same image, or of the tomato segment's outline) and kept if at least half of its
disk lies on the tomato segment (the paper's filter; where the truss segment is given, on the
fruit with their calyxes, with a clear rim making up for colour the calyx and shade hide).
Candidates are then accepted greedily, best rim support first, while at least half of their
tomato pixels (and of their disk) is not explained by an accepted circle yet: a circle bridging
two touching tomatoes covers little that is new and is dropped. A second pass
(:func:`hidden_circles`, :func:`retest_odd_sizes`) finds the fruit this choice leaves out: pressed
under their neighbours, cut by the border, or taken by one circle spanning two of them.

The rim and disk counts run over all candidates at once (:class:`RimLookup`,
:func:`radius_support`, :class:`DiskRows`), and the refit's pixel tests over all chosen circles
(:func:`refine_circles`); they equal the one-sample-at-a-time (one-circle-at-a-time) results
exactly (``tests/test_vision_tomatoes_exact.py``): the same circles, in less time.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg import lapack

from vinejax.vision.params import VisionParams

_RIM_SAMPLES = 72
_T = np.linspace(0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)  # rim sample angles
_UX, _UY = np.cos(_T), np.sin(_T)
_J = np.arange(_RIM_SAMPLES, dtype=np.int32)
_CODE_DTYPE = np.int32  # RimLookup's code map


@dataclass
class TomatoResult:
    """Detected tomatoes in crop pixels.

    Attributes:
        centers: ``(N, 2)`` px.
        radii: ``(N,)`` px.
        candidates: ``(C, 3)`` all Hough candidates ``(x, y, r)`` before the choice.
        truncated: ``(N,)`` bool, the circle runs beyond the photo's border.
    """

    centers: np.ndarray
    radii: np.ndarray
    candidates: np.ndarray
    truncated: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def hough_candidates(grey: np.ndarray, px_per_mm: float, p: VisionParams) -> np.ndarray:
    """``(C, 3)`` circle candidates ``(x, y, r)`` px of a blurred uint8 image (H, W)."""
    rmin = int(np.floor(p.radius_min_mm * px_per_mm))
    rmax = int(np.ceil(p.radius_max_mm * px_per_mm))
    methods = {"alt": ["alt"], "gradient": ["gradient"], "both": ["gradient", "alt"]}[p.hough_method]
    found = []
    for m in methods:
        alt = m == "alt"
        c = cv2.HoughCircles(
            grey, cv2.HOUGH_GRADIENT_ALT if alt else cv2.HOUGH_GRADIENT, dp=p.hough_dp,
            minDist=p.min_dist_factor * rmin * 0.5, param1=p.canny_high,
            param2=p.hough_perfectness if alt else p.hough_votes, minRadius=rmin, maxRadius=rmax,
        )
        if c is not None:
            found.append(np.asarray(c, float).reshape(-1, c.shape[-1])[:, :3])
    if not found:
        return np.zeros((0, 3))
    return np.vstack(found)


def outline_candidates(mask: np.ndarray, px_per_mm: float, p: VisionParams,
                       valid: np.ndarray | None = None) -> np.ndarray:
    """``(C, 3)`` circles ``(x, y, r)`` px fitted to the convex stretches of the outline of
    ``mask`` (uint8 (H, W), the fruit).

    The outline of touching fruit is a chain of arcs that meet at concave notches; each stretch
    between notches (convexity defects deeper than ``blur_mm``), and between the places where
    the outline runs along the photo's border (``valid`` == 0 there, where given), is the
    visible part of one fruit's rim: a fruit cut by the border or half hidden by its neighbours
    shows only an arc, and a circle through that arc gives its whole centre and radius (the
    centre may lie beyond the border). Stretches shorter than a quarter of the smallest
    fruit's rim, and fits outside the radius range, are left out.
    """
    rmin, rmax = p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm
    min_len = 0.25 * 2 * np.pi * rmin
    depth = max(p.blur_mm * px_per_mm, 1.0)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    inside = None if valid is None else cv2.erode(valid, np.ones((3, 3), np.uint8))
    out = []
    for c in contours:
        if len(c) < min_len:
            continue
        pts = np.asarray(c[:, 0, :], dtype=np.intp)
        cut = np.zeros(len(pts), bool)       # outline points that end a stretch
        hull = cv2.convexHull(c, returnPoints=False)
        if len(hull) > 3:
            try:
                defects = cv2.convexityDefects(c, np.sort(hull[:, 0])[:, None])
            except cv2.error:                # a self-touching outline
                defects = None
            if defects is not None:
                d = np.asarray(defects, dtype=np.intp).reshape(-1, 4)
                far = d[:, 2][d[:, 3] / 256.0 >= depth]
                cut[far] = True
        if inside is not None:       # the outline along the border is the border's
            h, w = inside.shape
            xi, yi = np.clip(pts[:, 0], 0, w - 1), np.clip(pts[:, 1], 0, h - 1)
            cut |= inside[yi, xi] == 0
        if not cut.any():
            runs = [pts]
        else:                                # the closed outline, from a cut point, split at cuts
            start = int(np.argmax(cut))
            order = np.r_[np.arange(start, len(pts)), np.arange(start)]
            at = np.flatnonzero(cut[order])
            runs = [pts[order[a + 1:b]] for a, b in zip(at, np.r_[at[1:], len(order)])]
        for run in runs:
            if len(run) < min_len:
                continue
            x, y, r = fit_circle(run[:, 0].astype(float), run[:, 1].astype(float))
            if 0.9 * rmin <= r <= 1.1 * rmax:
                out.append((x, y, r))
    return np.array(out, float).reshape(-1, 3)


class RowPrefix:
    """Running counts of ``mask`` != 0 (uint8 or bool (H, W)) along each row, per column class
    modulo ``stride``: ``P[q, y, t]`` = pixels ``(y, q + stride * u)``, ``u < t``, on the mask.
    The count on any run of grid columns of one row is then a difference of two entries."""

    def __init__(self, mask: np.ndarray, stride: int):
        H, W = mask.shape
        self.stride, self.shape = stride, (H, W)
        self.cols = -(-W // stride)              # columns of class 0 (the most)
        P = np.zeros((stride, H, self.cols + 1), np.int32)
        on = mask.view(np.uint8) if mask.dtype == bool else mask
        for q in range(stride):
            part = on[:, q::stride]
            np.cumsum(part != 0, axis=1, dtype=np.int32, out=P[q, :, 1:1 + part.shape[1]])
            P[q, :, 1 + part.shape[1]:] = P[q, :, part.shape[1]:part.shape[1] + 1]
        self.flat = P.reshape(-1)


class DiskRows:
    """The sampling grid of :func:`disk_fraction` for circles ``(C, 3)`` on an (H, W) image, as
    one run of grid points per grid row and circle.

    The grid of a circle ``(x, y, r)`` is the points ``(x0 + stride i, y0 + stride j)``,
    ``x0, y0 = floor(x - r), floor(y - r)``; a point is on the disk when ``(gx - x)^2 +
    (gy - y)^2 <= r^2`` (float64, as written). On one row that holds on a run of ``i`` (it
    holds the nearer a point is to ``x``): its ends are estimated from the circle's chord and
    then checked (and moved) with that same test, so every count equals a point-by-point
    count's. Mask counts on a run come from :class:`RowPrefix`.
    """

    def __init__(self, circles: np.ndarray, stride: int, shape: tuple[int, int]):
        H, W = shape
        self.stride, self.shape = stride, shape
        c = np.asarray(circles, float).reshape(-1, 3)
        self.n_circles = C = len(c)
        x, y, r = c[:, 0], c[:, 1], c[:, 2]
        x0 = np.floor(x - r).astype(int)
        y0 = np.floor(y - r).astype(int)
        ny = -(-(np.ceil(y + r).astype(int) + 1 - y0) // stride)
        nx = -(-(np.ceil(x + r).astype(int) + 1 - x0) // stride)
        self.starts = np.r_[0, np.cumsum(ny)[:-1]].astype(np.intp)
        ids = np.repeat(np.arange(C), ny)
        jy = np.arange(len(ids)) - self.starts[ids]
        gy = y0[ids] + stride * jy
        xs, x0r, rr = x[ids], x0[ids], (r * r)[ids]
        dy2 = (gy - y[ids]) ** 2

        def on(k: np.ndarray) -> np.ndarray:     # the point-by-point test at grid column k
            return ((x0r + stride * k) - xs) ** 2 + dy2 <= rr

        w = np.sqrt(np.maximum(rr - dy2, 0.0))
        lo = np.ceil((xs - w - x0r) / stride).astype(int)
        hi = np.floor((xs + w - x0r) / stride).astype(int)
        kc = np.floor((xs - x0r) / stride).astype(int)
        ok = self._checked(on, lo, hi, kc)
        for _ in range(2):                       # an end one column off: moved, checked again
            if ok.all():
                break
            bad = ~ok
            lo = np.where(bad, np.where(on(lo - 1), lo - 1, np.where(on(lo), lo, lo + 1)), lo)
            hi = np.where(bad, np.where(on(hi + 1), hi + 1, np.where(on(hi), hi, hi - 1)), hi)
            ok = self._checked(on, lo, hi, kc)
        for i in np.flatnonzero(~ok):            # (not seen) every column of the row tested
            k = np.arange(-1, nx[ids[i]] + 1)
            hit = k[((x0r[i] + stride * k) - xs[i]) ** 2 + dy2[i] <= rr[i]]
            lo[i], hi[i] = (hit[0], hit[-1]) if len(hit) else (0, -1)
        lo, hi = np.where(lo <= hi, lo, 0), np.where(lo <= hi, hi, -1)
        self.size = np.add.reduceat(hi - lo + 1, self.starts) if C else np.zeros(0, int)
        # The run's columns of the image, (class q, index from t0 to t1 excluded), and rows
        # clipped to it: off the image is off every mask.
        q = x0r % stride
        cols_q = -(-(W - q) // stride)
        t0 = np.clip((x0r + stride * lo - q) // stride, 0, cols_q)
        t1 = np.clip((x0r + stride * hi - q) // stride + 1, 0, cols_q)
        t1 = np.where((gy >= 0) & (gy < H), np.maximum(t1, t0), t0)
        base = (q * H + np.clip(gy, 0, H - 1)) * (-(-W // stride) + 1)
        self._lo, self._hi = base + t0, base + t1
        self._q, self._t0, self._len, self._gy, self._ids = q, t0, t1 - t0, gy, ids

    @staticmethod
    def _checked(on, lo: np.ndarray, hi: np.ndarray, kc: np.ndarray) -> np.ndarray:
        """Rows whose run ``lo..hi`` is certain: its ends on the disk and their outer neighbours
        off it; an empty run, no point on the disk near the centre column ``kc``."""
        empty = lo > hi
        full = on(lo) & on(hi) & ~on(lo - 1) & ~on(hi + 1)
        none = ~(on(kc - 1) | on(kc) | on(kc + 1) | on(kc + 2))
        return np.where(empty, none, full)

    def counts(self, prefix: RowPrefix) -> np.ndarray:
        """``(C,)`` grid points of each disk on the image and on ``prefix``'s mask."""
        if self.n_circles == 0:
            return np.zeros(0, int)
        run = prefix.flat.take(self._hi) - prefix.flat.take(self._lo)
        return np.add.reduceat(run.astype(np.int64), self.starts)

    def fraction(self, mask: np.ndarray | RowPrefix, valid: np.ndarray | RowPrefix | None = None,
                 both: RowPrefix | None = None) -> np.ndarray:
        """:func:`disk_fraction` of these circles: ``mask`` and ``valid`` as images or their
        :class:`RowPrefix` (``both``: that of ``mask & valid``, where made already)."""
        def pre(a: np.ndarray | RowPrefix) -> RowPrefix:
            return a if isinstance(a, RowPrefix) else RowPrefix(a, self.stride)
        if valid is None:
            return self.counts(pre(mask)) / np.maximum(self.size, 1)
        if both is None:
            m = mask if not isinstance(mask, RowPrefix) else None
            v = valid if not isinstance(valid, RowPrefix) else None
            if m is None or v is None:
                raise ValueError("give mask & valid as a RowPrefix, or both as images")
            both = RowPrefix(cv2.bitwise_and(m, v) if m.dtype == v.dtype == np.uint8
                             else (m != 0) & (v != 0), self.stride)
        return self.counts(both) / np.maximum(self.counts(pre(valid)), 1)

    def _runs_points(self, sl: slice) -> tuple[np.ndarray, np.ndarray]:
        """Flat pixel indices ``y * W + x`` of the grid points of the rows ``sl`` on their disk
        and on the image, row by row, and each one's row."""
        W = self.shape[1]
        n, q, t0, gy = self._len[sl], self._q[sl], self._t0[sl], self._gy[sl]
        total = int(n.sum())
        if total == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        row = np.repeat(np.arange(len(n)), n)
        step = np.arange(total) - (np.cumsum(n) - n)[row]
        return (gy * W + q + self.stride * t0)[row] + self.stride * step, row

    def points(self, i: int) -> np.ndarray:
        """Flat pixel indices ``y * W + x`` of circle ``i``'s grid points on its disk and on the
        image, row by row."""
        end = self.starts[i + 1] if i + 1 < self.n_circles else None
        return self._runs_points(slice(self.starts[i], end))[0].astype(np.intp)

    def fraction_by_points(self, mask: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """:func:`disk_fraction` of these circles from their grid points one by one (for few
        circles on a large image, where running counts of whole rows cost more)."""
        pts, row = self._runs_points(slice(None))
        which = self._ids[row]
        on = mask.reshape(-1).take(pts) != 0
        if valid is None:
            n = self.size
        else:
            seen = valid.reshape(-1).take(pts) != 0
            on &= seen
            n = np.bincount(which, weights=seen, minlength=self.n_circles).astype(np.int64)
        return np.bincount(which, weights=on, minlength=self.n_circles).astype(np.int64) / np.maximum(n, 1)


def disk_fraction(mask: np.ndarray, circles: np.ndarray, stride: int = 2,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """``(C,)`` fraction of each circle's disk (sampled on a ``stride`` grid) on ``mask`` != 0.

    Pixels outside the array count as off the mask. With ``valid`` (H, W) given, only the disk's
    part on ``valid`` != 0 counts (a fruit cut by the photo's border is judged on what is seen).
    The grid of each circle starts at ``(floor(x - r), floor(y - r))`` (see :class:`DiskRows`).
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if len(circles) == 0:
        return np.zeros(0)
    rows = DiskRows(circles, stride, mask.shape)
    if 4 * rows.size.sum() < mask.size:      # few points: read them; many: count whole rows
        return rows.fraction_by_points(mask, valid)
    return rows.fraction(mask, valid)


def seen_fraction(valid: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(C,)`` fraction of each circle's disk that lies on ``valid`` != 0 (inside the photo)."""
    return disk_fraction(valid, circles, stride=2)


def rim_fraction(mask: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(C,)`` fraction of each circle's rim (``_RIM_SAMPLES`` points) on ``mask`` != 0 (off
    the array: off the mask)."""
    H, W = mask.shape
    t = np.linspace(0, 2 * np.pi, _RIM_SAMPLES, endpoint=False)
    xi = np.round(circles[:, :1] + circles[:, 2:3] * np.cos(t)[None]).astype(int)
    yi = np.round(circles[:, 1:2] + circles[:, 2:3] * np.sin(t)[None]).astype(int)
    inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    on = np.zeros(xi.shape, bool)
    on[inside] = mask[yi[inside], xi[inside]] > 0
    return on.mean(1)


def _nonzero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero(mask)`` of a 2-D uint8 or bool array (rows, then columns, in scan order),
    as intp ``(ys, xs)``, through OpenCV's scan (several times faster)."""
    m = mask.view(np.uint8) if mask.dtype == bool else mask
    if m.dtype != np.uint8 or m.ndim != 2 or m.size == 0:
        ys, xs = np.nonzero(mask)
        return ys, xs
    pts = cv2.findNonZero(m)
    if pts is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pts = np.asarray(pts, np.intp).reshape(-1, 2)
    return pts[:, 1].copy(), pts[:, 0].copy()


def _arc_table() -> np.ndarray:
    """``(72 * 73 * 72,)`` bool: row ``jlo * 73 + cnt`` is the cyclic run of ``cnt`` rim angles
    from ``jlo`` (row 0: none)."""
    j = np.arange(_RIM_SAMPLES)
    jlo, cnt = np.divmod(np.arange(_RIM_SAMPLES * (_RIM_SAMPLES + 1)), _RIM_SAMPLES + 1)
    return ((j[None] - jlo[:, None]) % _RIM_SAMPLES < cnt[:, None]).reshape(-1)


_ARCS = _arc_table()


def _inward(j: np.ndarray, g1: np.ndarray, g2: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """:func:`rim_support`'s per-sample test at rim angles ``j`` (K,) of gradients ``g1, g2``
    (K,) float32 with ``thr = 0.7 * hypot(g1, g2)``: the gradient points inwards."""
    # (take's wrap mode is j mod 72: the angles of a turn either way)
    return -(g1 * _UX.take(j, mode="wrap") + g2 * _UY.take(j, mode="wrap")) >= thr


def _is_run(lo: np.ndarray, hi: np.ndarray, g1: np.ndarray, g2: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """(K,) bool: angles ``lo..hi`` pass :func:`_inward`'s test at their ends, ``lo - 1`` and
    ``hi + 1`` fail it."""
    return (~_inward(lo - 1, g1, g2, thr) & _inward(lo, g1, g2, thr) & _inward(hi, g1, g2, thr)
            & ~_inward(hi + 1, g1, g2, thr))


def edge_padded(a: np.ndarray, m: int) -> np.ndarray:
    """``np.pad(a, m, mode="edge")`` of a 2-D array: through OpenCV's border copy for int32 (the
    same values, several times faster), NumPy's for other types."""
    if a.dtype == np.int32 and a.ndim == 2:
        return cv2.copyMakeBorder(a, m, m, m, m, cv2.BORDER_REPLICATE)
    return np.pad(a, m, mode="edge")


class RimLookup:
    """The inward-edge test of :func:`rim_support` for every pixel near an edge and every rim
    angle, made once per image and looked up per rim sample.

    A pixel passes the test for a run of neighbouring rim angles (those within 45 deg of its
    inward gradient; all where the gradient is zero): the run's first angle and length are
    found per pixel, their ends checked with the per-sample arithmetic (float64 dot product,
    float32 norm), so the answers are the per-sample test's. ``code`` ((H + 2m) * (W + 2m),)
    holds each pixel's row of the run table times 72 (0: no edge within ``tol_px``), framed by
    ``m`` copies of the border pixels: a sample beyond the image reads the border pixel, as if
    clipped to the image.
    """

    def __init__(self, edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray], tol_px: float):
        self.shape = edge_dist.shape
        self.tol_px = tol_px
        ny_, nx_ = _nonzero(edge_dist <= tol_px)
        near = ny_ * edge_dist.shape[1] + nx_
        g1, g2 = grad[0].reshape(-1).take(near), grad[1].reshape(-1).take(near)
        self._build(near, g1, g2, 0.7 * np.hypot(g1, g2))

    def opposite(self) -> "RimLookup":
        """The look-up of the negated gradient (the outward test), at the same ``tol_px``: the
        same as ``RimLookup(edge_dist, (-gx, -gy), tol_px)``, without finding the pixels near an
        edge and their gradient again (negation and the norm are exact)."""
        out = RimLookup.__new__(RimLookup)
        out.shape, out.tol_px = self.shape, self.tol_px
        near, g1, g2, thr = self._pixels
        out._build(near, -g1, -g2, thr)
        return out

    def _build(self, near: np.ndarray, g1: np.ndarray, g2: np.ndarray, thr: np.ndarray) -> None:
        """The tables of the pixels ``near`` (flat indices) with gradients ``g1, g2`` and
        ``thr = 0.7 * hypot(g1, g2)``."""
        self._pixels = (near, g1, g2, thr)
        # The run around the inward direction, from the continuous angle, then its ends checked.
        # (OpenCV's angle, to about 0.3 deg, of the gradient turned half a turn: an estimate)
        phi = cv2.phase(g1, g2).reshape(-1) + np.pi
        half, step = np.arccos(0.7), 2 * np.pi / _RIM_SAMPLES
        lo = np.ceil((phi - half) / step).astype(np.int64)
        hi = np.floor((phi + half) / step).astype(np.int64)
        good = _is_run(lo, hi, g1, g2, thr)
        bad = np.flatnonzero(~good)
        if len(bad):                      # an estimate one angle off: moved, checked again
            b1, b2, bt, lb, hb = g1[bad], g2[bad], thr[bad], lo[bad], hi[bad]
            for _ in range(2):
                lb = np.where(_inward(lb - 1, b1, b2, bt), lb - 1, np.where(_inward(lb, b1, b2, bt), lb, lb + 1))
                hb = np.where(_inward(hb + 1, b1, b2, bt), hb + 1, np.where(_inward(hb, b1, b2, bt), hb, hb - 1))
            lo[bad], hi[bad] = lb, hb
            good[bad] = _is_run(lb, hb, b1, b2, bt)
        good &= hi - lo + 1 < _RIM_SAMPLES
        row = (lo % _RIM_SAMPLES) * (_RIM_SAMPLES + 1) + (hi - lo + 1)
        flat = (g1 == 0) & (g2 == 0)      # no gradient: 0 >= 0 at every angle (jlo 0, all 72)
        row[flat] = _RIM_SAMPLES
        good |= flat
        table = _ARCS
        odd = np.flatnonzero(~good)
        if len(odd):                      # (not seen) a pixel whose test is no single run
            extra = -(g1[odd, None] * _UX[None] + g2[odd, None] * _UY[None]) >= thr[odd, None]
            row[odd] = len(_ARCS) // _RIM_SAMPLES + np.arange(len(odd))
            table = np.concatenate([_ARCS, extra.reshape(-1)])
        # Only the runs in use, the table small enough to stay in cache (row 0: none).
        used = np.zeros(len(table) // _RIM_SAMPLES, bool)
        used[0] = True
        used[row] = True
        ids = np.flatnonzero(used)
        new_row = np.zeros(len(used), np.intp)
        new_row[ids] = np.arange(len(ids))
        self.table = table.reshape(-1, _RIM_SAMPLES)[ids].reshape(-1)
        kind = _CODE_DTYPE if len(self.table) < np.iinfo(_CODE_DTYPE).max else np.intp
        code = np.zeros(self.shape[0] * self.shape[1], kind)
        code[near] = new_row[row] * _RIM_SAMPLES
        self._code = code.reshape(self.shape)
        self._margin = -1
        self._framed = code

    def framed(self, m: int) -> np.ndarray:
        """``code`` framed by at least ``m`` border copies on each side (flat), and that margin."""
        if m > self._margin:
            m = max(m, 2 * self._margin)
            self._framed = edge_padded(self._code, m).reshape(-1)
            self._margin = m
        return self._framed

    def hits(self, cx: np.ndarray, cy: np.ndarray, offx: np.ndarray, offy: np.ndarray) -> np.ndarray:
        """Bool, the broadcast shape of ``cx + offx`` (last axis: the rim angles): whether the
        sample at pixel ``(round(cx + offx), round(cy + offy))``, clipped to the image, is
        within ``tol_px`` of an edge whose gradient points inwards along its angle."""
        H, W = self.shape
        if np.size(cx) == 0 or np.size(offx) == 0:
            return np.zeros(np.broadcast_shapes(np.shape(cx), np.shape(offx)), bool)
        # Margin that takes every sample (with a pixel to spare) into the framed map.
        lo_x, hi_x = np.min(cx) + np.min(offx), np.max(cx) + np.max(offx)
        lo_y, hi_y = np.min(cy) + np.min(offy), np.max(cy) + np.max(offy)
        need = max(0.0, -lo_x, -lo_y, hi_x - (W - 1), hi_y - (H - 1))
        x = np.add(cx, offx)
        np.rint(x, out=x)
        y = np.add(cy, offy)
        np.rint(y, out=y)
        if not np.isfinite(need) or need > 4 * (H + W):  # far off the image: clip instead
            np.clip(x, 0, W - 1, out=x)
            np.clip(y, 0, H - 1, out=y)
            m = 0
            code = self._code.reshape(-1)
        else:
            m = int(np.ceil(need)) + 1
            code = self.framed(m)
            m = self._margin
        Wp = W + 2 * m
        y *= Wp
        y += x
        y += m * Wp + m
        key = code.take(y.astype(np.intp))
        key += _J
        return self.table.take(key)


def _rim_seen(valid: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(C, _RIM_SAMPLES)`` bool: rim samples of ``circles`` on ``valid`` != 0 (off the array:
    not)."""
    H, W = valid.shape
    xi = np.round(circles[:, :1] + circles[:, 2:3] * _UX[None]).astype(int)
    yi = np.round(circles[:, 1:2] + circles[:, 2:3] * _UY[None]).astype(int)
    inside = (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H)
    seen = np.zeros_like(inside)
    seen[inside] = valid[yi[inside], xi[inside]] > 0
    return seen


@dataclass(frozen=True)
class FruitEdges:
    """Edges between two touching fruit, for :func:`rim_support`.

    Where a fruit touches a brighter one (an orange fruit beside a red one, a fruit in the
    shade of its lit neighbour, one pressed under it), the edge between them has its gradient
    pointing into the brighter one: out of the darker fruit's rim. Its sign tells which of the
    two is brighter, not on which side a fruit lies; so a rim sample counts with either
    gradient sign where the tomato segment lies on both sides of the rim (``gap_px`` inside
    and outside it). Against the background, a stem or a shadow, a fruit is the brighter side
    and the inward test stays: a circle bridging two fruit gains nothing from the gap or the
    stems between them.

    Attributes:
        outward: :class:`RimLookup` of the negated gradient (the outward test), at
            :func:`rim_support`'s ``tol_px``.
        tomato: uint8 ``(H, W)`` tomato segment {0, 255}.
        gap_px: distance from the rim of the two samples on the tomato segment, px.
    """

    outward: RimLookup
    tomato: np.ndarray
    gap_px: float

    @classmethod
    def of(cls, edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray], tol_px: float,
           tomato: np.ndarray, gap_px: float, inward: RimLookup | None = None) -> "FruitEdges":
        """The fruit edges of an image (``edge_dist``, ``grad`` as in :func:`rim_support`);
        ``inward``: the image's own :class:`RimLookup` at ``tol_px``, when made already (its
        :meth:`RimLookup.opposite` is the outward test)."""
        if inward is not None and inward.tol_px == tol_px and inward.shape == edge_dist.shape:
            return cls(inward.opposite(), tomato, gap_px)
        return cls(RimLookup(edge_dist, (-grad[0], -grad[1]), tol_px), tomato, gap_px)

    def hits(self, circles: np.ndarray) -> np.ndarray:
        """``(C, _RIM_SAMPLES)`` bool: rim samples of ``circles`` (C, 3) within ``tol_px`` of
        an outward edge (radii ``r - tol_px, r, r + tol_px``, as :func:`rim_support`) with the
        tomato segment ``gap_px`` inside and outside the rim."""
        tol = self.outward.tol_px
        ok = np.zeros((len(circles), _RIM_SAMPLES), bool)
        for dr in (-tol, 0.0, tol):
            rr = circles[:, 2:3] + dr
            ok |= self.outward.hits(circles[:, :1], circles[:, 1:2], rr * _UX[None], rr * _UY[None])
        gap = np.array([0.0, 0.0, self.gap_px])
        return ok & _rim_seen(self.tomato, circles + gap) & _rim_seen(self.tomato, circles - gap)


def rim_support(edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray], circles: np.ndarray,
                tol_px: float, valid: np.ndarray | None = None,
                lookup: RimLookup | None = None, fruit_edges: FruitEdges | None = None) -> np.ndarray:
    """``(C,)`` fraction of each circle's rim that lies on a tomato's own edge.

    A rim sample counts when an edge pixel (``edge_dist`` = distance transform of the edge-free
    pixels, float32 (H, W)) is within ``tol_px`` and the image gradient ``grad = (gx, gy)`` there
    points inwards, within 45 deg of the radius: a tomato is brighter than the belt, the stem and
    the shadow around it. A circle bridging touching tomatoes crosses their inside, where edges
    (if any) run every which way, and scores low. With ``valid`` (H, W) given, rim samples off it
    (beyond the photo's border) are left out of the fraction. ``lookup``: the same image's
    :class:`RimLookup` at ``tol_px``, made once for many calls (None: made here). With
    ``fruit_edges`` given, a sample on an edge between two fruit counts with either gradient
    sign (:class:`FruitEdges`).
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if lookup is None or lookup.tol_px != tol_px or lookup.shape != edge_dist.shape:
        lookup = RimLookup(edge_dist, grad, tol_px)
    return _rim_support_with(lookup, circles, valid, fruit_edges)


def _rim_support_with(lookup: RimLookup, circles: np.ndarray, valid: np.ndarray | None,
                      fruit_edges: FruitEdges | None = None) -> np.ndarray:
    """:func:`rim_support` of ``circles`` (C, 3) through ``lookup`` (its ``tol_px``)."""
    tol_px = lookup.tol_px
    ok = np.zeros((len(circles), _RIM_SAMPLES), bool)
    for dr in (-tol_px, 0.0, tol_px):
        rr = circles[:, 2:3] + dr
        ok |= lookup.hits(circles[:, :1], circles[:, 1:2], rr * _UX[None], rr * _UY[None])
    if fruit_edges is not None:
        ok |= fruit_edges.hits(circles)
    if valid is None:
        return ok.mean(1)
    seen = _rim_seen(valid, circles)
    return (ok & seen).sum(1) / np.maximum(seen.sum(1), 1)


def radius_support(candidates: np.ndarray, radii: np.ndarray, lookup: RimLookup,
                   valid: np.ndarray | None = None) -> np.ndarray:
    """``(C, R)``: :func:`rim_support` (at ``lookup``'s ``tol_px``) of every circle with a
    centre of ``candidates`` (C, 2+) and a radius of ``radii`` (R,), in one pass."""
    tol = lookup.tol_px
    C, R = len(candidates), len(radii)
    if C == 0 or R == 0:
        return np.zeros((C, R))
    H, W = lookup.shape
    # Centres far off the image (a degenerate fit) would need a huge frame: one at a time.
    far = ~(np.abs(candidates[:, :2] - [W / 2, H / 2]) <= 2 * (H + W)).all(1)
    if far.any():
        support = np.zeros((C, R))
        if not far.all():
            support[~far] = radius_support(candidates[~far], radii, lookup, valid)
        for i in np.flatnonzero(far):
            trial = np.c_[np.repeat(candidates[i:i + 1, :2], R, axis=0), radii]
            support[i] = _rim_support_with(lookup, trial, valid)
        return support
    offs = [((radii + dr)[:, None] * _UX[None], (radii + dr)[:, None] * _UY[None]) for dr in (-tol, 0.0, tol)]
    # A sample's pixel is round(centre + offset). Centres of the gradient Hough transform lie
    # on a lattice: few distinct fractional parts. With the centre's whole part taken out, the
    # rounded offsets are made once per fractional part and shared: round(whole + frac + off)
    # = whole + round(frac + off), except where frac + off is close to a half (a tie that the
    # rounding of the full sum may break either way): those samples are made per centre.
    # Within a fractional part the run test is read once per distinct pixel (_ray_pixels).
    whole = np.floor(candidates[:, :2])
    frac = candidates[:, :2] - whole         # exact
    whole = whole.astype(np.intp)
    uniq, group = np.unique(frac, axis=0, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(group, kind="stable")  # candidates of a fractional part together
    bounds = np.searchsorted(group[order], np.arange(len(uniq) + 1))
    # A margin for the framed code map that takes every sample (ties: one pixel either way).
    reach = max(max(np.abs(ox).max(), np.abs(oy).max()) for ox, oy in offs) + 3
    m = int(max(0, -whole.min() + reach, whole[:, 0].max() + reach - (W - 1),
                whole[:, 1].max() + reach - (H - 1)))
    code = lookup.framed(m)
    m = lookup._margin
    Wp = W + 2 * m

    def framed_index(cx: np.ndarray, cy: np.ndarray, ox: np.ndarray, oy: np.ndarray) -> np.ndarray:
        """Flat index in the framed image of the pixel round(centre + offset): centres ``(K,
        1)``, offsets ``(S,)``, index ``(K, S)``."""
        return (np.rint(cy + oy[None]).astype(np.intp) + m) * Wp + np.rint(cx + ox[None]).astype(np.intp) + m

    # Off the image: the border pixel's code (clipped, as rim_support), and off valid.
    vpad = None if valid is None else \
        cv2.copyMakeBorder(valid, m, m, m, m, cv2.BORDER_CONSTANT, value=0).reshape(-1)
    ok = np.zeros((C, R * _RIM_SAMPLES), bool)   # in the order `order`
    seen = None if valid is None else np.zeros((C, R * _RIM_SAMPLES), bool)
    J = np.tile(_J, R)
    sizes = np.diff(bounds)
    alone = np.flatnonzero(sizes == 1)        # a fractional part of its own: made directly
    if len(alone):
        sl = bounds[alone] if len(alone) < C else slice(None)
        mem = order[sl]
        cx, cy = candidates[mem, 0, None], candidates[mem, 1, None]
        for k, (ox, oy) in enumerate(offs):   # round(centre + off) as rim_support makes it
            ox, oy = ox.reshape(-1), oy.reshape(-1)
            flat = framed_index(cx, cy, ox, oy)
            key = code.take(flat)
            key += J
            ok[sl] |= lookup.table.take(key)
            if k == 1 and vpad is not None and seen is not None:   # the rim itself (offset 0)
                seen[sl] = vpad.take(flat) != 0
    radii_key = tuple(np.asarray(radii, float).tolist())
    for g in np.flatnonzero(sizes > 1).tolist():
        sl = slice(bounds[g], bounds[g + 1])
        mem = order[sl]
        fx, fy = uniq[g].tolist()
        u_dx, u_dy, u_j, inv, ties = _ray_pixels(fx, fy, radii_key, float(tol))
        base = (whole[mem, 1] + m) * Wp + whole[mem, 0] + m
        at = base[:, None] + (u_dy * Wp + u_dx)[None]
        hit = np.zeros((len(mem), len(u_j) + 1), bool)   # last column: a tie, made below
        key = code.take(at)
        key += u_j
        hit[:, :-1] = lookup.table.take(key)
        out = hit.take(inv[0], axis=1)
        out |= hit.take(inv[1], axis=1)
        out |= hit.take(inv[2], axis=1)
        cx, cy = candidates[mem, 0, None], candidates[mem, 1, None]
        for k, t in enumerate(ties):          # these samples as rim_support makes them
            if len(t):
                ox, oy = offs[k][0].reshape(-1)[t], offs[k][1].reshape(-1)[t]
                ft = framed_index(cx, cy, ox, oy)
                out[:, t] |= lookup.table.take(code.take(ft) + J[t])
        ok[sl] = out
        if vpad is not None and seen is not None:   # the rim itself (offset 0)
            on = np.zeros_like(hit)
            on[:, :-1] = vpad.take(at) != 0
            rim = on.take(inv[1], axis=1)
            t = ties[1]
            if len(t):
                ox, oy = offs[1][0].reshape(-1)[t], offs[1][1].reshape(-1)[t]
                ft = framed_index(cx, cy, ox, oy)
                rim[:, t] = vpad.take(ft) != 0
            seen[sl] = rim
    back = np.empty(C, np.intp)
    back[order] = np.arange(C)
    ok3 = ok.reshape(C, R, _RIM_SAMPLES)
    if seen is None:   # (the mean of the samples: their count over 72, as np.mean divides)
        support = np.count_nonzero(ok3, axis=2) / _RIM_SAMPLES
    else:
        seen3 = seen.reshape(C, R, _RIM_SAMPLES)
        support = np.count_nonzero(ok3 & seen3, axis=2) / np.maximum(np.count_nonzero(seen3, axis=2), 1)
    return support[back]


@functools.lru_cache(maxsize=64)
def _ray_pixels(fx: float, fy: float, radii: tuple, tol: float) -> tuple:
    """The pixels of :func:`radius_support`'s samples of a centre with fractional part ``(fx,
    fy)``, relative to its whole part: ``(u_dx, u_dy, u_j, inv, ties)``.

    Sample ``s`` (``r * 72 + j``) of radius offset ``k`` (``-tol, 0, tol``) lies at pixel
    ``(rint(fx + (radii[r] + dr_k) cos t_j), rint(fy + ...))``. Along one angle the radii and
    their offsets fall on far fewer pixels than samples: ``u_dx, u_dy, u_j`` (U,) are the
    distinct (pixel, angle) pairs, ``inv`` (3, S) each sample's pair, U for a sample at a
    rounding tie (``|frac - 0.5| < 1e-6``, made per centre instead), ``ties`` (3 arrays) those
    samples. (Centres of the gradient Hough transform share a few fractional parts: cached.)
    """
    r = np.asarray(radii, float)
    X = np.stack([fx + ((r + dr)[:, None] * _UX[None]).reshape(-1) for dr in (-tol, 0.0, tol)])
    Y = np.stack([fy + ((r + dr)[:, None] * _UY[None]).reshape(-1) for dr in (-tol, 0.0, tol)])
    dx, dy = np.rint(X).astype(np.intp), np.rint(Y).astype(np.intp)
    tie = (np.abs(X - np.floor(X) - 0.5) < 1e-6) | (np.abs(Y - np.floor(Y) - 0.5) < 1e-6)
    J = np.tile(_J, len(r))
    span = 2 * (int(np.abs(dx).max()) + int(np.abs(dy).max())) + 3
    keys, inv = np.unique((dy * span + dx) * _RIM_SAMPLES + J[None], return_inverse=True)
    inv = inv.reshape(X.shape)
    inv[tie] = len(keys)
    pix, u_j = np.divmod(keys, _RIM_SAMPLES)
    u_dy = np.floor_divide(pix + span // 2, span)
    u_dx = pix - u_dy * span
    out = (u_dx, u_dy, u_j, inv, *(np.flatnonzero(t) for t in tie))
    for a in out:                         # shared by every call: read only
        a.flags.writeable = False
    return out[:4] + (out[4:],)


def best_radius(candidates: np.ndarray, edge_dist: np.ndarray, grad: tuple[np.ndarray, np.ndarray],
                px_per_mm: float, p: VisionParams, valid: np.ndarray | None = None,
                lookup: RimLookup | None = None) -> np.ndarray:
    """``(C, 3)``: each candidate centre with the radius (within the bounds) whose rim has the
    most inward-facing edge support. The Hough transform finds centres well but sometimes pairs
    a right centre with a wrong radius; both versions then compete in :func:`choose_circles`.

    The support of every (centre, radius) pair is :func:`rim_support`'s, in one pass over all
    of them (:func:`radius_support`).
    """
    if len(candidates) == 0:
        return candidates
    radii = np.arange(p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm + 1.0, 1.0)
    tol = 1.0 * px_per_mm
    if lookup is None or lookup.tol_px != tol or lookup.shape != edge_dist.shape:
        lookup = RimLookup(edge_dist, grad, tol)
    support = radius_support(candidates, radii, lookup, valid)
    best = radii[np.argmax(support * radii[None] ** p.score_radius_power, axis=1)]
    return np.c_[candidates[:, :2], best]


def choose_circles(candidates: np.ndarray, tomato: np.ndarray, edge_dist: np.ndarray,
                   grad: tuple[np.ndarray, np.ndarray], px_per_mm: float, p: VisionParams,
                   valid: np.ndarray | None = None, fruit: np.ndarray | None = None,
                   inside: np.ndarray | None = None, lookup: RimLookup | None = None,
                   fruit_edges: FruitEdges | None = None) -> np.ndarray:
    """Indices of the accepted candidates (see module docstring). With ``valid`` (the crop's
    pixels inside the photo, less a safety band along the border), a circle is judged on its
    part inside the photo, which must be at least ``min_seen`` of it (measured on ``inside``,
    the crop's pixels inside the photo, where given, else on ``valid``).

    With ``fruit`` (uint8 (H, W), the truss segment: fruit with their calyxes and sepals, which
    are stem-coloured), the disk must lie on ``fruit`` by ``min_overlap``; on ``tomato`` by
    ``min_overlap`` as well, or by ``min_tomato_share`` only where its rim is clear (at least
    ``hidden_rim_support`` of it on an inward edge): the calyx and sepals of a fruit seen from
    above, shade and a highlight take tomato colour off much of its disk, while its outline
    still stands out. A circle on stems between fruit has weak colour and a weak rim.
    ``fruit_edges``: see :func:`rim_support`.
    """
    if len(candidates) == 0:
        return np.zeros(0, int)
    # Every disk count below on one grid per candidate (disk_fraction's), read off row counts.
    rows = DiskRows(candidates, 2, tomato.shape)
    if valid is None:
        n_valid = np.maximum(rows.size, 1)
        on_tomato = rows.counts(RowPrefix(tomato, 2)) / n_valid
        on_mask = on_tomato if fruit is None else rows.counts(RowPrefix(fruit, 2)) / n_valid
    else:
        n_valid = np.maximum(rows.counts(RowPrefix(valid, 2)), 1)
        on_tomato = rows.counts(RowPrefix(cv2.bitwise_and(tomato, valid), 2)) / n_valid
        on_mask = on_tomato if fruit is None else \
            rows.counts(RowPrefix(cv2.bitwise_and(fruit, valid), 2)) / n_valid
    support = rim_support(edge_dist, grad, candidates, 1.0 * px_per_mm, valid, lookup, fruit_edges)
    seen = np.ones(len(candidates)) if valid is None else \
        rows.fraction(valid if inside is None else inside)
    score = support * candidates[:, 2] ** p.score_radius_power * np.sqrt(seen)
    need = np.where(on_tomato >= p.min_overlap, p.min_rim_support,
                    np.where(on_tomato >= p.min_tomato_share, p.hidden_rim_support, np.inf))
    keep = (on_mask >= p.min_overlap) & (support >= need) & (seen >= p.min_seen)
    order = [i for i in np.argsort(-score) if keep[i]]
    # Tomato (and fruit) pixels no accepted circle explains yet: accepted disks are cleared.
    free_tomato = tomato.copy()
    free_fruit = None if fruit is None else fruit.copy()
    free_t, free_f = free_tomato.reshape(-1), None if free_fruit is None else free_fruit.reshape(-1)
    valid_f = None if valid is None else valid.reshape(-1)
    cx, cy, cr = candidates[:, 0], candidates[:, 1], candidates[:, 2]
    near_chosen = np.zeros(len(candidates), bool)  # too close to an accepted circle
    chosen: list[int] = []
    for i in order:
        if near_chosen[i]:
            continue
        x, y, r = candidates[i]
        pts = rows.points(i)                 # the disk's grid points on valid
        if valid_f is not None:
            pts = pts[valid_f.take(pts) != 0]
        if np.count_nonzero(free_t.take(pts)) / n_valid[i] < p.min_overlap * on_tomato[i]:
            continue
        if free_f is not None and np.count_nonzero(free_f.take(pts)) / n_valid[i] < p.min_overlap:
            continue
        chosen.append(int(i))
        near_chosen |= np.hypot(cx - x, cy - y) < 0.7 * (cr + r)
        centre, radius = (int(round(x)), int(round(y))), int(round(r))
        cv2.circle(free_tomato, centre, radius, 0, -1)
        if free_fruit is not None:
            cv2.circle(free_fruit, centre, radius, 0, -1)
    return np.array(chosen, int)


def hidden_circles(chosen: np.ndarray, edges: np.ndarray, grad: tuple[np.ndarray, np.ndarray],
                   edge_dist: np.ndarray, tomato: np.ndarray, fruit: np.ndarray, px_per_mm: float,
                   p: VisionParams, valid: np.ndarray | None = None,
                   inside: np.ndarray | None = None, lookup: RimLookup | None = None,
                   fruit_edges: FruitEdges | None = None) -> np.ndarray:
    """``(K, 3)`` circles ``(x, y, r)`` px of fruit that the circles ``chosen`` ``(N, 3)`` leave
    out: fruit pressed under or between their neighbours, or cut by the photo's border.

    Such a fruit shows only part of its disk and rim; the rest lies under the accepted circles
    (fruit in front) or beyond the border. Where the tomato segment ``tomato`` (uint8 (H, W))
    keeps an area of at least ``min_seen`` of the smallest fruit that no accepted disk covers,
    the edge pixels around it (``edges``, uint8 (H, W)) that no accepted circle explains (none
    on or inside an accepted rim) vote along their inward gradient (``grad``) for centres at
    every radius in range, as in a Hough transform. The best-voted circle is then judged on
    what is seen of it, the way :func:`choose_circles` judges a circle cut by the border: the
    part of its disk and rim neither under an accepted circle nor beyond the border
    (``valid``) must make up ``min_seen`` of the disk, lie on ``fruit`` (the truss segment) and
    on ``tomato`` by ``min_overlap`` (by ``min_tomato_share`` with a clear rim), and have
    ``hidden_rim_support`` of its rim on inward edges (or ``fruit_edges``, see
    :func:`rim_support`), counted on the whole seen rim or on its part clear of stem pixels
    (``fruit`` but not ``tomato``: a calyx or stem across the rim hides its edge). An accepted
    circle hides what it covers from the next vote; the edges near a voted circle are spent
    either way. Then the gaps the accepted circles leave in ``fruit`` near the big pieces of
    free tomato are tried, deepest first and while at least ``_GAP_DEPTH`` of the least radius
    deep, at most one try per big piece: circles of the accepted ones' median radius around
    the gap's deepest point, judged the same way (:func:`_gap_circle`).
    """
    H, W = edges.shape
    rmin, rmax = p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm
    tol = 1.0 * px_per_mm
    seen = np.full((H, W), 255, np.uint8) if valid is None else valid.copy()
    for x, y, r in chosen:
        cv2.circle(seen, (int(round(x)), int(round(y))), int(round(r)), 0, -1)
    # Tomato area no accepted disk covers, in pieces at least min_seen of the smallest fruit.
    k = max(3, int(round(0.25 * rmin)) | 1)
    free = cv2.morphologyEx(cv2.bitwise_and(tomato, seen), cv2.MORPH_OPEN,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    # (16-bit labels where they cannot run out: each piece holds a whole opening kernel, >= 5 px.)
    ltype = cv2.CV_16U if H * W < 5 * 65535 else cv2.CV_32S
    n, lab, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=8, ltype=ltype)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= p.min_seen * np.pi * rmin * rmin) + 1
    if len(big) == 0:
        return np.zeros((0, 3))
    is_big = np.zeros(n, np.uint8)
    is_big[big] = 1
    near = cv2.dilate(is_big.take(np.asarray(lab, np.intp)),
                      cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(tol) + 3,) * 2))
    ys, xs = _nonzero((edges > 0) & (near > 0) & (seen > 0))
    at = ys * W + xs
    gx, gy = grad[0].reshape(-1).take(at), grad[1].reshape(-1).take(at)
    g = np.hypot(gx, gy)
    ok = g > 0
    for x, y, r in chosen:               # on or inside an accepted rim: explained
        ok &= np.hypot(xs - x, ys - y) > r + tol
    xs, ys, ux, uy = xs[ok], ys[ok], gx[ok] / g[ok], gy[ok] / g[ok]
    # Stem-class pixels of the truss segment (calyx, pedicels, peduncle), grown by the rim
    # tolerance: rim samples there may lack the fruit's edge (see _hidden_good).
    stem = cv2.dilate(cv2.bitwise_and(fruit, cv2.bitwise_not(tomato)),
                      cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(tol) + 1,) * 2))
    stem_near = stem if cv2.countNonZero(stem) else None    # none: the clear rim is the seen rim
    out: list[tuple[float, float, float]] = []
    cell = 2.0                           # px of the vote grid, in x, y and r (a power of two)
    radii = np.arange(np.ceil(rmin) - cell, np.floor(rmax) + 2 * cell, cell)     # (R,)
    for _ in range(len(big) + 1):
        if len(xs) < 0.25 * np.pi * rmin:    # less than an eighth of the smallest rim
            break
        cx = xs[:, None] + radii[None] * ux[:, None]                            # (M, R)
        cy = ys[:, None] + radii[None] * uy[:, None]
        x0, y0 = max(cx.min(), -rmax), max(cy.min(), -rmax)
        nx = int((min(cx.max(), W + rmax) - x0) // cell) + 1
        ny = int((min(cy.max(), H + rmax) - y0) // cell) + 1
        # floor((c - c0) / cell), with the division by a power of two exact as a product
        ix = np.floor(np.subtract(cx, x0, out=cx) * (1 / cell), out=cx).astype(np.int32)
        iy = np.floor(np.subtract(cy, y0, out=cy) * (1 / cell), out=cy).astype(np.int32)
        on = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        best = _best_vote_cell(ix[on], iy[on], np.nonzero(on)[1], (len(radii), ny, nx),
                               radii[1:-1], p.score_radius_power)
        if best is None:
            break
        j, jy, jx = best
        r_acc = radii[1:-1]
        c = np.array([[x0 + (jx + 0.5) * cell, y0 + (jy + 0.5) * cell, r_acc[j]]])
        good = _hidden_good(c, chosen, out, seen, inside, fruit, tomato, edge_dist, grad, tol, p, lookup,
                            fruit_edges, stem_near)
        mine = np.hypot(xs - c[0, 0], ys - c[0, 1]) <= c[0, 2] + tol
        xs, ys, ux, uy = xs[~mine], ys[~mine], ux[~mine], uy[~mine]
        if good:
            out.append((float(c[0, 0]), float(c[0, 1]), float(c[0, 2])))
            cv2.circle(seen, (int(round(c[0, 0])), int(round(c[0, 1]))), int(round(c[0, 2])), 0, -1)
    # A fruit pressed between accepted ones may give no vote: its rim runs along theirs (edges
    # explained by them) and under its calyx. It shows as a gap they leave in the truss segment.
    gap = cv2.morphologyEx(cv2.bitwise_and(fruit, seen), cv2.MORPH_OPEN,
                           cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    depth = cv2.distanceTransform(gap, cv2.DIST_L2, 3)
    depth[near == 0] = 0                 # only gaps that hold a big free piece of tomato
    kept_r = [r for *_, r in [*chosen, *out]]
    for _ in range(len(big)):
        at_max = int(np.argmax(depth))
        py, px = divmod(at_max, W)
        d = float(depth.reshape(-1)[at_max])
        if d < _GAP_DEPTH * rmin:
            break
        fit = _gap_circle(px, py, float(np.median(kept_r)) if kept_r else d, px_per_mm, chosen, out,
                          seen, inside, fruit, tomato, edge_dist, grad, tol, p, lookup, fruit_edges,
                          stem_near)
        if fit is None:
            cv2.circle(depth, (px, py), int(round(d)), 0, -1)
            continue
        out.append(fit)
        kept_r.append(fit[2])
        cv2.circle(seen, (int(round(fit[0])), int(round(fit[1]))), int(round(fit[2])), 0, -1)
        cv2.circle(depth, (px, py), int(round(max(d, fit[2]))), 0, -1)
    return np.array(out, float).reshape(-1, 3)


#: A gap of the truss segment between accepted circles is tried for a fruit where it is this
#: deep (its distance transform) in least fruit radii.
_GAP_DEPTH = 0.6
#: Centres tried around a gap's deepest point, as offsets in fruit radii, and radii tried, in
#: fruit radii (the median of the accepted circles).
_GAP_OFFSETS = np.arange(-3, 4) * 0.1
_GAP_RADII = np.array([0.85, 1.0, 1.15])


def _gap_circle(gx: int, gy: int, r_typ: float, px_per_mm: float, chosen: np.ndarray, out: list,
                seen: np.ndarray, inside: np.ndarray | None, fruit: np.ndarray, tomato: np.ndarray,
                edge_dist: np.ndarray,
                grad: tuple[np.ndarray, np.ndarray], tol: float, p: VisionParams,
                lookup: RimLookup | None, fruit_edges: FruitEdges | None,
                stem_near: np.ndarray | None) -> tuple[float, float, float] | None:
    """The fruit ``(x, y, r)`` px in the gap whose deepest point is ``(gx, gy)``, or None.

    Circles of about the accepted fruit's radius ``r_typ`` (px; scale ``px_per_mm``) centred
    around that point (:data:`_GAP_OFFSETS` x :data:`_GAP_RADII`, clipped to the radius range)
    are ranked by their rim support on what is seen; the best three are judged in turn by
    :func:`_hidden_good`, as a voted circle is."""
    rmin, rmax = p.radius_min_mm * px_per_mm, p.radius_max_mm * px_per_mm
    ox, oy = np.meshgrid(_GAP_OFFSETS * r_typ, _GAP_OFFSETS * r_typ)
    radii = np.clip(_GAP_RADII * r_typ, rmin, rmax)
    grid = np.stack([np.repeat(gx + ox.ravel(), len(radii)), np.repeat(gy + oy.ravel(), len(radii)),
                     np.tile(radii, ox.size)], 1)                                  # (G, 3)
    sup = rim_support(edge_dist, grad, grid, tol, seen, lookup, fruit_edges)
    for i in np.argsort(-sup, kind="stable")[:3]:
        c = grid[i:i + 1]
        if _hidden_good(c, chosen, out, seen, inside, fruit, tomato, edge_dist, grad, tol, p, lookup,
                        fruit_edges, stem_near):
            return float(c[0, 0]), float(c[0, 1]), float(c[0, 2])
    return None


def _best_vote_cell(ix: np.ndarray, iy: np.ndarray, ir: np.ndarray, shape: tuple[int, int, int],
                    r_acc: np.ndarray, power: float) -> tuple[int, int, int] | None:
    """The best cell ``(j, jy, jx)`` of :func:`hidden_circles`' vote grid, or None (too few votes).

    Votes at cells ``ix, iy`` (V,) and radius indices ``ir`` (V,) of a ``shape = (R, ny, nx)``
    grid are summed over each cell's 3 x 3 x 3 neighbourhood (zero beyond the grid; ``j``
    indexes radii ``1 .. R - 2``, ``r_acc`` (R - 2,)). The best cell has the largest ``frac *
    r_acc ** power``, ``frac = sum / (3 * 2 pi r)`` (~ the share of the rim voting), the first
    in C order on a tie; None where its ``frac`` is below 0.1.
    """
    R, ny, nx = shape
    R2 = R - 2
    # Each vote counts for the three radii around its own (slice j gathers radii j .. j + 2) ...
    # The slices lie one above the other in one image, a zero row after each: one 3 x 3 box
    # sum of that image sums each slice as if alone (zero beyond it). Float32 sums of counts
    # are exact.
    cell_of = iy.astype(np.intp) * nx + ix
    keys = np.concatenate([((ir - d) * ((ny + 1) * nx) + cell_of)[(ir >= d) & (ir - d < R2)] for d in (0, 1, 2)])
    stack = np.zeros((R2 * (ny + 1), nx), np.float32)
    np.add.at(stack.reshape(-1), keys, np.float32(1))
    cv2.boxFilter(stack, -1, (3, 3), dst=stack, normalize=False, borderType=cv2.BORDER_CONSTANT)
    acc = stack.reshape(R2, ny + 1, nx)[:, :ny]    # (the rows between slices left out)
    # The score grows with the count within a radius: the best cell is the best of each
    # radius's largest count (its first cell in row order).
    top = acc.max(axis=(1, 2))
    frac_top = top / (3 * 2 * np.pi * r_acc)
    j = int(np.argmax(frac_top * r_acc ** power))
    if frac_top[j] < 0.1:
        return None
    jy, jx = divmod(int(np.argmax(acc[j])), nx)
    return j, jy, jx


def _hidden_good(c: np.ndarray, chosen: np.ndarray, out: list, seen: np.ndarray,
                 inside: np.ndarray | None, fruit: np.ndarray, tomato: np.ndarray, edge_dist: np.ndarray,
                 grad: tuple[np.ndarray, np.ndarray], tol: float, p: VisionParams,
                 lookup: RimLookup | None, fruit_edges: FruitEdges | None = None,
                 stem_near: np.ndarray | None = None) -> bool:
    """:func:`hidden_circles`' test of a voted circle ``c`` (1, 3): far from the circles kept,
    seen by ``min_seen``, on the fruit, on the tomato and with a clear rim (each as
    :func:`seen_fraction`, :func:`disk_fraction` and :func:`rim_support` measure it), tested
    in turn until one fails. The rim passes on ``seen`` (uint8 (H, W)), or else on the part of
    it off ``stem_near`` (uint8 (H, W), stem pixels and their margin; None: not tried)."""
    x, y, r = c[0]
    if not all(np.hypot(x - a, y - b) >= 0.7 * (r + q) for a, b, q in [*chosen, *out]):
        return False
    rows = DiskRows(c, 2, seen.shape)       # one sampling grid for every disk count
    pts = rows.points(0)
    on_seen = seen.reshape(-1).take(pts) != 0
    n_seen = max(int(np.count_nonzero(on_seen)), 1)
    vis_px = on_seen if inside is None else on_seen & (inside.reshape(-1).take(pts) != 0)
    if np.count_nonzero(vis_px) / max(int(rows.size[0]), 1) < p.min_seen:
        return False
    if np.count_nonzero(on_seen & (fruit.reshape(-1).take(pts) != 0)) / n_seen < p.min_overlap:
        return False
    def rim_ok(rim_seen: np.ndarray) -> bool:
        sup = rim_support(edge_dist, grad, c, tol, rim_seen, lookup, fruit_edges)[0]
        return bool(sup >= p.hidden_rim_support and sup * rim_fraction(rim_seen, c)[0] >= p.min_rim_support)
    # A stem or calyx across the rim hides the fruit's edge as a neighbour does: a rim that
    # fails with those samples counted is judged again without them.
    if not rim_ok(seen) and (stem_near is None
                             or not rim_ok(cv2.bitwise_and(seen, cv2.bitwise_not(stem_near)))):
        return False
    return bool(np.count_nonzero(on_seen & (tomato.reshape(-1).take(pts) != 0)) / n_seen >= p.min_tomato_share)


def _median_without_each(v: np.ndarray) -> list[float]:
    """``[np.median(np.delete(v, i)) for i in range(len(v))]`` of a float64 array (N,), N >= 2,
    of finite values, from one sort: the middle value of the others, or the mean of the middle
    two (their sum over 2, as np.median's mean makes it)."""
    order = np.argsort(v, kind="stable")
    s = v[order].tolist()
    rank = np.empty(len(v), np.intp)
    rank[order] = np.arange(len(v))             # v[i] is s[rank[i]]
    h = (len(v) - 1) // 2
    out = []
    for p in rank.tolist():
        rest = s[:p] + s[p + 1:]
        out.append(rest[h] if len(rest) % 2 else (rest[h - 1] + rest[h]) / 2)
    return out


def retest_odd_sizes(chosen: np.ndarray, hidden, size_ratio: float = 1.25) -> np.ndarray:
    """``chosen`` ``(N, 3)`` with circles much larger or smaller than the others looked at again.

    Fruit of one truss are of a size. Where touching fruit show few edges between them, one
    large circle can run along the rims of two or three of them; where a fruit lies under its
    neighbours, a small circle can fit the part of it they leave, along their rims. A circle
    more than ``size_ratio`` times larger (or smaller) than the median radius of the others (at
    least two) is taken away and ``hidden(kept)`` (:func:`hidden_circles` of the kept circles)
    looks for fruit in the area it leaves: two or more found that it would have kept out (centres
    closer to its own than 0.7 times the sum of the radii, the spacing :func:`choose_circles`
    keeps; a large circle runs along the outer rims of the fruit it spans, and their centres
    may lie just beyond its rim) replace a large circle, a larger one found there (centred in
    its disk, or, where the small circle sat between two fruit, holding its centre) replaces a
    small one. Taken away, a real fruit's own rim votes for it again, and it stays as it was.
    (With :func:`hidden_circles`' gap search, a circle of the others' median radius found in a
    small circle's place replaces it too: it is larger.)
    """
    out = np.asarray(chosen, float).reshape(-1, 3)
    tested: list[np.ndarray] = []
    while len(out) >= 3:
        ratio = [r / m for r, m in zip(out[:, 2], _median_without_each(out[:, 2]))]
        odd = [i for i in np.argsort(-np.abs(np.log(ratio)))
               if max(ratio[i], 1 / ratio[i]) > size_ratio and not any(np.array_equal(out[i], t) for t in tested)]
        if not odd:
            break
        i = odd[0]
        tested.append(out[i].copy())
        others = np.delete(out, i, axis=0)
        x, y, r = out[i]
        new = hidden(others)
        if len(new):  # large: kept out by it; small: centred in its disk or holding its centre
            d = np.hypot(new[:, 0] - x, new[:, 1] - y)
            new = new[d < 0.7 * (r + new[:, 2])] if ratio[i] > 1 else new[(d < r) | (d < new[:, 2])]
        if (len(new) >= 2 and ratio[i] > 1) or (len(new) and ratio[i] < 1 and new[:, 2].max() > r):
            out = np.vstack([others, new])
            tested.extend(new)
    return out

def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle through points ``x, y`` (M,): ``(cx, cy, r)``.

    The least-squares solve is LAPACK's ``gelsd`` with ``rcond = eps * max(M, 3)``, as
    ``np.linalg.lstsq(A, b, rcond=None)`` runs it, called directly (``scipy.linalg.lapack``,
    its workspace size kept per M): the same solution at about half the cost of NumPy's
    wrapper (a refit makes ~20 fits per image).
    """
    m = len(x)
    A = np.empty((m, 3))
    A[:, 0], A[:, 1], A[:, 2] = x, y, 1.0
    b = x * x + y * y
    if m < 3:   # under-determined: NumPy's minimum-norm solution
        sol = np.linalg.lstsq(A, b, rcond=None)[0]
    else:
        rcond, lwork, iwork = _gelsd_work(m)
        out, _, _, info = lapack.dgelsd(A, b, lwork, iwork, rcond)
        sol = out[:3] if info == 0 else np.linalg.lstsq(A, b, rcond=None)[0]
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(cx), float(cy), float(np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0)))


@functools.lru_cache(maxsize=1024)
def _gelsd_work(m: int) -> tuple[float, int, int]:
    """``(rcond, lwork, liwork)`` of :func:`fit_circle`'s ``dgelsd`` call for ``m`` points."""
    rcond = float(np.finfo(np.float64).eps * max(m, 3))
    lwork, iwork, _ = lapack.dgelsd_lwork(m, 3, 1, rcond)
    return rcond, int(lwork), int(iwork)


def _within(c: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (C,) int64: the least and greatest integer ``v`` with ``abs(v - c) <=
    reach`` (float64, as written; the test holds on a run of integers), for ``reach >= 1``."""
    k = np.arange(4)
    lo = np.floor(c - reach).astype(np.int64)[:, None] - 1 + k
    hi = np.ceil(c + reach).astype(np.int64)[:, None] + 1 - k
    ok_lo = np.abs(lo - c[:, None]) <= reach[:, None]
    ok_hi = np.abs(hi - c[:, None]) <= reach[:, None]
    return lo[:, 0] + np.argmax(ok_lo, axis=1), hi[:, 0] - np.argmax(ok_hi, axis=1)


def _window_pairs(ex: np.ndarray, ey: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                  reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cid, pix)``: the points ``(ex, ey)`` (M,) px within ``reach`` (>= 1) of the centre
    ``(cx, cy)`` (C,) in x and in y (``abs(ex - cx) <= reach``, float64), as (circle, point)
    pairs ordered by circle, then by point index.

    Integer points in raster order (np.nonzero's): per circle and row of its window, the run
    of the row's points within its columns; otherwise the points of a band of rows (rows
    sorted) or all points, tested."""
    C, M = len(cx), len(ex)
    ints = M > 0 and bool((ex >= 0).all() and (ex == np.floor(ex)).all() and (ey == np.floor(ey)).all())
    if ints:
        K = int(ex.max()) + 1
        key = ey.astype(np.int64) * K + ex.astype(np.int64)
        ints = M < 2 or bool((key[1:] >= key[:-1]).all())
    if ints:
        y0, y1 = _within(cy, reach)
        x0, x1 = _within(cx, reach)
        ny = np.maximum(y1 - y0 + 1, 0)
        row_c = np.repeat(np.arange(C), ny)
        y = y0[row_c] + (np.arange(int(ny.sum())) - np.repeat(np.cumsum(ny) - ny, ny))
        x0, x1 = np.maximum(x0, 0)[row_c], np.minimum(x1, K - 1)[row_c]
        a = np.searchsorted(key, y * K + x0, "left")
        b = np.where(x0 <= x1, np.searchsorted(key, y * K + x1, "right"), a)
        n = np.maximum(b - a, 0)
        return np.repeat(row_c, n), np.arange(int(n.sum())) + np.repeat(a - (np.cumsum(n) - n), n)
    if M < 2 or bool((ey[1:] >= ey[:-1]).all()):
        a, b = np.searchsorted(ey, cy - reach - 1.0), np.searchsorted(ey, cy + reach + 1.0)
    else:
        a, b = np.zeros(C, np.intp), np.full(C, M, np.intp)
    n = np.maximum(b - a, 0)
    cid = np.repeat(np.arange(C), n)
    pix = np.arange(int(n.sum())) + np.repeat(a - (np.cumsum(n) - n), n)
    keep = (np.abs(ex[pix] - cx[cid]) <= reach[cid]) & (np.abs(ey[pix] - cy[cid]) <= reach[cid])
    return cid[keep], pix[keep]


def refine_circles(circles: np.ndarray, edge_xy: np.ndarray, edge_dir: np.ndarray,
                   band: float = 0.15, iters: int = 3) -> np.ndarray:
    """Refit each circle ``(C, 3)`` to its own edge pixels.

    Edge pixels ``edge_xy`` ``(M, 2)`` with unit gradient ``edge_dir`` ``(M, 2)`` count for a
    circle when they lie within ``band * r`` of its rim and their gradient points inwards (as
    in :func:`rim_support`). A refit that moves the circle by more than ``band * r`` or rests on
    less than a quarter of the rim is not taken.

    The pixel tests run for all circles at once, on (circle, pixel) pairs ordered by circle,
    then by the pixels' order; each refit is the least-squares fit of its circle's selected
    pixels in that order (:func:`fit_circle`), circle by circle.
    """
    out = np.array(circles, float, copy=True).reshape(-1, 3)
    C = len(out)
    if C == 0 or len(edge_xy) == 0:
        return out
    ex, ey = np.ascontiguousarray(edge_xy[:, 0]), np.ascontiguousarray(edge_xy[:, 1])
    cx, cy, r = out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy()
    # Every pixel a refit can select lies within r (1 + 3 band) of the first centre (a refit
    # moving farther is not taken): the others are left out at once.
    reach = r * (1 + 3 * band) + 1.0
    cid, pix = _window_pairs(ex, ey, cx, cy, reach)
    px, py = ex[pix], ey[pix]
    # A refit stays within band r of the first circle (centre and radius) and selects pixels
    # within band r of its own rim: all lie within 3 band r of the first rim (a hair more for
    # rounding). The others are left out at once too, the order kept.
    ring = np.abs(np.hypot(px - cx[cid], py - cy[cid]) - r[cid]) <= 3 * band * r[cid] * (1 + 1e-9) + 1e-6
    cid, pix, px, py = cid[ring], pix[ring], px[ring], py[ring]
    qx, qy = edge_dir[pix, 0], edge_dir[pix, 1]
    starts = np.searchsorted(cid, np.arange(C + 1))
    tol_r = band * r                             # (C,) how far a pixel and a refit may move
    tol_p = tol_r[cid]
    need = 0.25 * 2 * np.pi * r
    active = np.ones(C, bool)
    last = None
    for _ in range(iters):
        dx, dy = px - out[cid, 0], py - out[cid, 1]
        rho = np.hypot(dx, dy)
        m = np.maximum(rho, 1e-9)
        sel = (np.abs(rho - out[cid, 2]) < tol_p) & (-(dx / m * qx + dy / m * qy) >= 0.7)
        if last is not None:                 # the same pixels: the same fit, the circle is it
            active &= np.bincount(cid[sel != last], minlength=C) > 0
        last = sel
        active &= np.bincount(cid[sel], minlength=C) >= need
        for i in np.flatnonzero(active).tolist():
            s = sel[starts[i]:starts[i + 1]]
            new = np.array(fit_circle(px[starts[i]:starts[i + 1]][s], py[starts[i]:starts[i + 1]][s]))
            if np.hypot(*(new[:2] - circles[i, :2])) > tol_r[i] or abs(new[2] - r[i]) > tol_r[i]:
                active[i] = False
            else:
                out[i] = new
        if not active.any():
            break
    return out


def detect_tomatoes(channel: np.ndarray, tomato: np.ndarray, px_per_mm: float,
                    p: VisionParams, valid: np.ndarray | None = None,
                    fruit: np.ndarray | None = None) -> TomatoResult:
    """Tomatoes of one crop.

    Args:
        channel: uint8 (H, W) grey image in which tomatoes are bright against their
            surroundings (not a mask).
        tomato: uint8 (H, W) tomato segment {0, 255}.
        px_per_mm: image scale.
        valid: uint8 (H, W), non-zero where the crop lies inside the photo (None: everywhere).
            Circles are judged on their part inside; ``truncated`` marks those cut by the border.
        fruit: uint8 (H, W) truss segment {0, 255} (tomato and stem classes: fruit with their
            calyxes), or None (the tomato segment); see :func:`choose_circles`.
    """
    blurred = cv2.GaussianBlur(channel, (0, 0), p.blur_mm * px_per_mm)
    # Candidates and their choice at a working scale of about hough_px_per_mm (the Hough
    # transform's cost grows with the image area), the refit at full resolution.
    f = min(1.0, p.hough_px_per_mm / px_per_mm)
    if f < 0.95:
        small = cv2.resize(blurred, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        small_mask = cv2.resize(tomato, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
        small_valid = None if valid is None else cv2.resize(valid, (small.shape[1], small.shape[0]),
                                                            interpolation=cv2.INTER_NEAREST)
        small_fruit = None if fruit is None else cv2.resize(fruit, (small.shape[1], small.shape[0]),
                                                            interpolation=cv2.INTER_NEAREST)
    else:
        f, small, small_mask, small_valid, small_fruit = 1.0, blurred, tomato, valid, fruit
    small_inside = small_valid
    if small_valid is not None:  # rim samples on the photo's border line see the black margin
        small_valid = cv2.erode(small_valid, np.ones((5, 5), np.uint8))
    ppm_small = px_per_mm * f
    cand = hough_candidates(small, ppm_small, p)
    edges = cv2.Canny(small, p.canny_high / 2, p.canny_high)
    edge_dist = cv2.distanceTransform(cv2.bitwise_not(edges), cv2.DIST_L2, 3)
    grad = (cv2.Sobel(small, cv2.CV_32F, 1, 0), cv2.Sobel(small, cv2.CV_32F, 0, 1))
    if len(cand) > p.max_candidates:  # bounded work on a frame full of edges (noise)
        cand = cand[:p.max_candidates]
    if small_fruit is not None:  # arcs of the fruit's outline: hidden and border-cut fruit
        cand = np.vstack([cand, outline_candidates(small_fruit, ppm_small, p, small_valid)])
    lookup = RimLookup(edge_dist, grad, 1.0 * ppm_small)  # shared by every rim_support below
    cand = np.vstack([cand, best_radius(cand, edge_dist, grad, ppm_small, p, small_valid, lookup)])
    fruit_edges = None if p.fruit_edge_gap_mm <= 0 else \
        FruitEdges.of(edge_dist, grad, lookup.tol_px, small_mask, p.fruit_edge_gap_mm * ppm_small, lookup)
    idx = choose_circles(cand, small_mask, edge_dist, grad, ppm_small, p, small_valid, small_fruit,
                         small_inside, lookup, fruit_edges)
    chosen = cand[idx] if len(idx) else np.zeros((0, 3))
    if small_fruit is not None and p.hidden_pass:  # fruit under their neighbours or the border
        def hidden(kept: np.ndarray) -> np.ndarray:
            return hidden_circles(kept, edges, grad, edge_dist, small_mask, small_fruit, ppm_small, p,
                                  small_valid, small_inside, lookup, fruit_edges)
        chosen = retest_odd_sizes(chosen, hidden)
        chosen = np.vstack([chosen, hidden(chosen)])
    chosen = chosen / f
    if len(chosen) and p.refine:
        edges = cv2.Canny(blurred, p.canny_high / 2, p.canny_high)
        ys, xs = _nonzero(edges)
        at = ys * blurred.shape[1] + xs
        g = np.stack([cv2.Sobel(blurred, cv2.CV_32F, 1, 0).reshape(-1).take(at),
                      cv2.Sobel(blurred, cv2.CV_32F, 0, 1).reshape(-1).take(at)], 1)
        g /= np.maximum(np.linalg.norm(g, axis=1), 1e-9)[:, None]
        if valid is not None:  # the black margin beyond the photo's border has edges too
            keep = cv2.erode(valid, np.ones((5, 5), np.uint8)).reshape(-1).take(at) > 0
            xs, ys, g = xs[keep], ys[keep], g[keep]
        chosen = refine_circles(chosen, np.stack([xs, ys], 1).astype(float), g)
    if valid is None or len(chosen) == 0:
        cut = np.zeros(len(chosen), bool)
    else:
        cut = seen_fraction(valid, chosen) < 0.97
    return TomatoResult(chosen[:, :2].copy(), chosen[:, 2].copy(), cand / f, cut)
