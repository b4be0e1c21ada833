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
segments, mm).

Choice (lexicographic): among clear feasible candidates the one closest to the centre of mass
(balance condition); when none is clear, the least-obstructed candidate satisfying (a) and (b)
(penetration <= ``max_penetration_mm``), closest to the centre of mass among equals, flagged
``winner_clear = False``. The stem direction is the chord of the peduncle over the finger width.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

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
#: Obstacle loops inside the per-variant body are unrolled this far (bounded compile time).
_VARIANT_UNROLL = 4
#: Number of gripper variants (opening, offset) scored at every candidate position.
N_VARIANTS = len(OPENING_FRACTIONS) * len(OFFSET_STEPS)


def gripper_vector(g: GripperParams) -> np.ndarray:
    """The gripper as an ``(11,)`` float32 vector (mm, deg) so that changing it does not
    recompile: finger width, thickness, opening, space L, stem margin, tomato margin, finger
    depth, stem width, position error, angle step (deg), max penetration."""
    return np.array([g.finger_width_mm, g.finger_thickness_mm, g.opening_mm, g.space_mm,
                     g.stem_margin_mm, g.tomato_margin_mm, g.finger_depth_mm, g.stem_width_mm,
                     g.position_error_mm, g.angle_step_deg, g.max_penetration_mm], np.float32)


def variant_table(gripper: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Openings ``(NO,)`` mm (widest first) and approach-angle offsets ``(NA,)`` rad (0 first)
    of the gripper variants; variant ``v = k * NA + a`` is opening k with offset a."""
    g = jnp.asarray(gripper)
    if g.shape[0] < 11:   # a 7-vector of an older caller: the single stem-aligned variant
        g = jnp.concatenate([g, jnp.stack([g[2], 0.0 * g[2], 0.0 * g[2], 0.0 * g[2]])])
    o_min = jnp.minimum(g[2], g[7] + 2.0 * g[8])
    openings = g[2] - jnp.asarray(OPENING_FRACTIONS, g.dtype) * (g[2] - o_min)
    offsets = jnp.deg2rad(g[9]) * jnp.asarray(OFFSET_STEPS, g.dtype)
    return openings, offsets


@dataclass(frozen=True)
class GraspBatch:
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

    found: jax.Array
    reason: jax.Array
    xy: jax.Array
    angle: jax.Array
    s: jax.Array
    index: jax.Array
    com: jax.Array
    distance: jax.Array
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
    k = poly.shape[1]
    t = jnp.clip(s / jnp.where(step > 0, step, 1.0)[:, None], 0.0, k - 1.0)
    i = jnp.clip(jnp.floor(t), 0, k - 2).astype(jnp.int32)
    frac = (t - i)[..., None]
    p0 = jnp.take_along_axis(poly, i[..., None], axis=1)
    p1 = jnp.take_along_axis(poly, i[..., None] + 1, axis=1)
    return p0 + frac * (p1 - p0)


def _segments_hit_footprints(u0, v0, u1, v1, h, vlo, vhi):
    """Do segments (u0, v0)-(u1, v1) meet the box [-h, h] x [vlo, vhi] or its mirror
    [-h, h] x [-vhi, -vlo]? Separating-axis test (bounding boxes overlap and the box straddles the
    segment's line), with the line-side terms shared between the two mirrored boxes."""
    du, dv = u1 - u0, v1 - v0
    u_overlap = (jnp.maximum(u0, u1) >= -h) & (jnp.minimum(u0, u1) <= h)
    v_max, v_min = jnp.maximum(v0, v1), jnp.minimum(v0, v1)
    # f(cu, cv) = cu dv - cv du - w is the signed side of corner (cu, cv) of the segment's line.
    w = u0 * dv - v0 * du
    big = h * jnp.abs(dv)
    p_, q_ = jnp.minimum(vlo * du, vhi * du), jnp.maximum(vlo * du, vhi * du)
    hit1 = ((v_max >= vlo) & (v_min <= vhi) & (-big - q_ - w <= 0) & (big - p_ - w >= 0))
    hit2 = ((v_max >= -vhi) & (v_min <= -vlo) & (-big + p_ - w <= 0) & (big + q_ - w >= 0))
    return u_overlap & (hit1 | hit2)


def _fold(step, init, xs, unroll_max: int = 64, unroll: int = 16):
    """``acc = step(acc, (x[:, k:k+1] for x in xs))`` for k over the second axis of the ``(B, M)``
    arrays ``xs``: unrolled in Python when M <= ``unroll_max`` (fastest), else a ``lax.scan``
    unrolled ``unroll`` steps at a time (bounded compile time for large padded counts)."""
    m = xs[0].shape[1]
    if m <= unroll_max:
        acc = init
        for k in range(m):
            acc = step(acc, tuple(x[:, k:k + 1] for x in xs))
        return acc
    major = tuple(jnp.moveaxis(x, 1, 0)[..., None] for x in xs)     # (M, B, 1)
    acc, _ = jax.lax.scan(lambda a, x: (step(a, x), None), init, major, unroll=unroll)
    return acc


def candidate_positions(batch: TrussBatch, gripper: jax.Array
                        ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Candidate arc lengths along the peduncle, ``candidate_spacing_mm`` apart, in the *space
    windows* ``[s_j + L, s_{j+1} - L]`` between consecutive junctions, centred in each window so
    that no point of a window is more than half a spacing from a candidate. Outside the windows
    (a) or (b) fails by definition, so they are not sampled.

    Args:
        batch: B trusses; ``junction_s`` sorted with ``junction_mask`` a prefix (as packed).
        gripper: ``(7,)`` mm.

    Returns:
        ``s (B, C)`` px, ``valid (B, C)`` (a real candidate; padding sits at the first junction),
        ``has_pair (B,)`` (a peduncle with at least two junctions), ``needed (B,)`` int32 (how many
        candidates the windows hold; more than C means the last ones were not sampled).
    """
    dt = batch.centers.dtype
    g = jnp.asarray(gripper, dt)
    jm, js = batch.junction_mask, batch.junction_s
    has_pair = (jnp.sum(jm, axis=1) >= 2) & batch.peduncle_valid
    step = (batch.candidate_spacing_mm * batch.px_per_mm)[:, None]
    space = (g[3] * batch.px_per_mm)[:, None]
    lo = js[:, :-1] + space                                            # (B, J-1) window starts
    hi = js[:, 1:] - space
    ok = jm[:, :-1] & jm[:, 1:] & has_pair[:, None]
    length = hi - lo
    # n = floor(len / step) + 1 candidates, centred in the window: both ends <= step / 2 away.
    count = jnp.where(ok & (length >= 0), jnp.floor(length / step) + 1.0, 0.0)
    first = lo + 0.5 * (length - (count - 1.0) * step)
    end = jnp.cumsum(count, axis=1)
    start = end - count
    c = jnp.arange(batch.n_candidates, dtype=dt)[None, :]
    s = jnp.broadcast_to(js[:, :1], (js.shape[0], batch.n_candidates))
    for j in range(lo.shape[1]):          # unrolled over windows: selects, no gathers
        inside = (c >= start[:, j:j + 1]) & (c < end[:, j:j + 1])
        s = jnp.where(inside, first[:, j:j + 1] + (c - start[:, j:j + 1]) * step, s)
    needed = end[:, -1] if lo.shape[1] else jnp.zeros(js.shape[0], dt)
    valid = c < needed[:, None]
    return s, valid, has_pair, needed.astype(jnp.int32)


def evaluate_positions(batch: TrussBatch, gripper: jax.Array, s: jax.Array) -> dict[str, jax.Array]:
    """Grasp geometry and conditions (a), (b), (c) at arc lengths ``s (B, C)`` px.

    Returns a dict of ``(B, C)`` arrays: ``xy (B, C, 2)`` px, ``tangent (B, C, 2)``, ``angle``
    (closing direction, rad), ``caged``, ``spaced``, ``clear`` (bool), ``distance`` to the centre
    of mass (px), plus ``com (B, 2)`` and ``has_tomatoes (B,)``.
    """
    dt = batch.centers.dtype
    g = jnp.asarray(gripper, dt)
    ppm = batch.px_per_mm[:, None]                                   # (B, 1)
    half_w = 0.5 * g[0] * ppm
    inner = 0.5 * g[2] * ppm
    outer = inner + g[1] * ppm
    space = g[3] * ppm
    m_stem, m_tom = g[4] * ppm, g[5] * ppm
    jm, js = batch.junction_mask, batch.junction_s                   # (B, J)
    has_pair = (jnp.sum(jm, axis=1) >= 2) & batch.peduncle_valid

    step = batch.peduncle_step
    length = step * (batch.peduncle.shape[1] - 1)
    p = interp_polyline(batch.peduncle, step, s)                      # (B, C, 2)
    ahead = interp_polyline(batch.peduncle, step, jnp.minimum(s + half_w, length[:, None]))
    behind = interp_polyline(batch.peduncle, step, jnp.maximum(s - half_w, 0.0))
    chord = ahead - behind
    norm = jnp.sqrt(jnp.sum(chord ** 2, axis=-1))
    ok = norm > 0
    tx = jnp.where(ok, chord[..., 0] / jnp.where(ok, norm, 1.0), 1.0)   # stem tangent
    ty = jnp.where(ok, chord[..., 1] / jnp.where(ok, norm, 1.0), 0.0)
    nx, ny = -ty, tx                                                  # closing direction

    # Loops over junctions, tomatoes and stem segments: each step is an elementwise update of
    # (B, C) planes, so XLA fuses the unrolled steps into one vectorised pass over the candidates
    # instead of materialising (B, C, N) arrays and reducing a short minor axis.
    # (a) caging and (b) space, along the stem.
    def junction_step(acc, x):
        before, after, gap = acc
        sj, mj = x
        return (before | (mj & (sj < s)), after | (mj & (sj > s)),
                jnp.where(mj, jnp.minimum(gap, jnp.abs(s - sj)), gap))

    init = (jnp.zeros(s.shape, bool), jnp.zeros(s.shape, bool), jnp.full(s.shape, jnp.inf, dt))
    before, after, gap = _fold(junction_step, init, (js, jm))
    caged = before & after & has_pair[:, None]
    spaced = (gap >= space) & has_pair[:, None]

    # (c) clearance, per gripper variant (opening k, approach-angle offset a): the finger pair is
    # a box and its mirror in the stem frame rotated by the offset. The variants run one after
    # the other (lax.map) over (B, C) planes: one small compiled body, fused loops inside.
    openings, offsets = variant_table(g)
    n_off = len(OFFSET_STEPS)
    var_open = jnp.repeat(openings, n_off)                           # (V,) mm, opening-major
    var_off = jnp.tile(offsets, len(OPENING_FRACTIONS))              # (V,) rad
    px, py = p[..., 0], p[..., 1]
    reach = effective_tomato_radius(batch.radii, g[6] * ppm, jnp) + m_tom          # (B, N)
    seg = batch.segments
    neg = jnp.full(s.shape, -jnp.inf, dt)

    def sdf(u, v, lo, hi):
        """Signed distance of local points (u, |v|) to the box [-w/2, w/2] x [lo, hi]."""
        ax = jnp.abs(u) - half_w
        ay = jnp.maximum(lo - v, v - hi)
        out = jnp.sqrt(jnp.maximum(ax, 0.0) ** 2 + jnp.maximum(ay, 0.0) ** 2)
        return out + jnp.minimum(jnp.maximum(ax, ay), 0.0)

    def variant(ov):
        opening, off = ov
        inner = 0.5 * opening * ppm
        outer = inner + g[1] * ppm
        co, so = jnp.cos(off), jnp.sin(off)
        tax, tay = tx * co - ty * so, tx * so + ty * co               # rotated stem frame
        nax, nay = -tay, tax

        def tomato_step(pen, x):
            cx, cy, r, m = x                                           # (B, 1) each
            rx, ry = cx - px, cy - py
            u = rx * tax + ry * tay
            v = jnp.abs(rx * nax + ry * nay)
            return jnp.maximum(pen, jnp.where(m, r - sdf(u, v, inner, outer), -jnp.inf))

        tomato_pen = _fold(tomato_step, neg,
                           (batch.centers[..., 0], batch.centers[..., 1], reach, batch.tomato_mask),
                           unroll_max=_VARIANT_UNROLL, unroll=_VARIANT_UNROLL)

        # Stem segments: exact hit test (separating axes) against the region the fingers sweep
        # when they close, [-w/2, w/2] x [-outer, outer] (a pedicel between the fingers would be
        # pinched with the peduncle), grown by the stem margin; graded penetration from the
        # segment's ends and midpoint.
        def segment_step(acc, x):
            hit, pen = acc
            x0, y0, x1, y1, m = x
            ex0, ey0, ex1, ey1 = x0 - px, y0 - py, x1 - px, y1 - py
            u0, v0 = ex0 * tax + ey0 * tay, ex0 * nax + ey0 * nay
            u1, v1 = ex1 * tax + ey1 * tay, ex1 * nax + ey1 * nay
            crosses = _segments_hit_footprints(u0, v0, u1, v1, half_w + m_stem, -outer - m_stem,
                                               outer + m_stem)
            zero = jnp.zeros((), dt)
            depth = m_stem - jnp.minimum(
                jnp.minimum(sdf(u0, jnp.abs(v0), zero, outer), sdf(u1, jnp.abs(v1), zero, outer)),
                sdf(0.5 * (u0 + u1), jnp.abs(0.5 * (v0 + v1)), zero, outer))
            return hit | (crosses & m), jnp.maximum(pen, jnp.where(m, depth, -jnp.inf))

        seg_hit, seg_pen = _fold(segment_step, (jnp.zeros(s.shape, bool), neg),
                                 (seg[:, :, 0, 0], seg[:, :, 0, 1], seg[:, :, 1, 0], seg[:, :, 1, 1],
                                  batch.segment_mask), unroll_max=_VARIANT_UNROLL, unroll=_VARIANT_UNROLL)
        ok = (tomato_pen <= 0) & ~seg_hit
        pen = jnp.where(ok, 0.0, jnp.maximum(jnp.maximum(tomato_pen, seg_pen), 0.0)) / ppm   # mm
        return ok, pen

    variant_clear, variant_pen = jax.lax.map(variant, (var_open, var_off))          # (V, B, C)
    vshape = (len(OPENING_FRACTIONS), n_off)
    # Per position: the first clear variant in preference order, else the least obstructed one.
    any_clear = jnp.any(variant_clear, axis=0)
    best = jnp.where(any_clear, jnp.argmax(variant_clear, axis=0),
                     jnp.argmin(variant_pen, axis=0)).astype(jnp.int32)           # (B, C)
    penetration = jnp.take_along_axis(variant_pen, best[None], axis=0)[0]
    k_open, a_off = best // vshape[1], best % vshape[1]
    offset = offsets[a_off]
    angle = wrap_half_pi(jnp.arctan2(ny, nx) + offset)
    clear = any_clear

    com, has_tomatoes = center_of_mass(batch.centers, batch.radii, batch.tomato_mask)
    dist = jnp.sqrt(jnp.sum((p - com[:, None, :]) ** 2, axis=-1))    # (B, C)
    return {"xy": p, "tangent": jnp.stack([tx, ty], -1), "angle": angle,
            "stem_angle": wrap_half_pi(jnp.arctan2(ny, nx)),
            "caged": caged, "spaced": spaced, "clear": clear, "distance": dist,
            "penetration": penetration, "opening": openings[k_open], "offset": offset,
            "variant": best, "com": com, "has_tomatoes": has_tomatoes}


def score_candidates(batch: TrussBatch, gripper: jax.Array) -> GraspBatch:
    """Score the candidates of every truss and pick the winners (pure; jit it or use
    :data:`plan_batch_jit`).

    Args:
        batch: B trusses, px.
        gripper: ``(7,)`` mm, from :func:`gripper_vector`.
    """
    s, valid, has_pair, needed = candidate_positions(batch, gripper)
    e = evaluate_positions(batch, gripper, s)
    g = jnp.asarray(gripper, batch.centers.dtype)
    cap = g[10] if g.shape[0] > 10 else jnp.zeros((), g.dtype)
    caged, spaced, clear, dist = (e["caged"] & valid, e["spaced"] & valid, e["clear"] & valid,
                                  e["distance"])
    usable = caged & spaced & e["has_tomatoes"][:, None]
    feasible = usable & clear
    pen = e["penetration"]
    # Lexicographic: clear candidates first (closest to the CoM), else the least-obstructed one
    # within the cap (closest to the CoM among equal penetrations).
    obstructed = usable & ~clear & (pen <= cap) & (cap > 0)
    found_clear = jnp.any(feasible, axis=1)
    idx_clear = jnp.argmin(jnp.where(feasible, dist, jnp.inf), axis=1)
    key = jnp.where(obstructed, pen, jnp.inf)
    tie = obstructed & (key <= jnp.min(key, axis=1, keepdims=True))
    idx_obst = jnp.argmin(jnp.where(tie, dist, jnp.inf), axis=1)
    idx = jnp.where(found_clear, idx_clear, idx_obst).astype(jnp.int32)
    found = found_clear | jnp.any(obstructed, axis=1)
    pick = lambda a: jnp.take_along_axis(a, idx[:, None], axis=1)[:, 0]  # noqa: E731
    p = e["xy"]
    xy = jnp.where(found[:, None], jnp.take_along_axis(p, idx[:, None, None], axis=1)[:, 0], 0.0)
    reason = jnp.select(
        [~e["has_tomatoes"], ~batch.peduncle_valid, ~has_pair, ~jnp.any(caged & spaced, axis=1), ~found],
        [1, 2, 3, 4, 5], 0).astype(jnp.int32)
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
