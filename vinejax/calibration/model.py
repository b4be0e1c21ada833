"""The reprojection model of the eye-on-base calibration and its robust Levenberg–Marquardt solver (JAX).

Corner j of sample i is predicted (px) as::

    u_ij = camera.project(T_base_cam⁻¹ · FK(q_i + offsets + δq_i) · T_link_marker · (scale · p_j))

:class:`State` holds the unknowns as typed values: two ``jaxlie.SE3`` poses, the encoder zero
offsets (5,), the per-sample joint corrections δq (M, 5), and three model corrections used only to
diagnose a wrong set-up (marker scale, focal scales, principal-point shift). A step is a
:class:`Tangent` (camera pose left-increment, marker pose right-increment, ...) plus δq, applied by
:func:`retract`; a 0/1 ``Tangent`` of free parameters decides what a solve estimates, so every
variant runs the same compiled code.

Each sample's 8 corner residuals depend on the global parameters and on its own 5 joint
corrections only, so the Jacobian is built per sample (forward-mode AD, vmapped) and assembled
into the arrow-shaped normal matrix. A robust loss (Cauchy, Huber) acts on each sample's whole χ²
(corners and joint priors together) through re-weighted Gauss–Newton steps; a step is kept only
if the robust cost drops.
"""

from __future__ import annotations

import functools
from typing import cast

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import jaxlie
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.spatial.transform import Rotation

from vinejax import devices as devs
from vinejax.calibration.camera import Leaf, PinholeCamera
from vinejax.calibration.fk import FkFn


@jdc.pytree_dataclass
class Tangent:
    """A step of the global parameters.

    Attributes:
        cam: (6,) left increment of T_base_cam, jaxlie order (translation m, rotation rad), base frame.
        marker: (6,) right increment of T_link_marker (same order), marker frame.
        offsets: (5,) encoder zero offsets, rad.
        marker_scale: (1,) log of the marker-size factor.
        focal: (2,) log of the fx, fy factors.
        principal: (2,) cx, cy shift, px.
    """

    cam: Leaf
    marker: Leaf
    offsets: Leaf
    marker_scale: Leaf
    focal: Leaf
    principal: Leaf

    @staticmethod
    def filled(value: float = 0.0, dtype=jnp.float64, **fields: float) -> "Tangent":
        """A tangent with every entry ``value``, or per field (e.g. ``filled(0, cam=1, marker=1)``)."""
        sizes = {"cam": 6, "marker": 6, "offsets": 5, "marker_scale": 1, "focal": 2, "principal": 2}
        return Tangent(**{k: jnp.full(n, fields.get(k, value), dtype) for k, n in sizes.items()})


_, _unravel = ravel_pytree(Tangent.filled(0.0, jnp.float32))
#: Number of global parameters (the length of a flattened :class:`Tangent`).
N_GLOBAL = int(ravel_pytree(Tangent.filled(0.0, jnp.float32))[0].shape[0])


def flat(t: Tangent) -> jax.Array:
    """(N_GLOBAL,) vector of a tangent, field order as declared."""
    return ravel_pytree(t)[0]


@functools.cache
def field_index(name: str) -> np.ndarray:
    """Indices of one Tangent field in the flattened vector."""
    return np.flatnonzero(np.asarray(flat(Tangent.filled(0.0, jnp.float32, **{name: 1.0}))))


@jdc.pytree_dataclass
class State:
    """The unknowns.

    Attributes:
        T_base_cam: camera pose in the base frame.
        T_link_marker: marker pose in the marker link's frame.
        joint_offsets: (5,) rad; true joints = measured + offsets.
        joint_corrections: (M, 5) rad, per-sample joint errors (M = padded number of samples).
        camera: intrinsics (nominal, unless a diagnosis frees them).
        log_marker_scale: () log of the marker-size factor (0 = the size given).
    """

    T_base_cam: jaxlie.SE3
    T_link_marker: jaxlie.SE3
    joint_offsets: Leaf
    joint_corrections: Leaf
    camera: PinholeCamera
    log_marker_scale: Leaf

    @staticmethod
    def create(T_base_cam: np.ndarray, T_link_marker: np.ndarray, camera: PinholeCamera, m: int,
               offsets: np.ndarray | None = None) -> State:
        """A state from (4, 4) matrices, with float64 NumPy leaves (no eager JAX work)."""
        return State(_se3(T_base_cam), _se3(T_link_marker),
                     np.zeros(5) if offsets is None else np.asarray(offsets, np.float64), np.zeros((m, 5)),
                     camera, np.asarray(0.0))


def _se3(T: np.ndarray) -> jaxlie.SE3:
    """jaxlie.SE3 of a (4, 4) rigid transform, parameters (wxyz, xyz) as a float64 NumPy array."""
    T = np.asarray(T, np.float64)
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return jaxlie.SE3(wxyz_xyz=cast(jax.Array, np.array([w, x, y, z, *T[:3, 3]])))  # a NumPy leaf on purpose


@jdc.pytree_dataclass
class Problem:
    """Measured data and weights of one solve (M = padded number of samples).

    Attributes:
        joints: (M, 5) measured joints, rad.  corners: (M, 4, 2) px.  mask: (M,) 1 = sample used.
        obj: (4, 3) marker corners in the marker frame, m.
        pixel_sigma: () px; joint_sigma: () rad (per-sample prior); offset_sigma: () rad (offset prior).
        use_dq: () 1 to estimate per-sample joint corrections.  loss_c2: () χ² where the robust loss bends.
        free: (N_GLOBAL,) 1 for each estimated global parameter.
    """

    joints: Leaf
    corners: Leaf
    mask: Leaf
    obj: Leaf
    pixel_sigma: Leaf
    joint_sigma: Leaf
    offset_sigma: Leaf
    use_dq: Leaf
    loss_c2: Leaf
    free: Leaf


def retract(s: State, d: Tangent) -> State:
    """The state moved by a global step (the joint corrections are left as they are)."""
    return State(jaxlie.SE3.exp(d.cam) @ s.T_base_cam, s.T_link_marker @ jaxlie.SE3.exp(d.marker),
                 s.joint_offsets + d.offsets, s.joint_corrections, s.camera.corrected(d.focal, d.principal),
                 s.log_marker_scale + d.marker_scale[0])


def _apply(s: State, step: jax.Array) -> State:
    """Global + local step (N_GLOBAL + 5 M,) applied."""
    m = s.joint_corrections.shape[0]
    t = retract(s, _unravel(step[:N_GLOBAL]))
    return jdc.replace(t, joint_corrections=t.joint_corrections + step[N_GLOBAL:].reshape(m, 5))


def _sample_corners(s: State, obj: Leaf, fk: FkFn, q: Leaf) -> jax.Array:
    """Corners (4, 2) px of one sample at the full joint vector q (5,) rad."""
    T = fk(jnp.asarray(q)).astype(q.dtype)
    p_link = s.T_link_marker.apply(obj * jnp.exp(s.log_marker_scale))
    p_base = p_link @ T[:3, :3].T + T[:3, 3]
    return s.camera.project(s.T_base_cam.inverse().apply(p_base))


def corner_px(s: State, p: Problem, fk: FkFn) -> jax.Array:
    """Predicted corners (M, 4, 2) px."""
    q = p.joints + s.joint_offsets[None, :] + s.joint_corrections
    return jax.vmap(lambda qi: _sample_corners(s, p.obj, fk, qi))(q)


def _offset_prior_scale(p: Problem) -> jax.Array:
    return flat(Tangent.filled(0.0, p.free.dtype, offsets=1.0)) * p.free / p.offset_sigma


def residuals(s: State, p: Problem, fk: FkFn) -> tuple[jax.Array, Leaf, Leaf]:
    """Whitened residual blocks: corners (M, 4, 2), joint-correction prior (M, 5), offset prior (5,)."""
    r_px = (corner_px(s, p, fk) - p.corners) / p.pixel_sigma * p.mask[:, None, None]
    r_dq = s.joint_corrections / p.joint_sigma * p.mask[:, None] * p.use_dq
    b_off = _unravel(_offset_prior_scale(p)).offsets
    return r_px, r_dq, s.joint_offsets * b_off


def _sample_weights(chi2: Leaf, c2: Leaf, loss: str) -> tuple[Leaf, Leaf]:
    """IRLS weights (M,) and robust cost (M,) of per-sample χ² values; c2 = the χ² where it bends."""
    if loss == "cauchy":
        return 1.0 / (1.0 + chi2 / c2), c2 * jnp.log1p(chi2 / c2)
    if loss == "huber":
        e, c = jnp.sqrt(chi2 + 1e-30), jnp.sqrt(c2)
        return jnp.where(e <= c, 1.0, c / e), jnp.where(e <= c, chi2, 2 * c * e - c2)
    return jnp.ones_like(chi2), chi2


def _cost(s: State, p: Problem, fk: FkFn, loss: str) -> jax.Array:
    r_px, r_dq, r_off = residuals(s, p, fk)
    _, rho = _sample_weights(jnp.sum(r_px**2, axis=(1, 2)) + jnp.sum(r_dq**2, axis=1), p.loss_c2, loss)
    return jnp.sum(rho) + jnp.sum(r_off**2)


@jdc.pytree_dataclass
class Normal:
    """Arrow-shaped normal equations JᵀWJ x = JᵀWr (G = N_GLOBAL globals, M samples × 5 joint corrections).

    Attributes:
        Hgg: (G, G).  Hgl: (M, G, 5).  Hll: (M, 5, 5), one block per sample.  gg: (G,).  gl: (M, 5).
        free_g: (G,) and free_l: (M, 5) 1 for each estimated parameter.
    """

    Hgg: jax.Array
    Hgl: jax.Array
    Hll: jax.Array
    gg: jax.Array
    gl: jax.Array
    free_g: Leaf
    free_l: jax.Array


def _normal_equations(s: State, p: Problem, fk: FkFn, loss: str) -> Normal:
    """The normal equations at s. Each sample's 8 corner residuals depend on the globals and on its own
    5 joint corrections only: the Jacobian is built per sample (forward-mode AD, vmapped)."""
    m = s.joint_corrections.shape[0]
    dtype = p.joints.dtype
    zg, z5 = jnp.zeros(N_GLOBAL, dtype), jnp.zeros(5, dtype)

    def sample_res(g, dl, q_i, dq_i, c_i):
        t = retract(s, _unravel(g))
        return ((_sample_corners(t, p.obj, fk, q_i + t.joint_offsets + dq_i + dl) - c_i) / p.pixel_sigma).ravel()

    def per_sample(q_i, dq_i, c_i):
        jg, jl = jax.jacfwd(sample_res, argnums=(0, 1))(zg, z5, q_i, dq_i, c_i)
        return sample_res(zg, z5, q_i, dq_i, c_i), jg, jl

    r, Jg, Jl = jax.vmap(per_sample)(p.joints, s.joint_corrections, p.corners)  # (M,8) (M,8,G) (M,8,5)
    mk = p.mask
    pg = p.free
    pl = jnp.broadcast_to((mk * p.use_dq)[:, None], (m, 5))
    r = r * mk[:, None]
    Jg = Jg * (mk[:, None, None] * pg)
    Jl = Jl * (mk[:, None, None] * pl[:, None, :])
    a = p.use_dq * mk / p.joint_sigma                      # (M,) prior scale of the joint corrections
    r_dq = s.joint_corrections * a[:, None]
    w, _ = _sample_weights(jnp.sum(r * r, 1) + jnp.sum(r_dq * r_dq, 1), p.loss_c2, loss)
    b_off = _offset_prior_scale(p)                          # (G,), nonzero on free offsets only
    off_flat = flat(jdc.replace(Tangent.filled(0.0, dtype), offsets=s.joint_offsets))
    Hgg = jnp.einsum("n,nki,nkj->ij", w, Jg, Jg) + jnp.diag(b_off * b_off)
    Hgl = jnp.einsum("n,nki,nkj->nij", w, Jg, Jl)
    Hll = jnp.einsum("n,nki,nkj->nij", w, Jl, Jl) + (w * a * a)[:, None, None] * jax.vmap(jnp.diag)(pl)
    gg = jnp.einsum("n,nki,nk->i", w, Jg, r) + b_off * b_off * off_flat
    gl = jnp.einsum("n,nki,nk->ni", w, Jl, r) + (w * a)[:, None] * r_dq * pl
    return Normal(Hgg, Hgl, Hll, gg, gl, pg, pl)


def _damped_blocks(ne: Normal, lam) -> tuple[jax.Array, jax.Array]:
    """Hgg and Hll with the LM damping λ·(diag + 1e-9) added, and 1 on the diagonal of fixed parameters."""
    dg = lam * (jnp.diagonal(ne.Hgg) + 1e-9) + (1.0 - ne.free_g)
    dl = lam * (jnp.diagonal(ne.Hll, axis1=1, axis2=2) + 1e-9) + (1.0 - ne.free_l)
    return ne.Hgg + jnp.diag(dg), ne.Hll + jax.vmap(jnp.diag)(dl)


def _schur(Agg: jax.Array, Hgl: jax.Array, All: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Schur complement S = Agg − Σ Hgl All⁻¹ Hglᵀ (G, G) of the per-sample blocks, and All⁻¹ (M, 5, 5)."""
    All_inv = jnp.linalg.inv(All)
    return Agg - jnp.einsum("nij,njk,nlk->il", Hgl, All_inv, Hgl), All_inv


def _solve(ne: Normal, lam) -> tuple[jax.Array, jax.Array]:
    """Damped step (−x_g (G,), −x_l (M, 5)) by eliminating the per-sample blocks: O(M), not O(M³)."""
    Agg, All = _damped_blocks(ne, lam)
    S, All_inv = _schur(Agg, ne.Hgl, All)
    rhs = ne.gg - jnp.einsum("nij,njk,nk->i", ne.Hgl, All_inv, ne.gl)
    xg = jnp.linalg.solve(S, rhs)
    xl = jnp.einsum("nij,nj->ni", All_inv, ne.gl - jnp.einsum("nij,i->nj", ne.Hgl, xg))
    return -xg * ne.free_g, -xl * ne.free_l


def _fenced(x, fence):
    """``x`` unchanged, behind a fusion boundary when ``fence`` (a bool scalar that is not batched
    under ``vmap``, so the ``lax.cond`` stays a cond) is given: vmapped over set-ups, XLA's CPU
    fusion otherwise merges the normal equations, the step and the new cost into fusions ~3× slower
    than the three apart."""
    if fence is None:
        return x
    return jax.lax.cond(fence, lambda a: a, lambda a: jax.tree.map(lambda v: v * 1, a), x)


def _lm_step(s: State, lam, cost, p: Problem, fk: FkFn, loss: str, fence=None):
    """One damped, re-weighted Gauss–Newton step; accepted only if the robust cost drops."""
    step_g, step_l = _solve(_fenced(_normal_equations(s, p, fk, loss), fence), lam)
    ok = jnp.all(jnp.isfinite(step_g)) & jnp.all(jnp.isfinite(step_l))
    step = jnp.where(ok, jnp.concatenate([step_g, step_l.ravel()]), 0.0)
    cand = _fenced(_apply(s, _fenced(step, fence)), fence)
    c_new = _cost(cand, p, fk, loss)
    better = jnp.isfinite(c_new) & (c_new < cost)
    s = jax.tree.map(lambda a, b: jnp.where(better, a, b), cand, s)
    lam = jnp.where(better, jnp.maximum(lam / 3.0, 1e-9), jnp.minimum(lam * 4.0, 1e9))
    return s, lam, jnp.where(better, c_new, cost)


def _global_information(s: State, p: Problem, fk: FkFn, loss: str) -> jax.Array:
    """(G, G) information of the globals with the joint corrections marginalised (Schur complement)."""
    ne = _normal_equations(s, p, fk, loss)
    Agg, All = _damped_blocks(ne, 0.0)
    return _schur(Agg, ne.Hgl, All)[0]


def _lm_loop(s: State, p: Problem, iterations, fk: FkFn, loss: str, fenced: bool = False) -> State:
    """LM steps until the cost stalls (relative change < 1e-12), damping saturates, or ``iterations``
    (a traced int: one compiled loop serves every count); a ``lax.while_loop``, so a solve is one
    dispatch, and under ``vmap`` every set-up stops by its own rule (finished rows stay as they are)."""

    def go_on(c):
        i, _, lam, _, stalled = c
        return (i < iterations) & ~stalled & (lam < 1e9)

    def one_step(c):
        i, s, lam, cost, _ = c
        s, lam, new = _lm_step(s, lam, cost, p, fk, loss, iterations >= 0 if fenced else None)
        stalled = (new < cost) & (cost - new < 1e-12 * jnp.maximum(cost, 1e-30))
        return i + 1, s, lam, new, stalled

    start = (jnp.asarray(0), s, jnp.asarray(1e-3, jnp.float64), _cost(s, p, fk, loss), jnp.asarray(False))
    return jax.lax.while_loop(go_on, one_step, start)[1]


@functools.lru_cache(maxsize=16)
def compiled(fk: FkFn, loss: str):
    """jit-compiled (step, cost, corner_px, residuals, global information) for one FK and loss."""
    step = jax.jit(lambda s, lam, c, p: _lm_step(s, lam, c, p, fk, loss))
    cost = jax.jit(lambda s, p: _cost(s, p, fk, loss))
    px = jax.jit(lambda s, p: corner_px(s, p, fk))
    res = jax.jit(lambda s, p: residuals(s, p, fk))
    hess = jax.jit(lambda s, p: _global_information(s, p, fk, loss))
    return step, cost, px, res, hess


@functools.lru_cache(maxsize=16)
def _solvers(fk: FkFn, loss: str):
    """Jitted LM solves for one FK and loss, ``(s, p, iterations) -> State``: one set-up, and many
    set-ups over a leading axis of ``s`` and ``p``."""
    one = jax.jit(lambda s, p, it: _lm_loop(s, p, it, fk, loss))
    many = jax.vmap(lambda s, p, it: _lm_loop(s, p, it, fk, loss, fenced=True), in_axes=(0, 0, None))
    return one, jax.jit(many)


def levenberg_marquardt(s: State, p: Problem, fk: FkFn, loss: str, iterations: int) -> State:
    """LM steps until the cost stalls (relative change < 1e-12), damping saturates, or ``iterations``."""
    return _solvers(fk, loss)[0](s, p, jnp.asarray(iterations))


def levenberg_marquardt_many(states: State, problems: Problem, fk: FkFn, loss: str, iterations: int,
                             mesh=None) -> State:
    """:func:`levenberg_marquardt` of K set-ups at once: ``states`` and ``problems`` carry a leading
    axis (K, ...) on every leaf (all with the same padded sample count M); the K solves are split over
    ``mesh`` (a one-axis :class:`jax.sharding.Mesh`, or None for one device). Each row stops by its
    own rule, so row k is the one-set-up solve of row k (to float64 rounding)."""
    many_jit = _solvers(fk, loss)[1]
    if mesh is not None:
        return devs.on_rows(many_jit, (states, problems), mesh, np.asarray(iterations), sizes=_SETUP_BUCKETS,
                            min_rows_per_device=1)   # a row is a whole solve
    k = np.shape(problems.mask)[0]
    m = devs.padded_rows(k, None, _SETUP_BUCKETS)  # a few row counts, so a sweep compiles them once
    rows = jax.tree.map(lambda a: np.concatenate([a, np.repeat(a[:1], m - k, axis=0)]), (states, problems))
    return jax.tree.map(lambda a: a[:k], many_jit(*rows, jnp.asarray(iterations)))


#: Set-up counts a batched solve is padded to (by repeating a set-up; powers of two beyond).
_SETUP_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


def information(s: State, p: Problem, fk: FkFn, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """Information (G, G) of the global parameters at s (joint corrections marginalised) and the (G,)
    bool mask of the estimated ones; its inverse is their covariance under the assumed noise."""
    return np.asarray(compiled(fk, loss)[4](s, p)), np.asarray(p.free) > 0


def pose_jacobians(s: State) -> tuple[np.ndarray, np.ndarray]:
    """(6, 6) maps from the tangents (cam, marker) to the reported [rotation rad, translation m] increments.

    Camera: rotation left-increment and translation, both in the base frame (δt = v − [t]× ω).
    Marker: rotation right-increment (marker frame), translation in the link frame (δt = R v).
    """
    t = np.asarray(s.T_base_cam.translation())
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    M_cam = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), -tx]])
    R = np.asarray(s.T_link_marker.rotation().as_matrix())
    M_mk = np.block([[np.zeros((3, 3)), np.eye(3)], [R, np.zeros((3, 3))]])
    return M_cam, M_mk
