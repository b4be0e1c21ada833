"""Fixed-shape, padded, masked batches of trusses for the JAX grasp core.

A :class:`TrussBatch` holds B trusses. Counts that vary between trusses (tomatoes N, junctions J,
stem segments S) are padded up to a *bucket* (a small set of sizes), so a new tomato count reuses a
compiled function instead of recompiling. The peduncle is resampled to K points uniformly spaced
in arc length; positions along it are arc lengths ``s = step * t`` with ``t`` in ``[0, K-1]`` the
polyline parameter and ``step`` the mean chord of the resampled polyline (px). Junctions are stored
as such arc lengths, found by projecting the junction points onto the resampled polyline.

Everything is in pixels of the original image; ``px_per_mm`` converts the gripper (mm) to px.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vinejax import polyline
from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.geometry.gripper import GripperParams

#: Padding sizes for tomatoes, junctions, stem segments and grasp candidates; beyond the last
#: bucket the next power of two is used.
TOMATO_BUCKETS = (8, 16, 32, 64)
JUNCTION_BUCKETS = (8, 16, 32)
SEGMENT_BUCKETS = (16, 32, 64, 128)
CANDIDATE_BUCKETS = (16, 32, 64, 128, 256, 512, 1024)
#: Peduncle samples per truss.
DEFAULT_K = 64
#: Candidate spacing the packer guarantees along the caged part of the peduncle, mm.
CANDIDATE_SPACING_MM = 1.0
#: Longest piece a stem branch polyline is cut into for the clearance test, mm.
BRANCH_SEGMENT_MM = 5.0
#: At most this many segments per branch polyline.
MAX_SEGMENTS_PER_BRANCH = 6


def bucket(n: int, sizes: Sequence[int]) -> int:
    """Smallest size in ``sizes`` that holds ``n`` (next power of two beyond the last)."""
    for s in sizes:
        if n <= s:
            return int(s)
    return int(2 ** math.ceil(math.log2(max(n, 1))))


@dataclass(frozen=True)
class TrussBatch:
    """B padded trusses (pixels). Padded entries are zeros with mask False.

    Attributes:
        centers: tomato centres ``(B, N, 2)`` px.
        radii: tomato radii ``(B, N)`` px.
        tomato_mask: ``(B, N)`` bool.
        peduncle: resampled peduncle ``(B, K, 2)`` px, uniform in arc length.
        peduncle_step: arc length between consecutive peduncle samples ``(B,)`` px (0 = none).
        peduncle_valid: ``(B,)`` bool, a peduncle of positive length exists.
        junction_s: junction arc lengths along the peduncle ``(B, J)`` px, sorted.
        junction_mask: ``(B, J)`` bool.
        segments: other stem parts as line segments ``(B, S, 2, 2)`` px (segment, end, xy).
        segment_mask: ``(B, S)`` bool.
        px_per_mm: ``(B,)`` image scale.
        n_candidates: static number C of grasp candidates per truss (pytree metadata).
        candidate_spacing_mm: static spacing of the candidates along the stem, mm.
    """

    centers: jax.Array
    radii: jax.Array
    tomato_mask: jax.Array
    peduncle: jax.Array
    peduncle_step: jax.Array
    peduncle_valid: jax.Array
    junction_s: jax.Array
    junction_mask: jax.Array
    segments: jax.Array
    segment_mask: jax.Array
    px_per_mm: jax.Array
    n_candidates: int
    candidate_spacing_mm: float = CANDIDATE_SPACING_MM

    @property
    def size(self) -> int:
        """Number of trusses B."""
        return int(self.px_per_mm.shape[0])

    @property
    def shapes(self) -> dict[str, int]:
        """The padded sizes ``{"B", "N", "K", "J", "S", "C"}``."""
        return {"B": self.size, "N": int(self.radii.shape[1]), "K": int(self.peduncle.shape[1]),
                "J": int(self.junction_s.shape[1]), "S": int(self.segments.shape[1]),
                "C": int(self.n_candidates)}

    def truss(self, i: int) -> dict[str, Any]:
        """Truss ``i`` as float64 NumPy arrays with the padding removed (the reference's input)."""
        tm = np.asarray(self.tomato_mask[i])
        jm = np.asarray(self.junction_mask[i])
        sm = np.asarray(self.segment_mask[i])
        valid = bool(self.peduncle_valid[i])
        return {
            "centers": np.asarray(self.centers[i], np.float64)[tm],
            "radii": np.asarray(self.radii[i], np.float64)[tm],
            "peduncle": np.asarray(self.peduncle[i], np.float64) if valid else np.zeros((0, 2)),
            "peduncle_step": float(self.peduncle_step[i]) if valid else 0.0,
            "junction_s": np.asarray(self.junction_s[i], np.float64)[jm],
            "segments": np.asarray(self.segments[i], np.float64)[sm],
            "px_per_mm": float(self.px_per_mm[i]),
            "n_candidates": int(self.n_candidates),
            "candidate_spacing_mm": float(self.candidate_spacing_mm),
        }


#: The array fields of a :class:`TrussBatch`, in order.
_ARRAY_FIELDS = ("centers", "radii", "tomato_mask", "peduncle", "peduncle_step", "peduncle_valid",
                 "junction_s", "junction_mask", "segments", "segment_mask", "px_per_mm")

jax.tree_util.register_dataclass(
    TrussBatch,
    data_fields=list(_ARRAY_FIELDS),
    meta_fields=["n_candidates", "candidate_spacing_mm"],
)


# ----------------------------------------------------------------------------- branches

def branch_to_segments(branch: np.ndarray, px_per_mm: float) -> np.ndarray:
    """Cut a stem-branch polyline ``(M, 2)`` into at most :data:`MAX_SEGMENTS_PER_BRANCH`
    chords of about :data:`BRANCH_SEGMENT_MM`; returns ``(n, 2, 2)`` (a single point gives one
    zero-length segment)."""
    p = np.asarray(branch, np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((0, 2, 2))
    # One pass over the vertices (a control loop packs ~20 branches per frame): the same
    # points as polyline.resample(p, n + 1), without measuring the branch twice, and written
    # into place (each np.stack / np.linspace costs more than its arithmetic here).
    d = p[1:] - p[:-1]
    steps = np.hypot(d[:, 0], d[:, 1])
    length = float(steps.sum())
    if length <= 0:
        return np.stack([p[0], p[0]])[None]
    n = min(max(math.ceil(length / (BRANCH_SEGMENT_MM * px_per_mm)), 1), MAX_SEGMENTS_PER_BRANCH)
    if len(p) - 1 <= n:
        q = p
    else:
        cum = np.empty(len(p))
        cum[0] = 0.0
        np.cumsum(steps, out=cum[1:])
        if not steps.all():                                   # np.interp needs increasing abscissae
            keep = np.concatenate([[True], steps > 0])
            cum, p = cum[keep], p[keep]
        q = np.empty((n + 1, 2))
        s = _linspace_to(length, n)
        q[:, 0] = np.interp(s, cum, p[:, 0])
        q[:, 1] = np.interp(s, cum, p[:, 1])
    out = np.empty((len(q) - 1, 2, 2))
    out[:, 0] = q[:-1]
    out[:, 1] = q[1:]
    return out


def _linspace_to(stop: float, n: int) -> np.ndarray:
    """``np.linspace(0.0, stop, n + 1)`` for ``stop > 0``, ``n >= 1``: the same values (``k *
    (stop / n)``, the last one ``stop``), without its general argument handling."""
    step = stop / n
    if not step > 0:                                          # an underflow: NumPy's own care
        return np.linspace(0.0, stop, n + 1)
    s = np.arange(n + 1, dtype=np.float64)
    s *= step
    s[-1] = stop
    return s


# ----------------------------------------------------------------------------- packing

@dataclass
class _Packed:
    centers: np.ndarray
    radii: np.ndarray
    peduncle: np.ndarray | None
    step: float
    junction_s: np.ndarray
    segments: np.ndarray
    px_per_mm: float


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or infinity")
    return a


def _pack_one(f: TrussFeatures, k: int, label: str) -> _Packed:
    ppm = float(f.px_per_mm)
    if not (math.isfinite(ppm) and ppm > 0):
        raise InputError(f"{label}: px_per_mm must be a positive number, got {f.px_per_mm}")
    centers = _finite(np.asarray(f.centers, np.float64), f"{label}: tomato centres")
    radii = _finite(np.asarray(f.radii, np.float64), f"{label}: tomato radii")
    if centers.size == 0 and radii.size == 0:
        centers, radii = np.zeros((0, 2)), np.zeros((0,))
    if centers.ndim != 2 or centers.shape[1] != 2 or radii.shape != (len(centers),):
        raise InputError(f"{label}: centres must be (N, 2) and radii (N,), got "
                         f"{centers.shape} and {radii.shape}")
    if np.any(radii <= 0):
        raise InputError(f"{label}: tomato radii must be positive, got min {radii.min():.3g}")
    ped = _finite(np.asarray(f.peduncle, np.float64).reshape(-1, 2), f"{label}: peduncle")
    junctions = _finite(np.asarray(f.junctions, np.float64).reshape(-1, 2), f"{label}: junctions")
    poly = polyline.resample(ped, k)
    step, js = 0.0, np.zeros((0,))
    if poly is not None:
        step = polyline.length(poly) / (k - 1)
        if step <= 0:
            poly = None
    if poly is not None and len(junctions):
        t = polyline.project(poly, junctions).t
        js = np.sort(t * step)
    segs = [branch_to_segments(_finite(np.asarray(b, np.float64), f"{label}: branches"), ppm)
            for b in f.branches]
    segments = np.concatenate(segs) if segs else np.zeros((0, 2, 2))
    return _Packed(centers, radii, poly, step, js, segments, ppm)


def window_candidates(junction_s: np.ndarray, px_per_mm: float, space_mm: float,
                      spacing_mm: float = CANDIDATE_SPACING_MM) -> int:
    """Number of candidates ``spacing_mm`` apart in the space windows ``[s_j + L, s_{j+1} - L]``
    between consecutive junctions (arc lengths ``junction_s`` px, sorted)."""
    js = np.sort(np.asarray(junction_s, np.float64))
    lengths = (js[1:] - js[:-1] - 2 * space_mm * px_per_mm) / (spacing_mm * px_per_mm)
    return int(np.where(lengths >= 0, np.floor(lengths) + 1, 0).sum()) if len(js) >= 2 else 0


def pack_features(features: Sequence[TrussFeatures] | TrussFeatures, *, k: int = DEFAULT_K,
                  n_candidates: int | None = None, min_sizes: dict[str, int] | None = None,
                  candidate_spacing_mm: float = CANDIDATE_SPACING_MM,
                  space_mm: float | None = None, dtype: Any = jnp.float32,
                  to_device: bool = True) -> TrussBatch:
    """Pack trusses into a :class:`TrussBatch`.

    Args:
        features: one or more :class:`TrussFeatures` (pixels).
        k: peduncle samples K.
        n_candidates: candidate count C; default: the bucket that holds every truss's candidates
            (``candidate_spacing_mm`` apart in the space windows of a gripper with L =
            ``space_mm``); planning with a smaller L re-runs with a larger C automatically.
        candidate_spacing_mm: candidate spacing along the stem, mm (the same on every truss,
            so a truss gets the same candidates whatever batch it is packed in).
        space_mm: L used to size C; default the PincherX 150 gripper's.
        min_sizes: lower bounds for the padded sizes ``{"N", "J", "S"}`` (to share a compiled
            function between batches).
        dtype: float dtype of the arrays (float32 default).
        to_device: place the arrays on the default JAX device (default); False keeps them as
            NumPy arrays, which a compiled function takes as they are (one truss per frame in a
            control loop: no ``device_put`` of eleven small arrays).

    Raises:
        InputError: NaN/inf coordinates, non-positive radii or scale, mismatched shapes.
    """
    if isinstance(features, TrussFeatures):
        features = [features]
    if k < 2:
        raise InputError(f"k must be >= 2, got {k}")
    packed = [_pack_one(f, k, f.image or f"truss {i}") for i, f in enumerate(features)]
    if not packed:
        raise InputError("no trusses to pack")
    mins = {"N": 0, "J": 0, "S": 0, **(min_sizes or {})}
    n = bucket(max(mins["N"], *[len(p.radii) for p in packed]), TOMATO_BUCKETS)
    j = bucket(max(mins["J"], *[len(p.junction_s) for p in packed]), JUNCTION_BUCKETS)
    s = bucket(max(mins["S"], *[len(p.segments) for p in packed]), SEGMENT_BUCKETS)
    if n_candidates is None:
        if space_mm is None:
            space_mm = GripperParams.default().space_mm
        need = max(window_candidates(p.junction_s, p.px_per_mm, space_mm, candidate_spacing_mm)
                   for p in packed)
        n_candidates = bucket(need, CANDIDATE_BUCKETS)
    b = len(packed)
    centers, radii, tmask = np.zeros((b, n, 2)), np.zeros((b, n)), np.zeros((b, n), bool)
    ped, step, pvalid = np.zeros((b, k, 2)), np.zeros(b), np.zeros(b, bool)
    js, jmask = np.zeros((b, j)), np.zeros((b, j), bool)
    segs, smask = np.zeros((b, s, 2, 2)), np.zeros((b, s), bool)
    ppm = np.zeros(b)
    for i, p in enumerate(packed):
        m = len(p.radii)
        centers[i, :m], radii[i, :m], tmask[i, :m] = p.centers, p.radii, True
        if p.peduncle is not None:
            ped[i], step[i], pvalid[i] = p.peduncle, p.step, True
        m = len(p.junction_s)
        js[i, :m], jmask[i, :m] = p.junction_s, True
        if m:
            js[i, m:] = p.junction_s[-1]  # keep padding sorted
        m = len(p.segments)
        segs[i, :m], smask[i, :m] = p.segments, True
        ppm[i] = p.px_per_mm
    # device_put, not jnp.asarray: that compiles a copy (and a cast) for every new batch shape
    # (one device_put for all fields; none at all with to_device False)
    f = lambda a: a.astype(dtype, copy=False)  # noqa: E731
    fields: tuple[Any, ...] = (f(centers), f(radii), tmask, f(ped), f(step), pvalid, f(js), jmask,
                               f(segs), smask, f(ppm))
    arrays = dict(zip(_ARRAY_FIELDS, jax.device_put(fields) if to_device else fields))
    return TrussBatch(**arrays, n_candidates=int(n_candidates), candidate_spacing_mm=float(candidate_spacing_mm))


def pack_json(records: Sequence[dict[str, Any]], **kwargs: Any) -> TrussBatch:
    """Pack features-JSON dicts (:meth:`TrussFeatures.to_json`'s format); keyword arguments as
    :func:`pack_features`."""
    return pack_features([TrussFeatures.from_json(r) for r in records], **kwargs)


def unpack_features(batch: TrussBatch) -> list[TrussFeatures]:
    """The batch back as :class:`TrussFeatures` (resampled peduncle, junction points on it,
    branches as two-point polylines)."""
    out = []
    for i in range(batch.size):
        t = batch.truss(i)
        ped = t["peduncle"]
        junctions = np.zeros((0, 2))
        if len(ped) and len(t["junction_s"]):
            junctions = point_at(ped, t["peduncle_step"], t["junction_s"])
        out.append(TrussFeatures(
            px_per_mm=t["px_per_mm"], centers=t["centers"], radii=t["radii"], peduncle=ped,
            junctions=junctions, ends=ped[[0, -1]] if len(ped) else np.zeros((0, 2)),
            branches=[seg for seg in t["segments"]]))
    return out


def point_at(poly: np.ndarray, step: float, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s (...,)`` px on a uniformly resampled polyline ``(K, 2)``."""
    k = len(poly)
    t = np.clip(np.asarray(s, np.float64) / step, 0.0, k - 1)
    i = np.minimum(np.floor(t).astype(int), k - 2)
    frac = (t - i)[..., None]
    return poly[i] * (1 - frac) + poly[i + 1] * frac
