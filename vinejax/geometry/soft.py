"""Differentiable soft grasp score, gradient refinement along the stem, and sensitivity.

The hard score (:mod:`vinejax.geometry.candidates`) picks, among candidates that satisfy caging
(a), space (b) and clearance (c), the one closest to the centre of mass. Its smooth counterpart:

    cost(s) = |p(s) - com| / px_per_mm  +  weight * Σ_i τ softplus(-margin_i(s) / τ)      [mm]

with margins in mm (positive = satisfied): distance beyond L to every junction (b), distance to
the first/last junction (a), clearance of every tomato's effective disc and of points sampled on
every stem segment from the finger footprints (c). ``soft_score`` is a soft-min of that cost over
the candidates. Everything here works on ONE truss: a :class:`TrussBatch` indexed by
``jax.tree.map(lambda a: a[i], batch)`` (use :func:`truss_at`); vmap it for many.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vinejax.geometry.batch import TrussBatch
from vinejax.geometry.candidates import wrap_half_pi
from vinejax.geometry.com import center_of_mass
from vinejax.geometry.gripper import GripperParams, effective_tomato_radius

#: Points sampled on each stem segment for its soft clearance.
_SEGMENT_SAMPLES = 5


def truss_at(batch: TrussBatch, i: int) -> TrussBatch:
    """Truss ``i`` of a batch as an unbatched pytree (same fields, leading axis removed)."""
    return jax.tree.map(lambda a: a[i], batch)


@dataclass(frozen=True)
class SoftParams:
    """Smoothing of the soft score.

    Attributes:
        temperature_mm: τ of the softplus barriers and of the soft-min, mm.
        weight: penalty per mm of constraint violation (relative to 1 mm of CoM distance).
        smooth_mm: ε of the smoothed absolute values and distances, mm.
    """

    temperature_mm: float = 0.5
    weight: float = 10.0
    smooth_mm: float = 0.05


def _point(poly: jax.Array, step: jax.Array, s: jax.Array) -> jax.Array:
    k = poly.shape[0]
    t = jnp.clip(s / jnp.where(step > 0, step, 1.0), 0.0, k - 1.0)
    i = jnp.clip(jnp.floor(jax.lax.stop_gradient(t)), 0, k - 2).astype(jnp.int32)
    frac = t - i
    return poly[i] + frac * (poly[i + 1] - poly[i])


def _box_distance(u: jax.Array, v: jax.Array, hw, a, b, eps) -> jax.Array:
    """Smoothed distance of local points (u, |v|) to the footprint box [-hw, hw] x [a, b]."""
    dx = jax.nn.relu(jnp.abs(u) - hw)
    dy = jax.nn.relu(jnp.maximum(a - v, v - b))
    return jnp.sqrt(dx * dx + dy * dy + eps * eps) - eps


def soft_margins(s: jax.Array, truss: TrussBatch, gripper: GripperParams, smooth_mm: float = 0.05
                 ) -> dict[str, jax.Array]:
    """Constraint margins (mm, > 0 satisfied; masked entries are +large) and the CoM distance
    (mm) of a grasp at arc length ``s`` (px, scalar) on one truss."""
    g = gripper
    ppm = truss.px_per_mm
    eps = smooth_mm * ppm
    big = 1e3
    half_w, inner = 0.5 * g.finger_width_mm * ppm, 0.5 * g.opening_mm * ppm
    outer = inner + g.finger_thickness_mm * ppm
    length = truss.peduncle_step * (truss.peduncle.shape[0] - 1)
    p = _point(truss.peduncle, truss.peduncle_step, s)
    chord = (_point(truss.peduncle, truss.peduncle_step, jnp.minimum(s + half_w, length))
             - _point(truss.peduncle, truss.peduncle_step, jnp.maximum(s - half_w, 0.0)))
    tangent = chord / jnp.sqrt(jnp.sum(chord ** 2) + 1e-12)
    normal = jnp.array([-tangent[1], tangent[0]])

    jm, js = truss.junction_mask, truss.junction_s
    gap = jnp.sqrt((s - js) ** 2 + eps * eps)
    space = jnp.where(jm, (gap - g.space_mm * ppm) / ppm, big)
    first = jnp.min(jnp.where(jm, js, jnp.inf))
    last = jnp.max(jnp.where(jm, js, -jnp.inf))
    cage = jnp.stack([(s - first) / ppm, (last - s) / ppm])

    rel = truss.centers - p
    u, v = rel @ tangent, jnp.abs(rel @ normal)
    reach = effective_tomato_radius(truss.radii, g.finger_depth_mm * ppm, jnp) + g.tomato_margin_mm * ppm
    tomato = jnp.where(truss.tomato_mask,
                       (_box_distance(u, v, half_w, inner, outer, eps) - reach) / ppm, big)

    w = jnp.linspace(0.0, 1.0, _SEGMENT_SAMPLES)
    pts = truss.segments[:, None, 0] * (1 - w[:, None]) + truss.segments[:, None, 1] * w[:, None]
    rel = pts - p                                                     # (S, M, 2)
    u, v = rel @ tangent, jnp.abs(rel @ normal)
    seg = (_box_distance(u, v, half_w, inner, outer, eps) - g.stem_margin_mm * ppm) / ppm
    seg = jnp.where(truss.segment_mask[:, None], seg, big).reshape(-1)

    com, _ = center_of_mass(truss.centers, truss.radii, truss.tomato_mask)
    d = jnp.sqrt(jnp.sum((p - com) ** 2) + eps * eps) / ppm
    return {"com_mm": d, "space": space, "cage": cage, "tomato": tomato, "segment": seg,
            "xy": p, "angle": wrap_half_pi(jnp.arctan2(normal[1], normal[0]))}


def soft_cost(s: jax.Array, truss: TrussBatch, gripper: GripperParams,
              params: SoftParams = SoftParams()) -> jax.Array:
    """Smooth cost (mm) of a grasp at arc length ``s`` px on one truss; differentiable in ``s``
    and in every array of ``truss`` (centres, radii, peduncle, junctions, segments)."""
    m = soft_margins(s, truss, gripper, params.smooth_mm)
    tau = params.temperature_mm
    pen = sum(jnp.sum(tau * jax.nn.softplus(-m[k] / tau)) for k in ("space", "cage", "tomato", "segment"))
    return m["com_mm"] + params.weight * pen


def soft_score(truss: TrussBatch, gripper: GripperParams, params: SoftParams = SoftParams()) -> jax.Array:
    """Soft-min (temperature τ, mm) of :func:`soft_cost` over the truss's candidates: a smooth
    stand-in for the hard winner's distance to the centre of mass, differentiable in the features."""
    jm, js = truss.junction_mask, truss.junction_s
    first = jnp.min(jnp.where(jm, js, jnp.inf))
    last = jnp.max(jnp.where(jm, js, -jnp.inf))
    s = first + (last - first) * jnp.linspace(0.0, 1.0, truss.n_candidates)
    costs = jax.vmap(lambda si: soft_cost(si, truss, gripper, params))(s)
    tau = params.temperature_mm
    return -tau * jax.nn.logsumexp(-costs / tau) + tau * jnp.log(costs.shape[0])


def refine_grasp(truss: TrussBatch, gripper: GripperParams, s0: jax.Array, *, steps: int = 100,
                 learning_rate_mm: float = 0.3, params: SoftParams = SoftParams()
                 ) -> tuple[jax.Array, jax.Array]:
    """Move a grasp along the stem by Adam steps on :func:`soft_cost`, kept between the first and
    last junction. Returns ``(s, cost_history (steps,))`` (px, mm). Jittable (``steps`` static)."""
    jm, js = truss.junction_mask, truss.junction_s
    first = jnp.min(jnp.where(jm, js, jnp.inf))
    last = jnp.max(jnp.where(jm, js, -jnp.inf))
    opt = optax.adam(learning_rate_mm * truss.px_per_mm)
    value_and_grad = jax.value_and_grad(lambda s: soft_cost(s, truss, gripper, params))

    def body(carry, _):
        s, state = carry
        c, gr = value_and_grad(s)
        upd, state = opt.update(gr, state, s)
        s = jnp.clip(optax.apply_updates(s, upd), first, last)
        return (s, state), c

    s0 = jnp.asarray(s0, truss.centers.dtype)
    (s, _), hist = jax.lax.scan(body, (s0, opt.init(s0)), None, length=steps)
    return s, hist


def sensitivity(truss: TrussBatch, gripper: GripperParams, s_star: jax.Array,
                params: SoftParams = SoftParams()) -> dict[str, jax.Array]:
    """How far the refined grasp moves per mm of error in each tomato centre and radius.

    Implicit-function theorem at the soft optimum ``s*``: ``ds*/dθ = -(∂²J/∂s∂θ) / (∂²J/∂s²)``,
    and ``d xy/dθ = p'(s*) ds*/dθ``. Pixels per pixel equal mm per mm.

    Returns:
        ``d_xy_d_centers (N, 2, 2)`` (grasp xy by centre xy), ``d_xy_d_radii (N, 2)``,
        ``d_s_d_centers (N, 2)``, ``d_s_d_radii (N,)`` (arc length, mm per mm), ``curvature``
        (∂²J/∂s², mm/px², > 0 at a proper minimum; where it is not, the derivatives are 0 and
        ``ok`` is False).
    """
    def grad_s(s, centers, radii):
        t = jax_replace(truss, centers=centers, radii=radii)
        return jax.grad(soft_cost)(s, t, gripper, params)

    h = jax.grad(grad_s, argnums=0)(s_star, truss.centers, truss.radii)
    d_c, d_r = jax.jacfwd(grad_s, argnums=(1, 2))(s_star, truss.centers, truss.radii)
    ok = h > 1e-9
    inv = jnp.where(ok, 1.0 / jnp.where(ok, h, 1.0), 0.0)
    ds_dc, ds_dr = -d_c * inv, -d_r * inv
    ds_dc = jnp.where(truss.tomato_mask[:, None], ds_dc, 0.0)
    ds_dr = jnp.where(truss.tomato_mask, ds_dr, 0.0)
    eps = 1e-3 * truss.peduncle_step
    tangent = (_point(truss.peduncle, truss.peduncle_step, s_star + eps)
               - _point(truss.peduncle, truss.peduncle_step, s_star - eps)) / (2 * eps)
    return {"d_xy_d_centers": tangent[None, :, None] * ds_dc[:, None, :],
            "d_xy_d_radii": tangent[None, :] * ds_dr[:, None],
            "d_s_d_centers": ds_dc, "d_s_d_radii": ds_dr, "curvature": h, "ok": ok}


def jax_replace(truss: TrussBatch, **changes: Any) -> TrussBatch:
    """A copy of a truss pytree with some arrays replaced (traceable)."""
    from dataclasses import replace
    return replace(truss, **changes)


def refine_and_report(batch: TrussBatch, i: int, s0: float, gripper: GripperParams | None = None,
                      *, steps: int = 100, params: SoftParams = SoftParams()) -> dict[str, Any]:
    """Refine truss ``i``'s grasp from ``s0`` (px) and report it (NumPy, mm): refined xy/angle,
    how far it moved, cost before/after, and the sensitivity norms per tomato."""
    g = gripper or GripperParams.default()
    t = truss_at(batch, i)
    s, hist = _refine_jit(t, g, jnp.asarray(s0, t.centers.dtype), steps, params)
    sens = _sens_jit(t, g, s, params)
    m, cost_end = _margins_cost_jit(s, t, g, params)
    ppm = float(t.px_per_mm)
    mask = np.asarray(t.tomato_mask)
    dxy_dc = np.asarray(sens["d_xy_d_centers"])[mask]
    dxy_dr = np.asarray(sens["d_xy_d_radii"])[mask]
    return {
        "s_mm": float(s) / ppm, "moved_mm": abs(float(s) - float(s0)) / ppm,
        "xy": np.asarray(m["xy"], np.float64), "angle": float(m["angle"]),
        "cost_start_mm": float(hist[0]), "cost_end_mm": float(cost_end),
        "com_distance_mm": float(m["com_mm"]),
        "d_xy_d_centers": dxy_dc, "d_xy_d_radii": dxy_dr,
        "center_gain": np.linalg.norm(dxy_dc, ord=2, axis=(1, 2)) if len(dxy_dc) else np.zeros(0),
        "radius_gain": np.linalg.norm(dxy_dr, axis=1) if len(dxy_dr) else np.zeros(0),
        "sensitivity_ok": bool(sens["ok"]),
    }


_refine_jit = jax.jit(lambda t, g, s0, steps, params: refine_grasp(t, g, s0, steps=steps, params=params),
                      static_argnums=(3, 4))
_sens_jit = jax.jit(sensitivity, static_argnums=(3,))
_margins_cost_jit = jax.jit(
    lambda s, t, g, params: (soft_margins(s, t, g, params.smooth_mm), soft_cost(s, t, g, params)),
    static_argnums=(3,))


def _refine_batch(batch: TrussBatch, gripper: GripperParams, s0: jax.Array, steps: int,
                  params: SoftParams) -> tuple[jax.Array, jax.Array]:
    return jax.vmap(lambda t, s: refine_grasp(t, gripper, s, steps=steps, params=params))(batch, s0)


#: ``refine_batch(batch, gripper, s0 (B,), steps, params) -> (s (B,), cost history (B, steps))``:
#: :func:`refine_grasp` over a whole batch, compiled.
refine_batch = jax.jit(_refine_batch, static_argnums=(3, 4))
