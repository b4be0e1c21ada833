"""Hard grasp-candidate scoring along the peduncle (JAX, batched, fixed shapes).

Candidates are points ``candidate_spacing_mm`` (1 mm) apart in arc length along the peduncle,
inside the space windows ``[s_j + L, s_{j+1} - L]`` between consecutive junctions: everywhere else
(a) or (b) fails by definition, so sampling only the windows gives the same winner for a
fraction of the work (:func:`candidate_positions`); padding candidates are marked invalid. Each is scored by:

(a) rigid-part caging: a junction strictly before and one strictly after it along the stem;
(b) space: at least L (``space_mm``) from every junction along the stem;
(c) clearance: the two finger footprints, rectangles ``finger_width`` along the stem by
    ``finger_thickness`` across it with inner faces ``opening`` apart, centred on the stem, overlap
    no tomato's effective disc (:func:`~vinejax.geometry.gripper.effective_tomato_radius`, grown
    by ``tomato_margin``), and the region they sweep when closing (both footprints and the gap
    between them) meets no other stem segment (grown by ``stem_margin``).

Clearance is scored for several gripper *variants* at every position (:func:`variant_table`):
openings from ``opening_mm`` down to ``stem_width + 2 * position_error`` and approach-angle
offsets 0, +-step, +-2 step around the stem-aligned closing direction (the fingers still cage the
stem when they close across it at a modest angle). A position is clear when one variant is; it
takes the first clear variant in order of preference (widest opening, then smallest offset), else
the least-obstructed one (penetration depth of the footprints into the tomato discs and stem
segments, mm). Whether a variant is clear is decided exactly by interval tests that share one
pass over the obstacles among all openings of an approach angle (:func:`_blocked_openings`); the
graded penetration costs a pass per variant and is only needed to rank blocked positions.
:mod:`vinejax.geometry.winners` finds the same winners while scoring only the few candidates
nearest the centre of mass.

Choice (lexicographic): among clear feasible candidates the one closest to the centre of mass
(balance condition); when none is clear, the least-obstructed candidate satisfying (a) and (b)
(penetration <= ``max_penetration_mm``), closest to the centre of mass among equals, flagged
``winner_clear = False``. The stem direction is the chord of the peduncle over the finger width.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from vinejax.geometry.batch import TrussBatch
from vinejax.geometry.com import center_of_mass
from vinejax.geometry.gripper import GripperParams, effective_tomato_radius

#: ``GraspBatch.reason`` codes, index -> the reason string of :class:`vinejax.features.Grasp2D`.
REASONS = ("", "no_tomatoes", "no_peduncle", "no_junction_pair", "no_space", "no_clear_candidate")


#: Openings tried, as fractions of the way from ``opening_mm`` (0, the widest: most tolerant of
#: positioning error, tried first) to :attr:`GripperParams.min_opening_mm` (1).
OPENING_FRACTIONS = (0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0)
#: Approach-angle offsets tried, in multiples of ``angle_step_deg``, in order of preference.
OFFSET_STEPS = (0.0, 1.0, -1.0, 2.0, -2.0)
#: ``(unroll_max, unroll)`` of the obstacle loops (:func:`_fold`), by layout: trusses on the minor
#: axis (few points each: a ``lax.scan`` one obstacle per step, its body one fused loop; unrolled
#: copies fuse badly on XLA's CPU backend, 2-9x slower) / on the major axis (many points each).
_VARIANT_UNROLL = {0: (0, 1), 1: (4, 4)}
#: Clearance of at most this many points per truss runs with the trusses on the minor axis.
SMALL_X = 16
#: Number of gripper variants (opening, offset) scored at every candidate position.
N_VARIANTS = len(OPENING_FRACTIONS) * len(OFFSET_STEPS)


def variant_table(gripper: GripperParams, dtype) -> tuple[jax.Array, jax.Array]:
    """Openings ``(NO,)`` mm (widest first) and approach-angle offsets ``(NA,)`` rad (0 first)
    of the gripper variants, in ``dtype``; variant ``v = k * NA + a`` is opening k with offset a."""
    g = gripper
    o_min = jnp.minimum(g.opening_mm, g.stem_width_mm + 2.0 * g.position_error_mm)
    openings = g.opening_mm - jnp.asarray(OPENING_FRACTIONS, dtype) * (g.opening_mm - o_min)
    offsets = jnp.deg2rad(g.angle_step_deg) * jnp.asarray(OFFSET_STEPS, dtype)
    return openings, offsets


@dataclass(frozen=True)
class WinnerFields:
    """The winner of each truss, shared by :class:`GraspBatch` and
    :class:`~vinejax.geometry.winners.GraspWinners` (the attributes are documented there)."""

    found: jax.Array
    reason: jax.Array
    xy: jax.Array
    angle: jax.Array
    s: jax.Array
    index: jax.Array
    com: jax.Array
    distance: jax.Array


@dataclass(frozen=True)
class GraspBatch(WinnerFields):
    """Winners and the whole scored candidate set of a :class:`TrussBatch` (pixels, radians).

    Attributes:
        found: ``(B,)`` bool.
        reason: ``(B,)`` int32 index into :data:`REASONS` (0 when found).
        xy: winning grasp centre ``(B, 2)`` px (zeros when not found).
        angle: closing direction ``(B,)`` rad in ``(-pi/2, pi/2]``.
        s: winner's arc length along the peduncle ``(B,)`` px.
        index: winner's candidate index ``(B,)`` int32.
        com: centre of mass ``(B, 2)`` px.
        distance: winner's distance to the centre of mass ``(B,)`` px (inf when not found).
        cand_xy, cand_s, cand_angle: candidates ``(B, C, 2)``, ``(B, C)``, ``(B, C)``.
        caged, spaced, clear: conditions (a), (b), (c) per candidate ``(B, C)`` bool (False on
            padding candidates past the last junction).
        feasible: all three and the truss usable ``(B, C)`` bool.
        cand_distance: distance to the centre of mass ``(B, C)`` px.
        cand_valid: ``(B, C)`` bool, a real candidate (not padding).
        needed: ``(B,)`` int32, candidates the truss's space windows hold (> C: truncated;
            :func:`vinejax.geometry.plan_batch` then re-runs with a larger C).
        winner_clear: ``(B,)`` bool, the winner satisfies (c) (False: the least-obstructed
            fallback, or not found).
        penetration: winner's penetration ``(B,)`` mm (0 when clear).
        opening: winner's finger opening ``(B,)`` mm.
        offset: winner's approach-angle offset from the stem-aligned closing direction ``(B,)`` rad.
        cand_penetration, cand_opening, cand_offset: the same per candidate ``(B, C)``, for its
            chosen variant (the first clear one in preference order, else the least obstructed);
            ``cand_angle`` is that variant's closing direction.
    """

    cand_xy: jax.Array
    cand_s: jax.Array
    cand_angle: jax.Array
    caged: jax.Array
    spaced: jax.Array
    clear: jax.Array
    feasible: jax.Array
    cand_distance: jax.Array
    cand_valid: jax.Array
    needed: jax.Array
    winner_clear: jax.Array
    penetration: jax.Array
    opening: jax.Array
    offset: jax.Array
    cand_penetration: jax.Array
    cand_opening: jax.Array
    cand_offset: jax.Array


jax.tree_util.register_dataclass(
    GraspBatch, data_fields=list(GraspBatch.__dataclass_fields__), meta_fields=[])


def wrap_half_pi(a: jax.Array) -> jax.Array:
    """Wrap angles to ``(-pi/2, pi/2]`` (a gripper closing direction is symmetric)."""
    return jnp.pi / 2 - jnp.mod(jnp.pi / 2 - a, jnp.pi)


def interp_polyline(poly: jax.Array, step: jax.Array, s: jax.Array) -> jax.Array:
    """Points at arc lengths ``s (B, C)`` on uniformly resampled polylines ``(B, K, 2)``,
    ``step (B,)`` px per sample; ``s`` is clamped to the polyline. Returns ``(B, C, 2)``."""
    b, k = poly.shape[0], poly.shape[1]
    t = jnp.clip(s / jnp.where(step > 0, step, 1.0)[:, None], 0.0, k - 1.0)
    i = jnp.clip(jnp.floor(t), 0, k - 2).astype(jnp.int32)
    frac = (t - i)[..., None]
    # One gather of rows of the flattened (B * K, 2) array: XLA's CPU gather is much faster on
    # that than take_along_axis over the middle axis.
    flat = poly.reshape(b * k, 2)
    row = jnp.arange(b, dtype=jnp.int32)[:, None] * k + i
    p0, p1 = flat[row], flat[row + 1]
    return p0 + frac * (p1 - p0)


def distance_to(p: jax.Array, q: jax.Array) -> jax.Array:
    """Euclidean distance between points ``p (..., 2)`` and ``q (..., 2)`` (broadcast), written
    out per coordinate (a reduction over a minor axis of 2 is slow on XLA's CPU backend)."""
    d = p - q
    return jnp.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)


def _fold(step, init, xs, axis: int = 1, unroll_max: int = 64, unroll: int = 16):
    """``acc = step(acc, (x[:, k:k+1] for x in xs))`` for k over axis 1 of the ``(B, M)`` arrays
    ``xs`` (``axis=0``: ``x[k:k+1]`` over the rows of ``(M, B)`` arrays): unrolled in Python when
    M <= ``unroll_max`` (fastest), else a ``lax.scan`` unrolled ``unroll`` steps at a time
    (bounded compile time for large padded counts)."""
    m = xs[0].shape[axis]
    if m <= unroll_max:
        acc = init
        for k in range(m):
            acc = step(acc, tuple(x[k:k + 1] if axis == 0 else x[:, k:k + 1] for x in xs))
        return acc
    major = tuple(x[:, None, :] if axis == 0 else jnp.moveaxis(x, 1, 0)[..., None] for x in xs)
    acc, _ = jax.lax.scan(lambda a, x: (step(a, x), None), init, major, unroll=unroll)
    return acc


def materialize(*arrays: jax.Array) -> tuple[jax.Array, ...]:
    """The arrays, computed once before their consumers use them. XLA's CPU fusion otherwise
    copies a cheap-looking producer (the candidate positions' select chain over the windows)
    into every consumer, gathers included, and recomputes it there (several times the time of
    the first pass); a ``lax.cond`` is a fusion boundary. Both branches return the same values."""
    first = jnp.ravel(arrays[0])[0]
    return tuple(jax.lax.cond(first == first, lambda a: list(a), lambda a: [jnp.copy(x) for x in a],
                              list(arrays)))


def space_windows(batch: TrussBatch, gripper: GripperParams
                  ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The space windows ``[s_j + L, s_{j+1} - L]`` between consecutive junctions and the
    candidates they hold (see :func:`candidate_positions`): the first candidate's arc length
    ``(B, J-1)`` px, the spacing ``(B, 1)`` px, the candidate count ``(B, J-1)`` (whole numbers,
    in the batch's float dtype) and ``has_pair (B,)``."""
    g = gripper
    jm, js = batch.junction_mask, batch.junction_s
    has_pair = (jnp.sum(jm, axis=1) >= 2) & batch.peduncle_valid
    step = (batch.candidate_spacing_mm * batch.px_per_mm)[:, None]
    space = (g.space_mm * batch.px_per_mm)[:, None]
    lo = js[:, :-1] + space                                            # (B, J-1) window starts
    hi = js[:, 1:] - space
    ok = jm[:, :-1] & jm[:, 1:] & has_pair[:, None]
    length = hi - lo
    # n = floor(len / step) + 1 candidates, centred in the window: both ends <= step / 2 away.
    count = jnp.where(ok & (length >= 0), jnp.floor(length / step) + 1.0, 0.0)
    first = lo + 0.5 * (length - (count - 1.0) * step)
    return first, step, count, has_pair


@jax.jit
def candidates_needed(batch: TrussBatch, gripper: GripperParams) -> jax.Array:
    """``(B,)`` int32, how many candidates each truss's space windows hold (the ``needed`` of
    :func:`candidate_positions`, without placing them: junctions only, cheap)."""
    return jnp.sum(space_windows(batch, gripper)[2], axis=1).astype(jnp.int32)


def candidate_positions(batch: TrussBatch, gripper: GripperParams
                        ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Candidate arc lengths along the peduncle, ``candidate_spacing_mm`` apart, in the *space
    windows* ``[s_j + L, s_{j+1} - L]`` between consecutive junctions, centred in each window so
    that no point of a window is more than half a spacing from a candidate. Outside the windows
    (a) or (b) fails by definition, so they are not sampled.

    Args:
        batch: B trusses; ``junction_s`` sorted with ``junction_mask`` a prefix (as packed).
        gripper: the gripper (mm).

    Returns:
        ``s (B, C)`` px, ``valid (B, C)`` (a real candidate; padding sits at the first junction),
        ``has_pair (B,)`` (a peduncle with at least two junctions), ``needed (B,)`` int32 (how many
        candidates the windows hold; more than C means the last ones were not sampled).
    """
    dt = batch.centers.dtype
    js = batch.junction_s
    first, step, count, has_pair = space_windows(batch, gripper)
    end = jnp.cumsum(count, axis=1)
    start = end - count
    c = jnp.arange(batch.n_candidates, dtype=dt)[None, :]
    s = jnp.broadcast_to(js[:, :1], (js.shape[0], batch.n_candidates))
    for j in range(first.shape[1]):       # unrolled over windows: selects, no gathers
        inside = (c >= start[:, j:j + 1]) & (c < end[:, j:j + 1])
        s = jnp.where(inside, first[:, j:j + 1] + (c - start[:, j:j + 1]) * step, s)
    needed = end[:, -1] if first.shape[1] else jnp.zeros(js.shape[0], dt)
    valid = c < needed[:, None]
    s, valid = materialize(s, valid) if s.size else (s, valid)
    return s, valid, has_pair, needed.astype(jnp.int32)


def stem_tangent(batch: TrussBatch, gripper: GripperParams, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unit stem tangent ``(tx, ty)``, each ``(B, X)``, at arc lengths ``s (B, X)`` px: the chord
    of the peduncle over the finger width (the gripper aligns with it)."""
    g = gripper
    half_w = 0.5 * g.finger_width_mm * batch.px_per_mm[:, None]
    step = batch.peduncle_step
    length = step * (batch.peduncle.shape[1] - 1)
    ahead = interp_polyline(batch.peduncle, step, jnp.minimum(s + half_w, length[:, None]))
    behind = interp_polyline(batch.peduncle, step, jnp.maximum(s - half_w, 0.0))
    chord = ahead - behind
    norm = distance_to(ahead, behind)
    ok = norm > 0
    tx = jnp.where(ok, chord[..., 0] / jnp.where(ok, norm, 1.0), 1.0)
    ty = jnp.where(ok, chord[..., 1] / jnp.where(ok, norm, 1.0), 0.0)
    return tx, ty


def caging_and_space(batch: TrussBatch, gripper: GripperParams, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Conditions (a) caging (a junction strictly before and after) and (b) space (at least L
    from every junction) at arc lengths ``s (B, X)`` px; two ``(B, X)`` bool arrays."""
    g = gripper
    space = g.space_mm * batch.px_per_mm[:, None]
    jm, js = batch.junction_mask, batch.junction_s                   # (B, J)
    has_pair = (jnp.sum(jm, axis=1) >= 2) & batch.peduncle_valid

    # Loops over junctions (and, in clearance(), tomatoes and stem segments): each step is an
    # elementwise update of (B, X) planes, so XLA fuses the unrolled steps into one vectorised
    # pass over the candidates instead of materialising (B, X, J) arrays and reducing a short
    # minor axis.
    def junction_step(acc, x):
        before, after, gap = acc
        sj, mj = x
        return (before | (mj & (sj < s)), after | (mj & (sj > s)),
                jnp.where(mj, jnp.minimum(gap, jnp.abs(s - sj)), gap))

    init = (jnp.zeros(s.shape, bool), jnp.zeros(s.shape, bool), jnp.full(s.shape, jnp.inf, s.dtype))
    before, after, gap = _fold(junction_step, init, (js, jm))
    return before & after & has_pair[:, None], (gap >= space) & has_pair[:, None]


def stem_geometry(batch: TrussBatch, gripper: GripperParams, s: jax.Array) -> dict[str, jax.Array]:
    """Grasp geometry and conditions (a), (b) at arc lengths ``s (B, C)`` px: everything but the
    clearance, which costs most.

    Returns a dict: ``xy (B, C, 2)`` px, ``tx, ty (B, C)`` the unit stem tangent, ``caged``,
    ``spaced`` (bool), ``distance`` to the centre of mass (px), ``com (B, 2)``,
    ``has_tomatoes (B,)``.
    """
    p = interp_polyline(batch.peduncle, batch.peduncle_step, s)      # (B, C, 2)
    tx, ty = stem_tangent(batch, gripper, s)
    caged, spaced = caging_and_space(batch, gripper, s)
    com, has_tomatoes = center_of_mass(batch.centers, batch.radii, batch.tomato_mask)
    return {"xy": p, "tx": tx, "ty": ty, "caged": caged, "spaced": spaced,
            "distance": distance_to(p, com[:, None, :]),
            "com": com, "has_tomatoes": has_tomatoes}


def _to_frame(x, y, px, py, tax, tay):
    """Image points ``(x, y)`` in the frame of grasp points ``(px, py)`` with the (rotated) stem
    tangent ``(tax, tay)``: ``u`` along it, ``v`` along the closing direction ``(-tay, tax)``."""
    ex, ey = x - px, y - py
    return ex * tax + ey * tay, ey * tax - ex * tay


def _tomato_lanes(batch: TrussBatch, reach: jax.Array, axis: int) -> tuple[jax.Array, ...]:
    """``(x, y, effective radius, mask)``, each ``(B, N)`` (``axis=0``: ``(N, B)``): what the
    tomato folds step over; ``reach`` is ``(B, N)``."""
    cols = batch.centers[..., 0], batch.centers[..., 1], reach, batch.tomato_mask
    return tuple(c.T for c in cols) if axis == 0 else cols


def _segment_lanes(batch: TrussBatch, axis: int) -> tuple[jax.Array, ...]:
    """``(x0, y0, x1, y1, mask)``, each ``(B, S)`` (``axis=0``: ``(S, B)``): what the
    stem-segment folds step over."""
    seg = batch.segments
    cols = seg[:, :, 0, 0], seg[:, :, 0, 1], seg[:, :, 1, 0], seg[:, :, 1, 1], batch.segment_mask
    return tuple(c.T for c in cols) if axis == 0 else cols


def _blocked_openings(tomatoes, segments, axis, px, py, tax, tay, inner, outer, half_w,
                      m_stem) -> tuple[jax.Array, ...]:
    """Which openings of one approach angle are blocked, at points ``(px, py) (B, X)`` with the
    (rotated) stem tangent ``(tax, tay)``; ``inner``, ``outer`` ``(NO,)`` lists of ``(B, 1)``
    px; obstacles from :func:`_tomato_lanes`, :func:`_segment_lanes` (``axis=0``: everything
    transposed, points ``(X, B)``, per-truss values ``(1, B)``).

    A tomato of effective radius r at local ``(u, |v|)`` blocks the finger box
    ``[-w/2, w/2] x [in, out]`` iff it lies closer than r to it: with ``du = |u| - w/2`` and
    ``e = sqrt(r^2 - max(du, 0)^2)``, iff ``e^2 > 0`` and ``in - e < |v| < out + e``: the
    rotation and ``e`` are shared by every opening. A stem segment meets the swept region
    ``[-H, H] x [-V, V]`` (H, V grown by the stem margin) iff the boxes overlap along u and
    ``V >= v*``, ``v* = max(min(v0, v1), -max(v0, v1), (|w| - H |dv|) / |du|)`` (separating axes
    v and the segment normal, ``w = u0 dv - v0 du``): ``v*`` is reduced over the segments once
    and compared with every opening's V. Returns one ``(B, X)`` (or ``(X, B)``) bool per opening.
    """
    n_open = len(inner)
    false = jnp.zeros(px.shape, bool)

    def tomato_step(acc, x):
        cx, cy, r, m = x                                               # (B, 1) each
        u, v = _to_frame(cx, cy, px, py, tax, tay)
        v = jnp.abs(v)
        du = jnp.maximum(jnp.abs(u) - half_w, 0.0)
        e2 = r * r - du * du
        e = jnp.sqrt(jnp.maximum(e2, 0.0))
        near = m & (e2 > 0)
        return tuple(acc[k] | (near & (v > inner[k] - e) & (v < outer[k] + e)) for k in range(n_open))

    tomato_hit = _fold(tomato_step, (false,) * n_open, tomatoes, axis, *_VARIANT_UNROLL[axis])

    big_h = half_w + m_stem

    def segment_step(vmin, x):
        x0, y0, x1, y1, m = x
        u0, v0 = _to_frame(x0, y0, px, py, tax, tay)
        u1, v1 = _to_frame(x1, y1, px, py, tax, tay)
        du, dv = u1 - u0, v1 - v0
        u_overlap = (jnp.minimum(u0, u1) <= big_h) & (jnp.maximum(u0, u1) >= -big_h)
        slack = jnp.abs(u0 * dv - v0 * du) - big_h * jnp.abs(dv)
        adu = jnp.abs(du)
        normal = jnp.where(adu > 0, slack / jnp.where(adu > 0, adu, 1.0),
                           jnp.where(slack <= 0, -jnp.inf, jnp.inf))
        vstar = jnp.maximum(jnp.maximum(jnp.minimum(v0, v1), -jnp.maximum(v0, v1)), normal)
        return jnp.minimum(vmin, jnp.where(m & u_overlap, vstar, jnp.inf))

    vmin = _fold(segment_step, jnp.full(px.shape, jnp.inf, px.dtype), segments, axis, *_VARIANT_UNROLL[axis])
    return tuple(tomato_hit[k] | (outer[k] + m_stem >= vmin) for k in range(n_open))


def _penetration(tomatoes, segments, axis, px, py, tax, tay, inner, outer, half_w, m_stem) -> jax.Array:
    """How deep one gripper variant is obstructed at points ``(B, X)`` (or transposed, as in
    :func:`_blocked_openings`), px (<= 0: not at all by
    tomatoes): the deepest of the tomato discs into the finger boxes (``r - sdf``) and of the stem
    segments' ends and midpoints into the swept region grown by the stem margin."""
    dt = px.dtype
    neg = jnp.full(px.shape, -jnp.inf, dt)

    def sdf(u, v, lo, hi):
        """Signed distance of local points (u, |v|) to the box [-w/2, w/2] x [lo, hi]."""
        ax = jnp.abs(u) - half_w
        ay = jnp.maximum(lo - v, v - hi)
        out = jnp.sqrt(jnp.maximum(ax, 0.0) ** 2 + jnp.maximum(ay, 0.0) ** 2)
        return out + jnp.minimum(jnp.maximum(ax, ay), 0.0)

    def tomato_step(pen, x):
        cx, cy, r, m = x
        u, v = _to_frame(cx, cy, px, py, tax, tay)
        return jnp.maximum(pen, jnp.where(m, r - sdf(u, jnp.abs(v), inner, outer), -jnp.inf))

    tomato_pen = _fold(tomato_step, neg, tomatoes, axis, *_VARIANT_UNROLL[axis])
    zero = jnp.zeros((), dt)

    def segment_step(pen, x):
        x0, y0, x1, y1, m = x
        u0, v0 = _to_frame(x0, y0, px, py, tax, tay)
        u1, v1 = _to_frame(x1, y1, px, py, tax, tay)
        depth = m_stem - jnp.minimum(
            jnp.minimum(sdf(u0, jnp.abs(v0), zero, outer), sdf(u1, jnp.abs(v1), zero, outer)),
            sdf(0.5 * (u0 + u1), jnp.abs(0.5 * (v0 + v1)), zero, outer))
        return jnp.maximum(pen, jnp.where(m, depth, -jnp.inf))

    seg_pen = _fold(segment_step, neg, segments, axis, *_VARIANT_UNROLL[axis])
    return jnp.maximum(tomato_pen, seg_pen)


#: Gripper variants are scored side by side (one pass over the obstacles for several of them)
#: up to this many elements per stacked plane (float32: 1 MiB); larger planes one at a time.
STACK_ELEMENTS = 2 ** 18


def _stacked(n: int, plane: int) -> int:
    """How many of ``n`` variants to score side by side on planes of ``plane`` elements each."""
    return max(1, min(n, STACK_ELEMENTS // max(plane, 1)))


def clearance(batch: TrussBatch, gripper: GripperParams, p: jax.Array, tx: jax.Array, ty: jax.Array,
              with_penetration: bool = True) -> dict[str, jax.Array]:
    """Condition (c) for every gripper variant at grasp points ``p (B, X, 2)`` px with unit stem
    tangents ``tx, ty (B, X)`` (any X: all candidates, or a few chosen ones).

    The clear/blocked decision is exact and cheap (:func:`_blocked_openings`, one pass over the
    obstacles per approach angle for all openings); the graded penetration that ranks blocked
    points for the fallback costs a pass per variant and is skipped with ``with_penetration``
    False (static; then a blocked point reports variant 0 and penetration ``inf``).

    Returns a dict of ``(B, X)`` arrays: ``clear`` (some variant is), ``variant`` (the first clear
    one in preference order, else the least obstructed), its ``penetration`` (mm, 0 when clear),
    ``opening`` (mm), ``offset`` (rad) and closing ``angle`` (rad, in ``(-pi/2, pi/2]``), and the
    stem-aligned closing direction ``stem_angle``.
    """
    dt = batch.centers.dtype
    g = gripper
    nx, ny = -ty, tx                                                  # closing direction
    ppm_col = batch.px_per_mm[:, None]                               # (B, 1)
    reach = (effective_tomato_radius(batch.radii, g.finger_depth_mm * ppm_col, jnp)
             + g.tomato_margin_mm * ppm_col)                                 # (B, N)
    # A few chosen points (X <= SMALL_X): the obstacle passes run on transposed (X, B) planes,
    # the trusses on the minor axis where the CPU vectorises; many points: on (B, X).
    axis = 0 if p.shape[1] <= SMALL_X else 1
    tomatoes, segments = _tomato_lanes(batch, reach, axis), _segment_lanes(batch, axis)
    ppm = batch.px_per_mm[None, :] if axis == 0 else ppm_col       # (1, B) or (B, 1)
    half_w = 0.5 * g.finger_width_mm * ppm
    m_stem = g.stem_margin_mm * ppm
    openings, offsets = variant_table(g, dt)
    n_open, n_off = len(OPENING_FRACTIONS), len(OFFSET_STEPS)
    inner = [0.5 * openings[k] * ppm for k in range(n_open)]
    outer = [i + g.finger_thickness_mm * ppm for i in inner]
    px, py = p[..., 0], p[..., 1]
    if axis == 0:
        px, py, tx, ty = px.T, py.T, tx.T, ty.T                       # (X, B)

    # The finger pair is a box and its mirror in the stem frame rotated by the offset.
    def rotated(off):
        co, so = jnp.cos(off), jnp.sin(off)
        return tx * co - ty * so, tx * so + ty * co

    def blocked_at(offs):
        """``(NO, B, NA' X)`` (or ``(NO, NA' X, B)``): the openings blocked for the angles
        ``offs``, their points side by side along the point axis (one pass over the obstacles)."""
        cat = 0 if axis == 0 else 1
        rot = [rotated(o) for o in offs]
        side = lambda a: jnp.concatenate([a] * len(offs), axis=cat)            # noqa: E731
        return jnp.stack(_blocked_openings(
            tomatoes, segments, axis, side(px), side(py), jnp.concatenate([r[0] for r in rot], axis=cat),
            jnp.concatenate([r[1] for r in rot], axis=cat), inner, outer, half_w, m_stem))

    # Small planes: every approach angle in one pass (NA times fewer, longer loop steps); large
    # ones (the full scorer on a large batch): one angle at a time, in a lax.map.
    if _stacked(n_off, px.size) == n_off:
        blocked = blocked_at([offsets[a] for a in range(n_off)])     # (NO, NA * X, B) / (NO, B, NA * X)
        if axis == 1:
            blocked = jnp.moveaxis(blocked.reshape((n_open, px.shape[0], n_off, px.shape[1])), 2, 1)
    else:
        blocked = jnp.swapaxes(jax.lax.map(lambda off: blocked_at([off]), offsets), 0, 1)  # (NO, NA, ...)
    variant_clear = ~blocked.reshape((n_open * n_off,) + px.shape)    # (V, B, X) / (V, X, B), opening-major
    any_clear = jnp.any(variant_clear, axis=0)
    first_clear = jnp.argmax(variant_clear, axis=0)
    if with_penetration:
        var_open = jnp.repeat(openings, n_off)                         # (V,) mm, opening-major
        var_off = jnp.tile(offsets, n_open)

        def variant_pen(ov):
            opening, off = ov
            tax, tay = rotated(off)
            i = 0.5 * opening * ppm
            return _penetration(tomatoes, segments, axis, px, py, tax, tay, i, i + g.finger_thickness_mm * ppm, half_w,
                                m_stem)

        # several variants side by side (one pass over the obstacles) where the planes are small
        variant_pen = jnp.maximum(jax.lax.map(variant_pen, (var_open, var_off),
                                              batch_size=_stacked(n_open * n_off, px.size)), 0.0) / ppm
        best = jnp.where(any_clear, first_clear, jnp.argmin(variant_pen, axis=0)).astype(jnp.int32)
        penetration = jnp.where(any_clear, 0.0,
                                jnp.take_along_axis(variant_pen, best[None], axis=0)[0])
    else:
        best = jnp.where(any_clear, first_clear, 0).astype(jnp.int32)
        penetration = jnp.where(any_clear, 0.0, jnp.inf).astype(dt)
    if axis == 0:
        any_clear, best, penetration = any_clear.T, best.T, penetration.T     # back to (B, X)
    k_open, a_off = best // n_off, best % n_off
    offset = offsets[a_off]
    stem_angle = jnp.arctan2(ny, nx)
    return {"clear": any_clear, "variant": best, "penetration": penetration,
            "opening": openings[k_open], "offset": offset,
            "angle": wrap_half_pi(stem_angle + offset), "stem_angle": wrap_half_pi(stem_angle)}


def evaluate_positions(batch: TrussBatch, gripper: GripperParams, s: jax.Array) -> dict[str, jax.Array]:
    """Grasp geometry and conditions (a), (b), (c) at arc lengths ``s (B, C)`` px.

    Returns a dict of ``(B, C)`` arrays: ``xy (B, C, 2)`` px, ``tangent (B, C, 2)``, ``angle``
    (closing direction, rad), ``caged``, ``spaced``, ``clear`` (bool), ``distance`` to the centre
    of mass (px), the chosen variant's ``penetration``, ``opening``, ``offset`` and index
    ``variant``, plus ``com (B, 2)`` and ``has_tomatoes (B,)``.
    """
    e = stem_geometry(batch, gripper, s)
    c = clearance(batch, gripper, e["xy"], e["tx"], e["ty"])
    return {**e, **c, "tangent": jnp.stack([e["tx"], e["ty"]], -1)}


def penetration_cap(gripper: GripperParams) -> jax.Array:
    """``max_penetration_mm`` of the gripper as an array (0: only clear grasps)."""
    return jnp.asarray(gripper.max_penetration_mm)


def least_obstructed(usable: jax.Array, clear: jax.Array, penetration: jax.Array, cap: jax.Array
                     ) -> tuple[jax.Array, jax.Array]:
    """The fallback's candidates, each ``(B, X)`` bool: ``obstructed`` (usable, not clear,
    penetration within the cap; none when the cap is 0) and ``tie`` (those of them with the
    least penetration of their truss)."""
    obstructed = usable & ~clear & (penetration <= cap) & (cap > 0)
    key = jnp.where(obstructed, penetration, jnp.inf)
    return obstructed, obstructed & (key <= jnp.min(key, axis=1, keepdims=True))


def reason_code(batch: TrussBatch, has_tomatoes: jax.Array, has_pair: jax.Array, any_spot: jax.Array,
                found: jax.Array) -> jax.Array:
    """``(B,)`` int32 index into :data:`REASONS` (0 when found); ``any_spot``: some candidate
    satisfies (a) and (b)."""
    return jnp.select([~has_tomatoes, ~batch.peduncle_valid, ~has_pair, ~any_spot, ~found],
                      [1, 2, 3, 4, 5], 0).astype(jnp.int32)


def score_candidates(batch: TrussBatch, gripper: GripperParams) -> GraspBatch:
    """Score the candidates of every truss and pick the winners (pure; jit it or use
    :data:`plan_batch_jit`).

    Args:
        batch: B trusses, px.
        gripper: the gripper (mm; a pytree: new values do not recompile).
    """
    s, valid, has_pair, needed = candidate_positions(batch, gripper)
    e = evaluate_positions(batch, gripper, s)
    cap = penetration_cap(gripper)
    caged, spaced, clear, dist = (e["caged"] & valid, e["spaced"] & valid, e["clear"] & valid,
                                  e["distance"])
    usable = caged & spaced & e["has_tomatoes"][:, None]
    feasible = usable & clear
    pen = e["penetration"]
    # Lexicographic: clear candidates first (closest to the CoM), else the least-obstructed one
    # within the cap (closest to the CoM among equal penetrations).
    obstructed, tie = least_obstructed(usable, clear, pen, cap)
    found_clear = jnp.any(feasible, axis=1)
    idx_clear = jnp.argmin(jnp.where(feasible, dist, jnp.inf), axis=1)
    idx_obst = jnp.argmin(jnp.where(tie, dist, jnp.inf), axis=1)
    idx = jnp.where(found_clear, idx_clear, idx_obst).astype(jnp.int32)
    found = found_clear | jnp.any(obstructed, axis=1)
    pick = lambda a: jnp.take_along_axis(a, idx[:, None], axis=1)[:, 0]  # noqa: E731
    p = e["xy"]
    xy = jnp.where(found[:, None], jnp.take_along_axis(p, idx[:, None, None], axis=1)[:, 0], 0.0)
    reason = reason_code(batch, e["has_tomatoes"], has_pair, jnp.any(caged & spaced, axis=1), found)
    return GraspBatch(
        found=found, reason=reason, xy=xy, angle=jnp.where(found, pick(e["angle"]), 0.0),
        s=jnp.where(found, pick(s), 0.0), index=idx, com=e["com"],
        distance=jnp.where(found, pick(dist), jnp.inf),
        cand_xy=p, cand_s=s, cand_angle=e["angle"], caged=caged, spaced=spaced, clear=clear,
        feasible=feasible, cand_distance=dist, cand_valid=valid, needed=needed,
        winner_clear=found_clear, penetration=jnp.where(found, pick(pen), 0.0),
        opening=jnp.where(found, pick(e["opening"]), 0.0),
        offset=jnp.where(found, pick(e["offset"]), 0.0),
        cand_penetration=pen, cand_opening=e["opening"], cand_offset=e["offset"])


#: Compiled :func:`score_candidates`; recompiles only when a padded size (B, N, K, J, S, C) changes.
plan_batch_jit = jax.jit(score_candidates)
