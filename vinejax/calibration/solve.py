"""Joint reprojection refinement of the eye-on-base calibration (JAX Levenberg–Marquardt).

Model of corner j of sample i (pixels)::

    u_ij = π(K, dist, T_base_cam⁻¹ · FK(q_i + offsets + δq_i) · T_ee_marker · p_j)

Unknowns: ``T_base_cam`` (rotation left-increment in the base frame + translation), ``T_ee_marker``
(rotation right-increment in the link frame + translation), optional encoder zero ``offsets`` (5,)
with a Gaussian prior, and per-sample joint errors ``δq_i`` (5,) with a prior of one encoder tick.
The per-sample terms make this the maximum-likelihood estimate under encoder noise: a refinement
that treats FK as exact can end worse than a closed form when the arm has pose errors (FACTS.md).

Corner residuals are whitened by ``pixel_sigma_px``; each sample's χ² (its 8 corner coordinates and
its joint-correction priors together) passes a robust loss (Cauchy or Huber, by re-weighted
Gauss–Newton steps inside LM), so a bad sample cannot hide its error in its own joint
corrections. Samples whose χ² stays far above the others are rejected by name and the problem is
solved again. The covariance of the 12 pose parameters is
the 12×12 block of (JᵀWJ)⁻¹ at the optimum, scaled by the reduced χ² when that exceeds 1.

Shapes are padded to a power of two (≥ 16 samples) with a mask, so the compiled LM is reused when
the number of samples or rejected samples changes. The solve runs in float64 (a local
``jax.enable_x64`` context; nothing global is changed).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.calibration.fk import FkFn
from vinejax.calibration.handeye import all_closed_form
from vinejax.calibration.lie import make_transform, matrix_to_rotvec, so3_exp
from vinejax.calibration.marker import marker_pose_pnp
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import Intrinsics
from vinejax.errors import CalibrationError

TICK_RAD = 2 * np.pi / 4096
#: Encoder offsets that are observable from the marker alone: waist is one with the camera's yaw,
#: wrist_rotate one with the marker mount; only shoulder, elbow and wrist_angle are estimated.
OBSERVABLE_OFFSETS = (False, True, True, True, False)


@dataclass(frozen=True)
class SolveOptions:
    """Settings of :func:`calibrate`.

    Attributes:
        loss: "cauchy", "huber" or "l2".
        loss_scale_px: RMS corner error (px) of a sample where the robust loss starts to down-weight it.
        pixel_sigma_px: assumed corner noise σ, px (sets the balance against the joint priors).
        joint_sigma_rad: per-sample encoder noise σ (rad); 0 treats the measured joints as exact.
        estimate_joint_offsets: also estimate shoulder / elbow / wrist_angle zero offsets.
        joint_offset_sigma_rad: prior σ of those offsets, rad.
        reject_outliers: drop samples whose RMS is far above the rest, and re-solve.
        outlier_chi2: a sample is an outlier if its whitened χ² (8 corner coordinates + joint priors)
            exceeds this (χ²₈ at p = 1e-4 is 31.8) ...
        outlier_median_k: ... and k × the median χ² (adapts to noise larger than assumed) ...
        outlier_min_px: ... and its RMS corner error is at least this, px.
        min_samples: fewest usable samples accepted.
        iterations: LM iterations per solve.
        max_std_mm, max_std_deg: larger standard deviations of T_base_cam mean degenerate poses.
    """

    loss: str = "cauchy"
    loss_scale_px: float = 1.5
    pixel_sigma_px: float = 0.5
    joint_sigma_rad: float = TICK_RAD
    estimate_joint_offsets: bool = False
    joint_offset_sigma_rad: float = float(np.radians(3.0))
    reject_outliers: bool = True
    outlier_chi2: float = 31.8
    outlier_median_k: float = 5.0
    outlier_min_px: float = 1.0
    min_samples: int = 6
    iterations: int = 40
    max_std_mm: float = 10.0
    max_std_deg: float = 1.0


@dataclass
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes:
        T_base_cam, T_ee_marker: (4, 4) m.
        joint_offsets: (5,) rad (zeros unless estimated); true joints = measured + offsets.
        residuals_px: (N,) per-sample RMS corner reprojection error, px (all samples, rejected included).
        rms_px: RMS over the inlier samples' corners, px.
        inliers: (N,) bool.
        rejected: names of the rejected samples.
        std: standard deviations {"T_base_cam": {"translation_mm": (3,), "rotation_deg": (3,)},
            "T_ee_marker": {...}, "joint_offsets_deg": (5,)} (base / link axes).
        covariance: (12, 12) of [rot_cam (rad), t_cam (m), rot_marker (rad), t_marker (m)].
        initial: name of the closed-form estimate the refinement started from.
        names: sample names.
    """

    T_base_cam: np.ndarray
    T_ee_marker: np.ndarray
    joint_offsets: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    inliers: np.ndarray
    rejected: list[str]
    std: dict
    covariance: np.ndarray
    initial: str
    names: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------
# JAX model

def _project(p_cam: jnp.ndarray, cam: jnp.ndarray) -> jnp.ndarray:
    """OpenCV pinhole + 5-term distortion. p_cam (..., 3) m; cam (9,) = fx fy cx cy k1 k2 p1 p2 k3."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = (cam[i] for i in range(9))
    z = jnp.where(p_cam[..., 2] > 1e-6, p_cam[..., 2], 1e-6)  # behind the camera: no NaN
    x, y = p_cam[..., 0] / z, p_cam[..., 1] / z
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return jnp.stack([fx * xd + cx, fy * yd + cy], -1)


def _unpack(delta: jnp.ndarray, n: int):
    return (delta[0:3], delta[3:6], delta[6:9], delta[9:12], delta[12:17], delta[17:].reshape(n, 5))


def _apply(state: dict, delta: jnp.ndarray) -> dict:
    n = state["dq"].shape[0]
    wc, tc, wm, tm, off, dq = _unpack(delta, n)
    return {"R_c": so3_exp(wc) @ state["R_c"], "t_c": state["t_c"] + tc,
            "R_m": state["R_m"] @ so3_exp(wm), "t_m": state["t_m"] + tm,
            "off": state["off"] + off, "dq": state["dq"] + dq}


def _corner_px(state: dict, data: dict, fk: FkFn) -> jnp.ndarray:
    """Predicted corners (n, 4, 2) px."""
    q = data["joints"] + state["off"][None, :] + state["dq"]
    T = jax.vmap(fk)(q).astype(q.dtype)
    p_link = data["obj"] @ state["R_m"].T + state["t_m"]                       # (4, 3)
    p_base = jnp.einsum("nij,kj->nki", T[:, :3, :3], p_link) + T[:, None, :3, 3]  # (n, 4, 3)
    p_cam = (p_base - state["t_c"]) @ state["R_c"]                               # R_cᵀ (p − t)
    return _project(p_cam, data["cam"])


def _residuals(delta, state, data, fk):
    """Whitened residual blocks: corners (n, 4, 2), δq prior (n, 5), offset prior (5,)."""
    s = _apply(state, delta)
    r_px = (_corner_px(s, data, fk) - data["corners"]) / data["pixel_sigma"]
    r_px = r_px * data["mask"][:, None, None]
    r_dq = s["dq"] / data["joint_sigma"] * data["mask"][:, None] * data["use_dq"]
    r_off = s["off"] / data["offset_sigma"] * data["off_mask"]
    return r_px, r_dq, r_off


def sample_chi2(r_px: jnp.ndarray, r_dq: jnp.ndarray) -> jnp.ndarray:
    """Per-sample whitened χ² (n,): 8 corner residuals + 5 joint-correction priors."""
    return jnp.sum(r_px * r_px, axis=(1, 2)) + jnp.sum(r_dq * r_dq, axis=1)


def _sample_weights(s: jnp.ndarray, c2: jnp.ndarray, loss: str) -> tuple[jnp.ndarray, jnp.ndarray]:
    """IRLS weights (n,) and robust cost (n,) of per-sample χ² values s; c2 = the χ² where it bends.

    The loss acts on whole samples (corners and joint corrections together), so a bad sample
    cannot escape it by pushing its error into its own joint corrections.
    """
    if loss == "cauchy":
        return 1.0 / (1.0 + s / c2), c2 * jnp.log1p(s / c2)
    if loss == "huber":
        e, c = jnp.sqrt(s + 1e-30), jnp.sqrt(c2)
        return jnp.where(e <= c, 1.0, c / e), jnp.where(e <= c, s, 2 * c * e - c2)
    return jnp.ones_like(s), s


def _cost(state, data, fk, loss):
    zero = jnp.zeros(17 + 5 * state["dq"].shape[0], state["t_c"].dtype)
    r_px, r_dq, r_off = _residuals(zero, state, data, fk)
    _, rho = _sample_weights(sample_chi2(r_px, r_dq), data["loss_c2"], loss)
    return jnp.sum(rho) + jnp.sum(r_off**2)


def _normal_equations(state, data, fk, loss):
    """H = JᵀWJ (P, P) and g = JᵀWr (P,) at the current state, P = 17 + 5 n.

    Each sample's 8 corner residuals depend only on the 17 shared parameters and its own 5 joint
    corrections, so the Jacobian is built per sample (forward-mode AD, vmapped) and assembled
    into the arrow-shaped normal matrix.
    """
    n = state["dq"].shape[0]
    dtype = state["t_c"].dtype

    def sample_px(dg, dl, q_i, dq_i, c_i):
        R_c = so3_exp(dg[0:3]) @ state["R_c"]
        t_c = state["t_c"] + dg[3:6]
        R_m = state["R_m"] @ so3_exp(dg[6:9])
        t_m = state["t_m"] + dg[9:12]
        T = fk(q_i + state["off"] + dg[12:17] + dq_i + dl).astype(dtype)
        p_base = (data["obj"] @ R_m.T + t_m) @ T[:3, :3].T + T[:3, 3]
        p_cam = (p_base - t_c) @ R_c
        return ((_project(p_cam, data["cam"]) - c_i) / data["pixel_sigma"]).ravel()

    z17, z5 = jnp.zeros(17, dtype), jnp.zeros(5, dtype)

    def per_sample(q_i, dq_i, c_i):
        jg, jl = jax.jacfwd(sample_px, argnums=(0, 1))(z17, z5, q_i, dq_i, c_i)
        return sample_px(z17, z5, q_i, dq_i, c_i), jg, jl

    r, Jg, Jl = jax.vmap(per_sample)(data["joints"], state["dq"], data["corners"])  # (n,8) (n,8,17) (n,8,5)
    m = data["mask"]
    pg = data["param_mask"][:17]
    pl = data["param_mask"][17:].reshape(n, 5)
    r = r * m[:, None]
    Jg = Jg * (m[:, None, None] * pg)
    Jl = Jl * (m[:, None, None] * pl[:, None, :])
    a = data["use_dq"] * m / data["joint_sigma"]                 # (n,) prior scale of the joint corrections
    r_dq = state["dq"] * a[:, None]
    w, _ = _sample_weights(jnp.sum(r * r, 1) + jnp.sum(r_dq * r_dq, 1), data["loss_c2"], loss)
    b_off = data["off_mask"] / data["offset_sigma"]
    prior_g = jnp.zeros(17, dtype).at[12:17].set(b_off * b_off)
    Hgg = jnp.einsum("n,nki,nkj->ij", w, Jg, Jg) + jnp.diag(prior_g * pg)
    Hgl = jnp.einsum("n,nki,nkj->inj", w, Jg, Jl).reshape(17, 5 * n)
    Hll = jnp.einsum("n,nki,nkj->nij", w, Jl, Jl) + (w * a * a)[:, None, None] * jax.vmap(jnp.diag)(pl)
    Hll = (jnp.eye(n, dtype=dtype)[:, None, :, None] * Hll[:, :, None, :]).reshape(5 * n, 5 * n)
    H = jnp.block([[Hgg, Hgl], [Hgl.T, Hll]])
    gg = jnp.einsum("n,nki,nk->i", w, Jg, r) + jnp.zeros(17, dtype).at[12:17].set(b_off * b_off * state["off"]) * pg
    gl = jnp.einsum("n,nki,nk->ni", w, Jl, r) + (w * a)[:, None] * r_dq * pl
    return H, jnp.concatenate([gg, gl.ravel()])


def _lm_step(state, lam, cost, data, fk, loss):
    """One damped, re-weighted Gauss–Newton step; accepted only if the robust cost drops."""
    pmask = data["param_mask"]
    H, g = _normal_equations(state, data, fk, loss)
    d = jnp.diag(H)
    A = H + jnp.diag(lam * (d + 1e-9) + (1.0 - pmask))
    step = -jnp.linalg.solve(A, g) * pmask
    step = jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
    cand = _apply(state, step)
    c_new = _cost(cand, data, fk, loss)
    better = jnp.isfinite(c_new) & (c_new < cost)
    state = jax.tree.map(lambda a, b: jnp.where(better, a, b), cand, state)
    lam = jnp.where(better, jnp.maximum(lam / 3.0, 1e-9), jnp.minimum(lam * 4.0, 1e9))
    return state, lam, jnp.where(better, c_new, cost), H


@functools.lru_cache(maxsize=16)
def _compiled(fk: FkFn, loss: str):
    step = jax.jit(lambda st, lam, c, data: _lm_step(st, lam, c, data, fk, loss))
    cost = jax.jit(lambda st, data: _cost(st, data, fk, loss))
    px = jax.jit(lambda st, data: _corner_px(st, data, fk))
    return step, cost, px


@functools.lru_cache(maxsize=16)
def _compiled_fk(fk: FkFn):
    return jax.jit(jax.vmap(fk))


@functools.lru_cache(maxsize=16)
def _compiled_residuals(fk: FkFn):
    return jax.jit(lambda st, data: _residuals(jnp.zeros(17 + 5 * st["dq"].shape[0], st["t_c"].dtype), st, data, fk))


def _levenberg_marquardt(state: dict, data: dict, fk: FkFn, loss: str, iterations: int) -> tuple[dict, float]:
    """Run LM steps until the cost stalls (relative change < 1e-12) or ``iterations`` are done."""
    step, cost_fn, _ = _compiled(fk, loss)
    cost = cost_fn(state, data)
    lam = jnp.asarray(1e-3, jnp.float64)
    for _ in range(iterations):
        prev = float(cost)
        state, lam, cost, _ = step(state, lam, cost, data)
        c = float(cost)
        if (c < prev and prev - c < 1e-12 * max(prev, 1e-30)) or float(lam) >= 1e9:
            break
    return state, float(cost)


# ----------------------------------------------------------------------------------------------
# NumPy driver

def _padded_size(n: int) -> int:
    return max(16, 1 << (n - 1).bit_length())


def _data(samples: CalibrationSamples, opts: SolveOptions, mask: np.ndarray) -> dict:
    n = len(samples)
    m = _padded_size(n)
    joints = np.zeros((m, 5))
    joints[:n] = samples.joints
    corners = np.zeros((m, 4, 2))
    corners[:n] = samples.corners
    msk = np.zeros(m)
    msk[:n] = mask
    intr = samples.intrinsics
    dist = (list(intr.dist) + [0.0] * 5)[:5]
    off_mask = np.array(OBSERVABLE_OFFSETS, float) * float(opts.estimate_joint_offsets)
    use_dq = float(opts.joint_sigma_rad > 0)
    pmask = np.r_[np.ones(12), off_mask, np.repeat(msk * use_dq, 5)]
    f64 = lambda a: jnp.asarray(a, jnp.float64)  # noqa: E731
    return {"joints": f64(joints), "corners": f64(corners), "mask": f64(msk),
            "obj": f64(samples.marker.object_points()),
            "cam": f64([intr.fx, intr.fy, intr.cx, intr.cy, dist[0], dist[1], dist[2], dist[3], dist[4]]),
            "pixel_sigma": f64(opts.pixel_sigma_px), "joint_sigma": f64(max(opts.joint_sigma_rad, 1e-12)),
            "offset_sigma": f64(opts.joint_offset_sigma_rad), "off_mask": f64(off_mask),
            "use_dq": f64(use_dq), "loss_c2": f64(8.0 * (opts.loss_scale_px / opts.pixel_sigma_px) ** 2),
            "param_mask": f64(pmask)}


def _state(T_bc: np.ndarray, T_em: np.ndarray, m: int, off=None) -> dict:
    f64 = lambda a: jnp.asarray(a, jnp.float64)  # noqa: E731
    return {"R_c": f64(T_bc[:3, :3]), "t_c": f64(T_bc[:3, 3]), "R_m": f64(T_em[:3, :3]),
            "t_m": f64(T_em[:3, 3]), "off": f64(np.zeros(5) if off is None else off), "dq": f64(np.zeros((m, 5)))}


def _solve_rejecting(state: dict, samples: CalibrationSamples, opts: SolveOptions, mask: np.ndarray,
                     fk: FkFn) -> tuple[dict, np.ndarray, np.ndarray]:
    """LM, then drop samples far above the others and solve again, until none is dropped.

    A sample is an outlier if its whitened χ² (corners + joint corrections) is above both
    ``outlier_chi2`` and ``outlier_median_k`` × the median, and its RMS is ≥ ``outlier_min_px``.
    Returns (state, inlier mask (N,), RMS corner error per sample (N,) px).
    """
    n = len(samples)
    _, _, px_fn = _compiled(fk, opts.loss)
    data = _data(samples, opts, mask)
    rms = np.zeros(n)
    for _ in range(6):
        state, _ = _levenberg_marquardt(state, data, fk, opts.loss, opts.iterations)
        err = np.asarray(px_fn(state, data))[:n] - samples.corners
        rms = np.sqrt(np.mean(np.sum(err**2, -1), -1))
        if not opts.reject_outliers:
            break
        r_px, r_dq, _ = (np.asarray(b) for b in _compiled_residuals(fk)(state, data))
        chi2 = (np.sum(r_px**2, axis=(1, 2)) + np.sum(r_dq**2, axis=1))[:n]
        limit = max(opts.outlier_chi2, opts.outlier_median_k * float(np.median(chi2[mask])))
        bad = mask & (chi2 > limit) & (rms > opts.outlier_min_px)
        if not bad.any():
            break
        mask = mask & ~bad
        if mask.sum() < opts.min_samples:
            raise CalibrationError(f"only {int(mask.sum())} consistent samples remain after rejecting "
                                   "outliers; record more samples and check the arm settles before each frame")
        data = _data(samples, opts, mask)
        # restart the joint corrections of the rejected samples (they no longer enter the cost)
        state = dict(state, dq=state["dq"] * data["mask"][:, None])
    return state, mask, rms


def _covariance(fk: FkFn, loss: str, state: dict, data: dict, n_inliers: int, *, scale_by_chi2: bool) -> np.ndarray:
    """Covariance (P, P) of all parameters: (JᵀWJ)⁻¹ at ``state``, optionally × max(1, reduced χ²)."""
    step_fn, cost_fn, _ = _compiled(fk, loss)
    # JᵀWJ at the optimum (the step function returns it for the state it starts from)
    H = np.asarray(step_fn(state, jnp.asarray(1e-3, jnp.float64), cost_fn(state, data), data)[3])
    pmask = np.asarray(data["param_mask"]) > 0
    try:
        cov_a = np.linalg.inv(H[np.ix_(pmask, pmask)] + 1e-12 * np.eye(int(pmask.sum())))
    except np.linalg.LinAlgError:
        raise CalibrationError("the poses do not determine the camera pose (singular problem); "
                               "record more varied poses") from None
    chi2 = 1.0
    if scale_by_chi2:
        # the priors add as many residuals as the parameters they constrain: dof = 8 n − 12
        r_px, r_dq, r_off = (np.asarray(b) for b in _compiled_residuals(fk)(state, data))
        chi2 = float(np.sum(r_px**2) + np.sum(r_dq**2) + np.sum(r_off**2)) / max(8 * n_inliers - 12, 1)
        # never shrink below the assumed noise: a small pixel misfit says nothing about encoder noise
        chi2 = max(chi2, 1.0)
    cov = np.zeros_like(H)
    cov[np.ix_(pmask, pmask)] = cov_a * chi2
    return cov


def predicted_covariance(joints: np.ndarray, fk: FkFn, intrinsics: Intrinsics, marker: MarkerSpec,
                         T_base_cam: np.ndarray, T_ee_marker: np.ndarray, opts: SolveOptions | None = None) -> np.ndarray:
    """Covariance (12, 12) the calibration would have at these poses if the noise is as assumed in opts.

    Used to plan poses. Args: joints (N, 5) rad; T_base_cam, T_ee_marker (4, 4) a nominal set-up.
    Order of the parameters: rot_cam, t_cam (base frame), rot_marker, t_marker (link frame); rad, m.
    """
    opts = opts or SolveOptions()
    n = len(joints)
    with jax.enable_x64(True):
        m = _padded_size(n)
        s = CalibrationSamples(intrinsics, marker, joints, np.zeros((n, 4, 2)))
        data = _data(s, opts, np.ones(n, bool))
        state = _state(T_base_cam, T_ee_marker, m)
        _, _, px_fn = _compiled(fk, opts.loss)
        data["corners"] = px_fn(state, data)  # exact corners: residuals 0, weights 1
        return _covariance(fk, opts.loss, state, data, n, scale_by_chi2=False)[:12, :12]


def check_pose_diversity(T_base_ee: np.ndarray) -> None:
    """Raise CalibrationError if the marker's orientation barely changes or turns about one axis only.

    Args:
        T_base_ee: (N, 4, 4) FK of the marker link at the samples.
    """
    R = T_base_ee[:, :3, :3]
    rel = np.array([matrix_to_rotvec(R[0].T @ Ri) for Ri in R[1:]])
    spread = np.degrees(np.linalg.norm(rel, axis=1).max()) if len(rel) else 0.0
    if spread < 10.0:
        raise CalibrationError(
            f"degenerate poses: the marker's orientation changes by only {spread:.1f}° across the samples "
            "(pure translations); record poses that tilt and turn the wrist by 20° or more")
    sv = np.linalg.svd(rel - 0.0, compute_uv=False)
    if np.degrees(sv[1]) < 3.0:
        raise CalibrationError(
            "degenerate poses: all orientation changes are about one axis; vary waist, wrist angle and "
            "wrist rotation together")


def initial_estimates(samples: CalibrationSamples, T_base_ee: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Closed-form OpenCV estimates (every method that succeeds) from per-sample PnP."""
    T_cm = np.array([marker_pose_pnp(c, samples.intrinsics, samples.marker).T_cam_marker for c in samples.corners])
    return all_closed_form(T_base_ee, T_cm)


def _std_report(cov: np.ndarray, cov_off: np.ndarray) -> dict:
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"T_base_cam": {"rotation_deg": np.degrees(sd[0:3]).tolist(), "translation_mm": (sd[3:6] * 1e3).tolist()},
            "T_ee_marker": {"rotation_deg": np.degrees(sd[6:9]).tolist(), "translation_mm": (sd[9:12] * 1e3).tolist()},
            "joint_offsets_deg": np.degrees(np.sqrt(np.clip(cov_off, 0, None))).tolist()}


def calibrate(samples: CalibrationSamples, fk: FkFn, opts: SolveOptions | None = None, *,
              initial: tuple[np.ndarray, np.ndarray] | None = None) -> CalibrationResult:
    """Eye-on-base calibration: closed-form start, robust joint refinement, outlier rejection.

    Args:
        samples: measured joints + marker corners (samples without a detection are skipped).
        fk: q (..., 5) rad → T_base_markerlink (..., 4, 4) m (the URDF chain to ``ar_tag_link``).
        opts: solver settings.
        initial: optional (T_base_cam, T_ee_marker) start instead of the closed-form estimates.
    Returns:
        CalibrationResult (indices, residuals and names refer to the samples in which the marker was seen).
    Raises:
        CalibrationError: marker never seen, too few samples, degenerate poses, or an ill-posed result.
    """
    opts = opts or SolveOptions()
    if opts.loss not in ("cauchy", "huber", "l2"):
        raise CalibrationError(f"unknown loss {opts.loss!r} (cauchy, huber, l2)")
    if len(samples) == 0 or not samples.seen.any():
        raise CalibrationError("the marker was never seen in the samples; check the marker id/dictionary "
                               "and that the marker faces the camera")
    samples = samples.only_seen()
    n = len(samples)
    if n < opts.min_samples:
        raise CalibrationError(f"only {n} samples with the marker seen; record at least {opts.min_samples} "
                               "(15 or more recommended)")
    with jax.enable_x64(True):
        q_pad = np.zeros((_padded_size(n), 5))
        q_pad[:n] = samples.joints
        T_be = np.asarray(_compiled_fk(fk)(jnp.asarray(q_pad, jnp.float64)), float)[:n]
        check_pose_diversity(T_be)
        step_fn, cost_fn, px_fn = _compiled(fk, opts.loss)
        m = _padded_size(n)
        mask = np.ones(n, bool)
        data = _data(samples, opts, mask)
        if initial is not None:
            starts = {"given": (np.asarray(initial[0], float), np.asarray(initial[1], float))}
        else:
            starts = initial_estimates(samples, T_be)
            if not starts:
                raise CalibrationError("every closed-form hand-eye estimate failed; the poses are degenerate")
        costs = {k: float(cost_fn(_state(*v, m), data)) for k, v in starts.items()}
        costs = {k: c for k, c in costs.items() if np.isfinite(c)}
        if not costs:
            raise CalibrationError("no usable initial estimate (non-finite reprojection); check intrinsics and joints")
        init_name = min(costs, key=costs.get)
        state = _state(*starts[init_name], m)

        state, mask, rms = _solve_rejecting(state, samples, opts, np.ones(n, bool), fk)
        data = _data(samples, opts, mask)
        cov_full = _covariance(fk, opts.loss, state, data, int(mask.sum()), scale_by_chi2=True)
        cov12 = cov_full[:12, :12]
        std = _std_report(cov12, np.diag(cov_full[12:17, 12:17]))

    sd_t = np.array(std["T_base_cam"]["translation_mm"])
    sd_r = np.array(std["T_base_cam"]["rotation_deg"])
    if not (np.all(np.isfinite(cov12)) and sd_t.max() < opts.max_std_mm and sd_r.max() < opts.max_std_deg):
        raise CalibrationError(
            f"degenerate poses: camera pose uncertainty {sd_t.max():.1f} mm / {sd_r.max():.2f}° is too large; "
            "record more samples spread over the view with varied wrist tilt and rotation")
    T_bc = make_transform(np.asarray(state["R_c"]), np.asarray(state["t_c"]))
    T_em = make_transform(np.asarray(state["R_m"]), np.asarray(state["t_m"]))
    if not (np.all(np.isfinite(T_bc)) and np.all(np.isfinite(T_em))):
        raise CalibrationError("the refinement diverged (non-finite result); check the samples")
    rms_all = float(np.sqrt(np.mean(rms[mask] ** 2)))
    return CalibrationResult(T_bc, T_em, np.asarray(state["off"], float), rms, rms_all, mask,
                             [nm for nm, k in zip(samples.names, mask) if not k], std, cov12, init_name,
                             list(samples.names))


def reprojection_rms(samples: CalibrationSamples, fk: FkFn, T_base_cam: np.ndarray, T_ee_marker: np.ndarray) -> np.ndarray:
    """Per-sample RMS corner error (N,) px of a given calibration, FK taken as exact."""
    with jax.enable_x64(True):
        s = samples.only_seen()
        opts = SolveOptions()
        data = _data(s, opts, np.ones(len(s), bool))
        _, _, px_fn = _compiled(fk, "l2")
        err = np.asarray(px_fn(_state(T_base_cam, T_ee_marker, _padded_size(len(s))), data))[: len(s)] - s.corners
    return np.sqrt(np.mean(np.sum(err**2, -1), -1))


__all__ = ["SolveOptions", "CalibrationResult", "calibrate", "check_pose_diversity", "initial_estimates",
           "predicted_covariance", "reprojection_rms"]
