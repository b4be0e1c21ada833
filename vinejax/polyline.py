"""Polylines in the plane: arc length, resampling, points at arc lengths, projection of points.

A polyline is a ``(K, 2)`` float array of vertices in order; points are ``(P, 2)`` (a single
``(2,)`` point is accepted as ``P = 1``). Lengths come out in the units of the coordinates
(pixels for image features, mm or m elsewhere). Every function takes the polyline first and the
points second. NumPy, float64; the JAX twin used inside the grasp core is
``vinejax.geometry.candidates.interp_polyline``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinejax.errors import InputError


def _as_poly(poly: np.ndarray) -> np.ndarray:
    return np.asarray(poly, np.float64).reshape(-1, 2)


def cumulative_length(poly: np.ndarray) -> np.ndarray:
    """Arc length at each vertex of ``poly (K, 2)``: ``(K,)``, starting at 0 (empty for K = 0)."""
    p = _as_poly(poly)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(_chords(p))])


def length(poly: np.ndarray) -> float:
    """Total length of ``poly (K, 2)`` (0 for fewer than two vertices)."""
    p = _as_poly(poly)
    return float(_chords(p).sum()) if len(p) > 1 else 0.0


def _chords(p: np.ndarray) -> np.ndarray:
    """Segment lengths ``(K-1,)`` of ``p (K, 2)``: the norms of the steps, x and y apart (the same
    sums as ``np.linalg.norm(..., axis=1)``, without a reduction over an axis of two)."""
    dx, dy = p[1:, 0] - p[:-1, 0], p[1:, 1] - p[:-1, 1]
    return np.sqrt(dx * dx + dy * dy)


def point_at(poly: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """Points at arc lengths ``s`` (any shape ``S``) along ``poly (K, 2)``, K ≥ 1: ``S + (2,)``.

    ``s`` is clamped to ``[0, length(poly)]``; zero-length segments are skipped.
    """
    p = _as_poly(poly)
    cum = cumulative_length(p)
    keep = np.concatenate([[True], np.diff(cum) > 0])  # np.interp needs increasing abscissae
    cum, p = cum[keep], p[keep]
    s = np.asarray(s, np.float64)
    return np.stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])], axis=-1)


def resample(poly: np.ndarray, k: int) -> np.ndarray | None:
    """``poly (M, 2)`` resampled to ``k`` points uniformly spaced in arc length, ``(k, 2)``,
    ends kept; None when it has fewer than two distinct points."""
    total = length(poly)
    if not total > 0:
        return None
    return point_at(poly, np.linspace(0.0, total, k))


@dataclass(frozen=True)
class Projection:
    """The closest point of a polyline ``(K, 2)`` to each of ``P`` points.

    Attributes:
        distance: ``(P,)`` distance from each point to the polyline.
        s: ``(P,)`` arc length of the closest point (foot) from the first vertex.
        t: ``(P,)`` polyline parameter of the foot in ``[0, K-1]``: segment index + fraction.
        foot: ``(P, 2)`` the closest points.
        tangent: ``(P, 2)`` unit direction of the segment holding the foot (zeros on a
            zero-length segment).
    """

    distance: np.ndarray
    s: np.ndarray
    t: np.ndarray
    foot: np.ndarray
    tangent: np.ndarray


def project(poly: np.ndarray, points: np.ndarray) -> Projection:
    """Project ``points (P, 2)`` (or one ``(2,)``) onto ``poly (K, 2)``, K ≥ 1.

    Ties between segments go to the earlier segment. A single-vertex polyline projects everything
    onto that vertex.
    """
    p = _as_poly(poly)
    a, d, seg_len, frac, dist = _segment_distances(p, _as_poly(points))
    i = np.argmin(dist, axis=1)
    rows = np.arange(len(dist))
    f = frac[rows, i]
    tangent = np.where(seg_len[i, None] > 0, d[i] / np.where(seg_len > 0, seg_len, 1.0)[i, None], 0.0)
    return Projection(distance=dist[rows, i], s=cumulative_length(p)[i] + f * seg_len[i], t=i + f,
                      foot=a[i] + f[:, None] * d[i], tangent=tangent)


def _segment_distances(p: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per point and segment of ``p (K, 2)``: the segments' starts ``a`` and vectors ``d``
    ``(K-1, 2)``, lengths ``(K-1,)``, the foot's fraction along each ``(P, K-1)`` and the distance
    to it ``(P, K-1)``. x and y are kept apart: the same sums as reducing ``(..., 2)`` arrays,
    several times faster than reducing over a last axis of two."""
    if len(p) == 0:
        raise InputError("cannot project onto an empty polyline")
    if len(p) == 1:
        p = np.concatenate([p, p])
    a, d = p[:-1], np.diff(p, axis=0)                                     # (K-1, 2)
    dx, dy = d[:, 0], d[:, 1]
    seg_len = np.sqrt(dx * dx + dy * dy)                                  # (K-1,)
    rx = pts[:, 0, None] - a[None, :, 0]                                  # (P, K-1)
    ry = pts[:, 1, None] - a[None, :, 1]
    frac, dist = _foot(rx, ry, dx, dy, seg_len)
    return a, d, seg_len, frac, dist


def _foot(rx: np.ndarray, ry: np.ndarray, dx: np.ndarray, dy: np.ndarray, seg_len: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """The foot's fraction along each segment and the distance to it, for points at ``(rx, ry)``
    from segment starts, segment vectors ``(dx, dy)`` of length ``seg_len`` (broadcast, element
    by element: any pairing of points and segments gets the same values)."""
    frac = np.clip((rx * dx + ry * dy) / np.maximum(seg_len ** 2, 1e-300), 0.0, 1.0)
    qx, qy = rx - frac * dx, ry - frac * dy
    return frac, np.sqrt(qx * qx + qy * qy)


def distance(poly: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance ``(P,)`` from each of ``points (P, 2)`` to ``poly (K, 2)``, K ≥ 1 (that of
    :func:`project`, without the feet)."""
    return _segment_distances(_as_poly(poly), _as_poly(points))[-1].min(axis=1)


#: Segments per box in :func:`within`.
_WITHIN_BLOCK = 16


def within(poly: np.ndarray, points: np.ndarray, tol: float) -> np.ndarray:
    """``distance(poly, points) <= tol``, bool ``(P,)``, for ``poly (K, 2)`` (K ≥ 1) and ``points
    (P, 2)``: the same answers, from the distances to the segments near each point only.

    The segments go in runs of :data:`_WITHIN_BLOCK`; a point is measured against the runs
    whose bounding box, grown by ``tol`` and a unit to spare for rounding, holds it (a segment
    within ``tol`` lies in such a box), each distance by :func:`_foot`, as
    :func:`_segment_distances` measures it (the same values). A long peduncle and many branch ends: a few per cent
    of the (point, segment) pairs of :func:`distance`.
    """
    p, pts = _as_poly(poly), _as_poly(points)
    if len(p) < 2 * _WITHIN_BLOCK or len(pts) == 0:
        return distance(p, pts) <= tol
    a, d = p[:-1], np.diff(p, axis=0)                                     # (S, 2)
    dx, dy = d[:, 0], d[:, 1]
    seg_len = np.sqrt(dx * dx + dy * dy)
    n_seg = len(a)
    n_blk = -(-n_seg // _WITHIN_BLOCK)
    # vertices of block b: b * BLOCK .. (b + 1) * BLOCK (its segments' ends), the last repeated
    idx = np.minimum(np.arange(n_blk)[:, None] * _WITHIN_BLOCK + np.arange(_WITHIN_BLOCK + 1), len(p) - 1)
    v = p[idx]                                                            # (B, BLOCK + 1, 2)
    reach = float(tol) + 1.0
    lo, hi = v.min(axis=1) - reach, v.max(axis=1) + reach                 # (B, 2)
    near = ((pts[:, None, 0] >= lo[None, :, 0]) & (pts[:, None, 0] <= hi[None, :, 0])
            & (pts[:, None, 1] >= lo[None, :, 1]) & (pts[:, None, 1] <= hi[None, :, 1]))
    pi, bi = np.nonzero(near)
    seg = np.minimum(bi[:, None] * _WITHIN_BLOCK + np.arange(_WITHIN_BLOCK), n_seg - 1).reshape(-1)
    pi = np.repeat(pi, _WITHIN_BLOCK)
    _, dist = _foot(pts[pi, 0] - a[seg, 0], pts[pi, 1] - a[seg, 1], dx[seg], dy[seg], seg_len[seg])
    out = np.zeros(len(pts), bool)
    out[pi[dist <= tol]] = True
    return out
