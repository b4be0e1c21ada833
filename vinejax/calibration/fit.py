"""One robust solve of the calibration model on chosen samples and parameters, with outlier rejection and
the covariance of its result (NumPy driver around :mod:`vinejax.calibration.model`).

A robust solve is written as a generator of *solve requests* (:data:`Steps`): it yields
``(state, problem)`` where it needs a Levenberg–Marquardt solve and is sent the solved state back.
:func:`drive` answers the requests one at a time; a driver of many calibrations answers the
pending requests of all of them with one batched solve (``calibrate_many``), so the
host logic (outlier rounds, model-mismatch refits) is written once for both."""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import TypeVar

import jax_dataclasses as jdc
import numpy as np

from vinejax.calibration.camera import PinholeCamera
from vinejax.calibration.fk import FkFn
from vinejax.calibration.lie import matrix_to_rotvec
from vinejax.calibration.model import (
    N_GLOBAL,
    Problem,
    State,
    compiled,
    field_index,
    information,
    pose_jacobians,
)
from vinejax.calibration.samples import CalibrationSamples

R = TypeVar("R")
#: A generator that yields LM solve requests ``(state, problem)``, is sent each solved State, and
#: returns its result (R).
Steps = Generator[tuple[State, Problem], State, R]

#: Encoder offsets that are observable from the marker alone: waist is one with the camera's yaw,
#: wrist_rotate one with the marker mount; only shoulder, elbow and wrist_angle are estimated.
OBSERVABLE_OFFSETS = (0.0, 1.0, 1.0, 1.0, 0.0)


def padded_size(n: int) -> int:
    """Padded number of samples (a power of two ≥ 16), so the compiled solver is reused across N."""
    return max(16, 1 << (n - 1).bit_length())


def free_mask(*fields: str) -> np.ndarray:
    """(N_GLOBAL,) 0/1: the two poses always, plus the named Tangent fields (offsets: observable ones only)."""
    free = np.zeros(N_GLOBAL)
    for name in ("cam", "marker", *fields):
        free[field_index(name)] = OBSERVABLE_OFFSETS if name == "offsets" else 1.0
    return free


def problem(samples: CalibrationSamples, mask: np.ndarray, free: np.ndarray, *, pixel_sigma_px: float,
            joint_sigma_rad: float, offset_sigma_rad: float, loss_scale_px: float) -> Problem:
    """The padded :class:`Problem` of the samples (mask (N,) bool: samples used)."""
    n = len(samples)
    m = padded_size(n)
    joints, corners, msk = np.zeros((m, 5)), np.zeros((m, 4, 2)), np.zeros(m)
    joints[:n], corners[:n], msk[:n] = samples.joints, samples.corners, mask
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731  (NumPy leaves: no eager JAX work)
    return Problem(f(joints), f(corners), f(msk), f(samples.marker.object_points()), f(pixel_sigma_px),
                   f(max(joint_sigma_rad, 1e-12)), f(offset_sigma_rad), f(float(joint_sigma_rad > 0)),
                   f(8.0 * (loss_scale_px / pixel_sigma_px) ** 2), f(free))


def initial_state(samples: CalibrationSamples, T_base_cam: np.ndarray, T_link_marker: np.ndarray) -> State:
    return State.create(T_base_cam, T_link_marker, PinholeCamera.from_intrinsics(samples.intrinsics),
                        padded_size(len(samples)))


@dataclass
class Fit:
    """A converged solve.

    Attributes:
        state: the estimate.  problem: what it was solved on (its mask = the inliers).
        inliers: (N,) bool.  rms_px: (N,) RMS corner error per sample, px (all samples).
        chi2: whitened χ² over the inliers (corners + priors).  dof: 8 × inliers − free global parameters.
        too_few: outlier rejection left fewer than ``min_samples``.
    """

    state: State
    problem: Problem
    inliers: np.ndarray
    rms_px: np.ndarray
    chi2: float
    dof: int
    too_few: bool = False

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / max(self.dof, 1)


def drive(steps: Steps[R], solve: Callable[[State, Problem], State]) -> R:
    """Run ``steps`` to its end, answering each solve request with ``solve(state, problem)``."""
    try:
        request = next(steps)
        while True:
            request = steps.send(solve(*request))
    except StopIteration as done:
        return done.value


def fit(state: State, samples: CalibrationSamples, fk: FkFn, loss: str, mk_problem, mask: np.ndarray, *,
        reject: bool, outlier_chi2: float, outlier_median_k: float, outlier_min_px: float,
        min_samples: int) -> Steps[Fit]:
    """LM, then drop samples far above the others and solve again, until none is dropped (a
    generator of solve requests, see :data:`Steps`; its result is the :class:`Fit`).

    A sample is an outlier if its whitened χ² (corners + joint corrections) is above both
    ``outlier_chi2`` and ``outlier_median_k`` × the median, and either its RMS is ≥ ``outlier_min_px``
    or its joint corrections alone have a χ² above ``outlier_chi2``.
    ``mk_problem(mask)`` builds the Problem for a sample mask (N,) bool.
    """
    n = len(samples)
    _, _, px_fn, res_fn, _ = compiled(fk, loss)
    p = mk_problem(mask)
    too_few = False
    for _ in range(6):
        state = yield state, p
        r_px, r_dq, r_off = (np.asarray(b) for b in res_fn(state, p))
        err = np.asarray(px_fn(state, p))[:n] - samples.corners
        rms = np.sqrt(np.mean(np.sum(err**2, -1), -1))
        if not reject:
            break
        chi2_dq = np.sum(r_dq**2, axis=1)[:n]
        chi2 = np.sum(r_px**2, axis=(1, 2))[:n] + chi2_dq
        limit = max(outlier_chi2, outlier_median_k * float(np.median(chi2[mask])))
        # a joint reading far off can hide in its own joint correction instead of the corners
        bad = mask & (chi2 > limit) & ((rms > outlier_min_px) | (chi2_dq > outlier_chi2))
        if not bad.any():
            break
        if (mask & ~bad).sum() < min_samples:
            too_few = True
            break
        mask = mask & ~bad
        p = mk_problem(mask)
        # restart the joint corrections of the rejected samples (they no longer enter the cost)
        state = jdc.replace(state, joint_corrections=state.joint_corrections * p.mask[:, None])
        r_px, r_dq, r_off = (np.asarray(b) for b in res_fn(state, p))
    chi2_total = float(np.sum(r_px**2) + np.sum(r_dq**2) + np.sum(r_off**2))
    n_free = int(np.sum(np.asarray(p.free)))
    return Fit(state, p, mask, rms, chi2_total, 8 * int(mask.sum()) - n_free, too_few)


def tangent_covariance(f: Fit, fk: FkFn, loss: str) -> np.ndarray:
    """Covariance (G, G) of the global parameters at the fit (joint corrections marginalised), under the
    assumed noise; zero rows and columns for fixed parameters.

    Raises np.linalg.LinAlgError when the information matrix is singular.
    """
    H, pmask = information(f.state, f.problem, fk, loss)
    cov_a = np.linalg.inv(H[np.ix_(pmask, pmask)] + 1e-12 * np.eye(int(pmask.sum())))
    cov = np.zeros_like(H)
    cov[np.ix_(pmask, pmask)] = cov_a
    return cov


def pose_covariance(f: Fit, cov: np.ndarray) -> np.ndarray:
    """(12, 12) covariance of [rot_cam, t_cam (base frame), rot_marker, t_marker (link frame)], rad and m."""
    M_cam, M_mk = pose_jacobians(f.state)
    M = np.zeros((12, 12))
    M[:6, :6], M[6:, 6:] = M_cam, M_mk
    idx = np.r_[field_index("cam"), field_index("marker")]
    return M @ cov[np.ix_(idx, idx)] @ M.T


def global_covariance(cov: np.ndarray, name: str) -> np.ndarray:
    """Block of one Tangent field of a (G, G) covariance."""
    idx = field_index(name)
    return cov[np.ix_(idx, idx)]


def pose_difference(a: State, b: State) -> np.ndarray:
    """(6,) T_base_cam of b minus a: [rotation left-increment rad (base frame), translation m]."""
    Ra, Rb = np.asarray(a.T_base_cam.rotation().as_matrix()), np.asarray(b.T_base_cam.rotation().as_matrix())
    return np.r_[matrix_to_rotvec(Rb @ Ra.T), np.asarray(b.T_base_cam.translation() - a.T_base_cam.translation())]

