"""Eye-on-base calibration: input checks, closed-form start, robust refinement, honest uncertainty and
model-mismatch tests.

Unknowns: ``T_base_cam``, ``T_ee_marker``, optional encoder zero offsets (5,) with a Gaussian prior,
and per-sample joint errors δq (5,) with a prior of one encoder tick (the maximum-likelihood
estimate under encoder noise; a refinement that takes FK as exact can end worse than a closed form
when the arm has pose errors). The model and its solver are in :mod:`vinejax.calibration.model`.

The covariance of the pose parameters is the block of (JᵀWJ)⁻¹ at the optimum, scaled by the
reduced χ² when the fit is worse than the assumed pixel noise; repeated poses are counted once.
The solve runs in float64 (a local ``jax.enable_x64`` context; nothing global is changed).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np

from vinejax import devices as devs
from vinejax.calibration import checks
from vinejax.calibration.diagnose import CAUSES, Finding, diagnose
from vinejax.calibration.fit import (
    Fit,
    Steps,
    drive,
    fit,
    free_mask,
    global_covariance,
    initial_state,
    padded_size,
    pose_covariance,
    problem,
    tangent_covariance,
)
from vinejax.calibration.fk import FkFn
from vinejax.calibration.handeye import all_closed_form
from vinejax.calibration.marker import marker_pose_pnp
from vinejax.calibration.model import compiled, levenberg_marquardt, levenberg_marquardt_many
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import Intrinsics
from vinejax.errors import CalibrationError, InputError

TICK_RAD = checks.TICK_RAD
#: Prior σ (rad) of the encoder offsets while testing whether offsets explain the samples (barely a prior).
_DIAGNOSTIC_OFFSET_SIGMA = 0.5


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
        reject_outliers: drop samples whose χ² is far above the rest, and re-solve.
        outlier_chi2: a sample is an outlier if its whitened χ² (8 corner coordinates + joint priors)
            exceeds this (χ²₈ at p = 1e-4 is 31.8) ...
        outlier_median_k: ... and k × the median χ² (adapts to noise larger than assumed) ...
        outlier_min_px: ... and its RMS corner error is at least this, px.
        min_samples: fewest usable samples accepted.
        iterations: LM iterations per solve.
        max_std_mm, max_std_deg: larger standard deviations of T_base_cam are refused.
        merge_repeats: count samples that repeat a pose (joints within 2 ticks, corners within 1 px) once.
        diagnose: run the model-mismatch tests (:mod:`vinejax.calibration.diagnose`).
        on_mismatch: "refuse" (raise CalibrationError naming the cause) or "warn" (return the answer
            with the cause in ``warnings``) when a set-up mistake would move T_base_cam beyond 3σ.
        warn_chi2: reduced χ² above which an unexplained misfit is reported as a warning.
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
    merge_repeats: bool = True
    diagnose: bool = True
    on_mismatch: str = "refuse"
    warn_chi2: float = 4.0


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
            "T_ee_marker": {...}, "joint_offsets_deg": (5,)} (base / link axes), at the observed
            corner noise (``noise_scale`` × the assumed σ when the fit is worse than assumed), and
            × ``mismatch_scale`` for an accepted set-up mismatch.
        covariance: (12, 12) of [rot_cam (rad), t_cam (m), rot_marker (rad), t_marker (m)].
        initial: name of the closed-form estimate the refinement started from.
        names: sample names (after merging repeats).
        reduced_chi2: χ² per degree of freedom of the fit under the assumed pixel noise.
        noise_scale: sqrt(max(1, reduced_chi2)), the factor on the assumed corner noise σ.
        mismatch_scale: 1, or for a set-up mismatch accepted with ``on_mismatch="warn"`` the largest
            shift of T_base_cam a correction that matters makes, in σ at the observed noise: the
            factor on ``std`` and √ of that on ``covariance``, so every component's σ covers the
            shift the mistake would cause.
        repeats: {kept sample: [samples merged into it because they repeat its pose]}.
        findings: outcome of each model-mismatch test (see :class:`~vinejax.calibration.diagnose.Finding`).
        warnings: one line per problem found that did not stop the calibration.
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
    reduced_chi2: float = 1.0
    noise_scale: float = 1.0
    mismatch_scale: float = 1.0
    repeats: dict = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


class _Solver:
    """Problems and fits of one calibration (one set of samples, options and FK)."""

    def __init__(self, samples: CalibrationSamples, fk: FkFn, opts: SolveOptions):
        self.samples, self.fk, self.opts = samples, fk, opts
        self.fields = ("offsets",) if opts.estimate_joint_offsets else ()

    def problem(self, mask: np.ndarray, fields: tuple = ()):
        o = self.opts
        fields = self.fields + tuple(f for f in fields if f not in self.fields)
        offset_sigma = o.joint_offset_sigma_rad if "offsets" in self.fields else _DIAGNOSTIC_OFFSET_SIGMA
        return problem(self.samples, mask, free_mask(*fields), pixel_sigma_px=o.pixel_sigma_px,
                       joint_sigma_rad=o.joint_sigma_rad, offset_sigma_rad=offset_sigma,
                       loss_scale_px=o.loss_scale_px)

    def fit(self, state, mask: np.ndarray, fields: tuple = (), reject: bool | None = None) -> Steps[Fit]:
        o = self.opts
        return fit(state, self.samples, self.fk, o.loss, lambda m: self.problem(m, fields), mask,
                   reject=o.reject_outliers if reject is None else reject,
                   outlier_chi2=o.outlier_chi2, outlier_median_k=o.outlier_median_k,
                   outlier_min_px=o.outlier_min_px, min_samples=o.min_samples)

    def refit(self, start: Fit, fields: tuple, mask: np.ndarray, reject: bool) -> Steps[Fit]:
        return self.fit(start.state, mask, fields, reject and self.opts.reject_outliers)


def _rescaled_covariance(f: Fit, fk: FkFn, loss: str, noise: float) -> np.ndarray:
    """Covariance (G, G) at the fit with the corner noise σ multiplied by ``noise``."""
    p = jdc.replace(f.problem, pixel_sigma=f.problem.pixel_sigma * noise)
    return tangent_covariance(dataclasses.replace(f, problem=p), fk, loss)


def _std_report(cov12: np.ndarray, cov_off: np.ndarray) -> dict:
    sd = np.sqrt(np.clip(np.diag(cov12), 0, None))
    return {"T_base_cam": {"rotation_deg": np.degrees(sd[0:3]).tolist(), "translation_mm": (sd[3:6] * 1e3).tolist()},
            "T_ee_marker": {"rotation_deg": np.degrees(sd[6:9]).tolist(), "translation_mm": (sd[9:12] * 1e3).tolist()},
            "joint_offsets_deg": np.degrees(np.sqrt(np.clip(cov_off, 0, None))).tolist()}


def initial_estimates(samples: CalibrationSamples, T_base_ee: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Closed-form OpenCV estimates (every method that succeeds) from per-sample PnP."""
    T_cm = np.array([marker_pose_pnp(c, samples.intrinsics, samples.marker).T_cam_marker for c in samples.corners])
    return all_closed_form(T_base_ee, T_cm)


def _check_input(samples: CalibrationSamples, opts: SolveOptions, joint_limits) -> tuple[CalibrationSamples, dict]:
    if opts.loss not in ("cauchy", "huber", "l2"):
        raise CalibrationError(f"unknown loss {opts.loss!r} (cauchy, huber, l2)")
    if opts.on_mismatch not in ("refuse", "warn"):
        raise CalibrationError(f"unknown on_mismatch {opts.on_mismatch!r} (refuse, warn)")
    if len(samples) == 0 or not samples.seen.any():
        raise CalibrationError("the marker was never seen in the samples; check the marker id/dictionary "
                               "and that the marker faces the camera")
    samples = samples.only_seen()
    lower, upper = joint_limits if joint_limits is not None else (np.full(5, -np.pi), np.full(5, np.pi))
    checks.check_joint_units(samples, lower, upper)
    checks.check_corners(samples)
    repeats: dict = {}
    if opts.merge_repeats:
        samples, repeats = checks.merge_repeats(samples)
    if len(samples) < opts.min_samples:
        again = f" ({sum(map(len, repeats.values()))} more repeat a pose and count once)" if repeats else ""
        raise CalibrationError(f"only {len(samples)} distinct samples with the marker seen{again}; record at least "
                               f"{opts.min_samples} (15 or more recommended)")
    return samples, repeats


def _start(solver: _Solver, T_be: np.ndarray, initial) -> tuple[str, object]:
    samples = solver.samples
    if initial is not None:
        starts = {"given": (np.asarray(initial[0], float), np.asarray(initial[1], float))}
    else:
        starts = initial_estimates(samples, T_be)
        if not starts:
            raise CalibrationError("every closed-form hand-eye estimate failed; the poses are degenerate")
    cost_fn = compiled(solver.fk, solver.opts.loss)[1]
    p = solver.problem(np.ones(len(samples), bool))
    states = {k: initial_state(samples, *v) for k, v in starts.items()}
    costs = {k: float(cost_fn(s, p)) for k, s in states.items()}
    costs = {k: c for k, c in costs.items() if np.isfinite(c)}
    if not costs:
        raise CalibrationError("no usable initial estimate (non-finite reprojection); check intrinsics and joints")
    name = min(costs, key=lambda k: costs[k])
    return name, states[name]


def _misfit(f: Fit, opts: SolveOptions) -> str:
    rms = float(np.sqrt(np.mean(f.rms_px[f.inliers] ** 2)))
    return f"reprojection RMS {rms:.2f} px against the assumed {opts.pixel_sigma_px:.2f} px corner noise " \
           f"(χ²/dof {f.reduced_chi2:.1f})"


def calibrate(samples: CalibrationSamples, fk: FkFn, opts: SolveOptions | None = None, *,
              initial: tuple[np.ndarray, np.ndarray] | None = None,
              joint_limits: tuple[np.ndarray, np.ndarray] | None = None) -> CalibrationResult:
    """Eye-on-base calibration: checks, closed-form start, robust refinement, mismatch tests.

    Args:
        samples: measured joints + marker corners (samples without a detection are skipped).
        fk: q (..., 5) rad → T_base_markerlink (..., 4, 4) m (the URDF chain to ``ar_tag_link``).
        opts: solver settings.
        initial: optional (T_base_cam, T_ee_marker) start instead of the closed-form estimates.
        joint_limits: (lower, upper) (5,) rad the readings must lie in (default ±π).
    Returns:
        CalibrationResult (indices, residuals and names refer to the distinct samples in which the
        marker was seen).
    Raises:
        CalibrationError: naming what is wrong: marker never seen, too few samples, joints outside
            their limits (degrees?), mirrored corners, degenerate poses, a set-up mistake found by
            the mismatch tests, or an answer too uncertain to use.
    """
    opts = opts or SolveOptions()
    with jax.enable_x64(True):
        return drive(_calibrate(samples, fk, opts, initial, joint_limits),
                     lambda s, p: levenberg_marquardt(s, p, fk, opts.loss, opts.iterations))


def _calibrate(samples: CalibrationSamples, fk: FkFn, opts: SolveOptions, initial,
               joint_limits) -> Steps[CalibrationResult]:
    """:func:`calibrate` as a generator of LM solve requests (:data:`~vinejax.calibration.fit.Steps`),
    run in float64 (the driver enables it: a generator suspended inside the context would leave it
    to the wrong caller)."""
    samples, repeats = _check_input(samples, opts, joint_limits)
    n = len(samples)
    warnings: list[str] = []
    if repeats:
        k = sum(map(len, repeats.values()))
        kept, same = next(iter(repeats.items()))
        warnings.append(f"{k} samples repeat an earlier pose (joints within 2 encoder ticks, corners within 1 px) "
                        f"and were counted once, leaving {n} distinct poses (e.g. {same[0]} = {kept})")
    q_pad = np.zeros((padded_size(n), 5))
    q_pad[:n] = samples.joints
    T_be = np.asarray(_compiled_fk(fk)(jnp.asarray(q_pad, jnp.float64)), float)[:n]
    checks.check_pose_diversity(T_be)
    solver = _Solver(samples, fk, opts)
    init_name, state = _start(solver, T_be, initial)
    base = yield from solver.fit(state, np.ones(n, bool))
    try:
        cov = tangent_covariance(base, fk, opts.loss)
    except np.linalg.LinAlgError:
        raise CalibrationError("the poses do not determine the camera pose (singular problem); "
                               "record more varied poses") from None
    noise = float(np.sqrt(max(1.0, base.reduced_chi2)))
    cov12_assumed = pose_covariance(base, cov)
    if noise > 1.0:
        # the corners are noisier than assumed: their weight drops, the encoder prior stays
        cov = _rescaled_covariance(base, fk, opts.loss, noise)
    cov12 = pose_covariance(base, cov)
    sigma6 = np.sqrt(np.clip(np.diag(cov12)[:6], 1e-30, None))
    causes = tuple(c for c in CAUSES if not (c == "joint_offsets" and opts.estimate_joint_offsets))
    findings = ((yield from diagnose(base, sigma6, samples, fk, opts.loss, solver.refit, causes))
                if opts.diagnose else [])
    cov_off = np.diag(global_covariance(cov, "offsets"))
    std = _std_report(cov12, cov_off)
    T_bc = np.asarray(base.state.T_base_cam.as_matrix(), float)
    T_em = np.asarray(base.state.T_link_marker.as_matrix(), float)
    offsets = np.asarray(base.state.joint_offsets, float)

    matters = [f for f in findings if f.matters]
    if matters:
        best = matters[0]
        also = [f.cause.replace("_", " ") for f in matters[1:] if f.chi2_drop > 0.8 * best.chi2_drop]
        text = (f"set-up mismatch ({_misfit(base, opts)}): {best.message}"
                + (f" (the {', '.join(also)} would explain it almost as well)" if also else ""))
        if opts.on_mismatch == "refuse" or base.too_few:
            raise CalibrationError(text)
        warnings.append(text)
    if base.too_few:
        raise CalibrationError(f"fewer than {opts.min_samples} samples agree with each other ({_misfit(base, opts)}); "
                               "check that the arm settles before each frame and that the marker is rigidly mounted")
    sd_t = np.array(std["T_base_cam"]["translation_mm"])
    sd_r = np.array(std["T_base_cam"]["rotation_deg"])
    if not (np.all(np.isfinite(cov12)) and sd_t.max() < opts.max_std_mm and sd_r.max() < opts.max_std_deg):
        sd_a = np.sqrt(np.clip(np.diag(cov12_assumed), 0, None))
        if sd_a[3:6].max() * 1e3 < opts.max_std_mm and np.degrees(sd_a[:3].max()) < opts.max_std_deg:
            raise CalibrationError(
                f"the model does not fit the samples ({_misfit(base, opts)}), so the camera pose is uncertain by "
                f"{sd_t.max():.1f} mm / {sd_r.max():.2f}°; check the marker size, the intrinsics, the joint "
                "readings and that the marker is flat and rigidly mounted")
        raise CalibrationError(
            f"degenerate poses: camera pose uncertainty {sd_t.max():.1f} mm / {sd_r.max():.2f}° is too large "
            "even at the assumed noise; record more samples spread over the view with varied wrist tilt and rotation")
    if not (np.all(np.isfinite(T_bc)) and np.all(np.isfinite(T_em))):
        raise CalibrationError("the refinement diverged (non-finite result); check the samples")
    if base.reduced_chi2 > opts.warn_chi2 and not matters:
        warnings.append(f"{_misfit(base, opts)}: the standard deviations are scaled by {noise:.1f}; if the corners "
                        "are sharp, check the marker's flatness and mount and the arm's URDF")
    widen = 1.0
    if matters:   # accepted: the σ so far is statistical only; the mistake shifts the answer more
        widen = max([1.0] + [f.impact_sigma for f in matters if np.isfinite(f.impact_sigma)])
        cov12 = cov12 * widen**2
        std = _std_report(cov12, cov_off * widen**2)
        if widen > 1.0:
            warnings.append(f"the standard deviations are widened ×{widen:.1f}: the {best.cause.replace('_', ' ')} "
                            "correction moves T_base_cam by that many σ, and the mismatch was accepted")
    mask = base.inliers
    rms_all = float(np.sqrt(np.mean(base.rms_px[mask] ** 2)))
    return CalibrationResult(T_bc, T_em, offsets, base.rms_px, rms_all, mask,
                             [nm for nm, k in zip(samples.names, mask) if not k], std, cov12, init_name,
                             list(samples.names), base.reduced_chi2, noise, widen, repeats, findings, warnings)


def calibrate_many(setups: Sequence[CalibrationSamples], fk: FkFn, opts: SolveOptions | None = None, *,
                   initials: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None,
                   joint_limits: tuple[np.ndarray, np.ndarray] | None = None,
                   devices: devs.Devices = None) -> list[CalibrationResult | CalibrationError]:
    """:func:`calibrate` of K independent set-ups (a sweep over simulated rigs, a re-evaluation of
    many recorded sessions) with their Levenberg–Marquardt solves batched: every round, the pending
    solve of every set-up still running (first fit, outlier re-solves, the mismatch tests' refits)
    goes into one ``vmap``-ed solve per padded sample count, split over ``devices`` (default: every
    local device; see :func:`vinejax.devices.batch_mesh`). On a single CPU device the solves run one
    after another instead (a batched solve waits for its slowest set-up; slower there). Each
    set-up runs exactly :func:`calibrate`'s steps, so its result is :func:`calibrate`'s (to the
    solver's convergence tolerance, ~1e-9 m, where a batched solve's rounding moves a stopping step).

    Args:
        setups: K sample sets (each as :func:`calibrate` takes it).
        initials: optional per-set-up (T_base_cam, T_ee_marker) starts (None entries: closed forms).
        opts, fk, joint_limits: as :func:`calibrate`, shared by every set-up.
    Returns:
        K entries in order: the set-up's CalibrationResult, or the CalibrationError :func:`calibrate`
        would raise for it (one bad set-up does not stop the others).
    Raises:
        InputError: ``initials`` not of length K, or a bad ``devices``.
    """
    opts = opts or SolveOptions()
    if initials is not None and len(initials) != len(setups):
        raise InputError(f"initials has {len(initials)} entries for {len(setups)} set-ups")
    mesh = devs.batch_mesh(devices)
    # A vmapped solve runs until its slowest set-up stops (a converged one can take ~20 refused
    # steps before its damping saturates), which on one CPU device costs more than solving the
    # set-ups one after another (each a single compiled loop); on several devices or an
    # accelerator the batched solve wins.
    starts = [None] * len(setups) if initials is None else list(initials)
    if mesh is None and jax.default_backend() == "cpu":
        return [_result_or_error(lambda s=s, i=i: calibrate(s, fk, opts, initial=i, joint_limits=joint_limits))
                for s, i in zip(setups, starts)]
    out: list[CalibrationResult | CalibrationError | None] = [None] * len(setups)
    pending: dict[int, tuple[Steps[CalibrationResult], tuple]] = {}

    def advance(k: int, steps: Steps[CalibrationResult], answer) -> None:
        try:
            pending[k] = (steps, next(steps) if answer is None else steps.send(answer))
        except StopIteration as done:
            out[k] = done.value
            pending.pop(k, None)
        except CalibrationError as e:
            out[k] = e
            pending.pop(k, None)

    with jax.enable_x64(True):
        for k, (samples, start) in enumerate(zip(setups, starts)):
            advance(k, _calibrate(samples, fk, opts, start, joint_limits), None)
        while pending:
            by_size: dict[int, list[int]] = {}
            for k, (_, (_, p)) in pending.items():
                by_size.setdefault(int(np.shape(p.joints)[0]), []).append(k)
            for ks in by_size.values():
                states, problems = _stacked([pending[k][1] for k in ks])
                solved = levenberg_marquardt_many(states, problems, fk, opts.loss, opts.iterations, mesh)
                solved = jax.tree.map(np.asarray, solved)
                for i, k in enumerate(ks):
                    advance(k, pending[k][0], jax.tree.map(lambda a, i=i: jnp.asarray(a[i]), solved))
    return cast(list[CalibrationResult | CalibrationError], out)


def _result_or_error(solve) -> CalibrationResult | CalibrationError:
    """``solve()``'s result, or the CalibrationError it raised."""
    try:
        return solve()
    except CalibrationError as e:
        return e


def _stacked(requests: list[tuple]) -> tuple:
    """(states, problems) of solve requests stacked along a new leading axis (NumPy leaves)."""
    return jax.tree.map(lambda *leaves: np.stack([np.asarray(a) for a in leaves]), *requests)


@functools.lru_cache(maxsize=16)
def _compiled_fk(fk: FkFn):
    return jax.jit(jax.vmap(fk))


def predicted_covariance(joints: np.ndarray, fk: FkFn, intrinsics: Intrinsics, marker: MarkerSpec,
                         T_base_cam: np.ndarray, T_ee_marker: np.ndarray,
                         opts: SolveOptions | None = None) -> np.ndarray:
    """Covariance (12, 12) the calibration would have at these poses if the noise is as assumed in opts.

    Used to plan poses. Args: joints (N, 5) rad; T_base_cam, T_ee_marker (4, 4) a nominal set-up.
    Order of the parameters: rot_cam, t_cam (base frame), rot_marker, t_marker (link frame); rad, m.
    """
    opts = opts or SolveOptions()
    n = len(joints)
    with jax.enable_x64(True):
        s = CalibrationSamples(intrinsics, marker, joints, np.zeros((n, 4, 2)))
        p = _Solver(s, fk, opts).problem(np.ones(n, bool))
        state = initial_state(s, T_base_cam, T_ee_marker)
        p = jdc.replace(p, corners=compiled(fk, opts.loss)[2](state, p))  # exact corners: residuals 0, weights 1
        f = Fit(state, p, np.ones(n, bool), np.zeros(n), 0.0, 1)
        return pose_covariance(f, tangent_covariance(f, fk, opts.loss))


def reprojection_rms(samples: CalibrationSamples, fk: FkFn, T_base_cam: np.ndarray,
                     T_ee_marker: np.ndarray) -> np.ndarray:
    """Per-sample RMS corner error (N,) px of a given calibration, FK taken as exact."""
    with jax.enable_x64(True):
        s = samples.only_seen()
        p = _Solver(s, fk, SolveOptions()).problem(np.ones(len(s), bool))
        px = compiled(fk, "l2")[2](initial_state(s, T_base_cam, T_ee_marker), p)
        err = np.asarray(px)[: len(s)] - s.corners
    return np.sqrt(np.mean(np.sum(err**2, -1), -1))


check_pose_diversity = checks.check_pose_diversity

__all__ = ["SolveOptions", "CalibrationResult", "calibrate", "calibrate_many", "check_pose_diversity",
           "initial_estimates", "predicted_covariance", "reprojection_rms"]
