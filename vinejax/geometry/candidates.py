"""Hard grasp-candidate scoring along the peduncle (JAX, batched, fixed shapes).

Candidates are points ``candidate_spacing_mm`` (1 mm) apart in arc length over the caged part of
the peduncle, from the first to the last junction (outside it condition (a) cannot hold); the
C - (span / spacing + 1) padding candidates past the last junction are marked invalid (all
conditions False). Each is scored by:

(a) rigid-part caging: a junction strictly before and one strictly after it along the stem;
(b) space: at least L (``space_mm``) from every junction along the stem;
(c) clearance: the two finger footprints, rectangles ``finger_width`` along the stem by
    ``finger_thickness`` across it with inner faces ``opening`` apart, centred on the stem, overlap
    no tomato's effective disc (:func:`~vinejax.geometry.gripper.effective_tomato_radius`, grown
    by ``tomato_margin``) and no other stem segment (footprints grown by ``stem_margin``).

Among feasible candidates the one closest to the centre of mass wins (balance condition). The
gripper is aligned with the stem: the local direction is the chord of the peduncle over the
finger width, and the closing direction is perpendicular to it.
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


def gripper_vector(g: GripperParams) -> np.ndarray:
    """The gripper as a ``(7,)`` float32 vector (mm) so that changing it does not recompile."""
    return np.array([g.finger_width_mm, g.finger_thickness_mm, g.opening_mm, g.space_mm,
                     g.stem_margin_mm, g.tomato_margin_mm, g.finger_depth_mm], np.float32)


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
        cand_valid: ``(B, C)`` bool, a real candidate (not padding past the last junction).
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


def _segments_hit_box(u0, v0, u1, v1, ulo, uhi, vlo, vhi):
    """Segments (u0, v0)-(u1, v1) intersecting the axis-aligned box [ulo, uhi] x [vlo, vhi]
    (separating-axis test: bounding boxes overlap and the box straddles the segment's line)."""
    bbox = ((jnp.maximum(u0, u1) >= ulo) & (jnp.minimum(u0, u1) <= uhi)
            & (jnp.maximum(v0, v1) >= vlo) & (jnp.minimum(v0, v1) <= vhi))
    du, dv = u1 - u0, v1 - v0
    a_lo, a_hi = (ulo - u0) * dv, (uhi - u0) * dv
    b_lo, b_hi = (vlo - v0) * du, (vhi - v0) * du
    f_max = jnp.maximum(a_lo, a_hi) - jnp.minimum(b_lo, b_hi)
    f_min = jnp.minimum(a_lo, a_hi) - jnp.maximum(b_lo, b_hi)
    return bbox & (f_min <= 0) & (f_max >= 0)


def candidate_positions(batch: TrussBatch) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Candidate arc lengths ``s (B, C)`` px, ``candidate_spacing_mm`` apart from half a spacing
    past the first junction; ``valid (B, C)``: up to the last junction; ``has_pair (B,)``: a peduncle with at
    least two junctions exists."""
    jm, js = batch.junction_mask, batch.junction_s
    has_pair = (jnp.sum(jm, axis=1) >= 2) & batch.peduncle_valid
    s_lo = jnp.where(has_pair, jnp.min(jnp.where(jm, js, jnp.inf), axis=1), 0.0)
    s_hi = jnp.where(has_pair, jnp.max(jnp.where(jm, js, -jnp.inf), axis=1), 0.0)
    step = batch.candidate_spacing_mm * batch.px_per_mm
    # Half a step in: no candidate sits exactly L (a whole number of mm) from the first junction.
    s = s_lo[:, None] + step[:, None] * (jnp.arange(batch.n_candidates, dtype=batch.centers.dtype)[None] + 0.5)
    valid = (s <= s_hi[:, None]) & has_pair[:, None]
    return jnp.where(valid, s, s_lo[:, None]), valid, has_pair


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

    # (a) caging and (b) space, along the stem.
    before = jnp.any(jm[:, None, :] & (js[:, None, :] < s[..., None]), axis=-1)
    after = jnp.any(jm[:, None, :] & (js[:, None, :] > s[..., None]), axis=-1)
    caged = before & after & has_pair[:, None]
    gap = jnp.min(jnp.where(jm[:, None, :], jnp.abs(s[..., None] - js[:, None, :]), jnp.inf), axis=-1)
    spaced = (gap >= space) & has_pair[:, None]

    # (c) clearance: tomato discs against both footprints (symmetric in |v|).
    hw, a_, b_ = half_w[..., None], inner[..., None], outer[..., None]
    rx = batch.centers[:, None, :, 0] - p[..., 0:1]                   # (B, C, N)
    ry = batch.centers[:, None, :, 1] - p[..., 1:2]
    u = rx * tx[..., None] + ry * ty[..., None]
    v = jnp.abs(rx * nx[..., None] + ry * ny[..., None])
    dx = jnp.maximum(jnp.abs(u) - hw, 0.0)
    dy = jnp.maximum(jnp.maximum(a_ - v, v - b_), 0.0)
    rr = (effective_tomato_radius(batch.radii, g[6] * ppm, jnp) + m_tom)[:, None, :]
    tomato_hit = jnp.any((dx * dx + dy * dy < rr * rr) & batch.tomato_mask[:, None, :], axis=-1)

    # (c) clearance: stem segments against each footprint (the second one by mirroring v).
    seg = batch.segments
    def local(e):                                                      # (B, S, 2) -> (B, C, S) x2
        ex = e[:, None, :, 0] - p[..., 0:1]
        ey = e[:, None, :, 1] - p[..., 1:2]
        return ex * tx[..., None] + ey * ty[..., None], ex * nx[..., None] + ey * ny[..., None]
    u0, v0 = local(seg[:, :, 0])
    u1, v1 = local(seg[:, :, 1])
    ms = m_stem[..., None]
    box = (-hw - ms, hw + ms, a_ - ms, b_ + ms)
    seg_hit = (_segments_hit_box(u0, v0, u1, v1, *box) | _segments_hit_box(u0, -v0, u1, -v1, *box))
    seg_hit = jnp.any(seg_hit & batch.segment_mask[:, None, :], axis=-1)

    com, has_tomatoes = center_of_mass(batch.centers, batch.radii, batch.tomato_mask)
    dist = jnp.sqrt(jnp.sum((p - com[:, None, :]) ** 2, axis=-1))    # (B, C)
    return {"xy": p, "tangent": jnp.stack([tx, ty], -1), "angle": wrap_half_pi(jnp.arctan2(ny, nx)),
            "caged": caged, "spaced": spaced, "clear": ~tomato_hit & ~seg_hit, "distance": dist,
            "com": com, "has_tomatoes": has_tomatoes}


def score_candidates(batch: TrussBatch, gripper: jax.Array) -> GraspBatch:
    """Score the candidates of every truss and pick the winners (pure; jit it or use
    :data:`plan_batch_jit`).

    Args:
        batch: B trusses, px.
        gripper: ``(7,)`` mm, from :func:`gripper_vector`.
    """
    s, valid, has_pair = candidate_positions(batch)
    e = evaluate_positions(batch, gripper, s)
    caged, spaced, clear, dist = (e["caged"] & valid, e["spaced"] & valid, e["clear"] & valid,
                                  e["distance"])
    feasible = caged & spaced & clear & e["has_tomatoes"][:, None]
    idx = jnp.argmin(jnp.where(feasible, dist, jnp.inf), axis=1).astype(jnp.int32)
    found = jnp.any(feasible, axis=1)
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
        feasible=feasible, cand_distance=dist, cand_valid=valid)


#: Compiled :func:`score_candidates`; recompiles only when a padded size (B, N, K, J, S, C) changes.
plan_batch_jit = jax.jit(score_candidates)
