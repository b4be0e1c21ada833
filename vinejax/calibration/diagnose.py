"""Model-mismatch tests: does a corrected set-up explain the samples much better than the one given?

For each likely set-up mistake the model is solved again with one correction free, on all samples
(outlier rejection included), starting from the answer:

- ``marker_size``: a scale factor on the marker's side;
- ``focal_length``: factors on fx and fy;
- ``principal_point``: a shift of cx, cy (px);
- ``joint_offsets``: shoulder / elbow / wrist_angle encoder zero offsets.

A correction is *significant* when the χ² it removes, divided by the corrected fit's reduced χ²
(so noise larger than assumed does not count), exceeds the χ²_k quantile at p = 1e-6 (k = its
number of parameters). It *matters* when it also moves T_base_cam by more than 3 of the answer's
reported standard deviations, or when it keeps samples the answer had rejected as outliers (a
systematic error is not an outlier).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2 as chi2_dist

from vinejax.calibration.checks import ARM_JOINTS
from vinejax.calibration.fit import Fit, Steps, global_covariance, pose_difference, tangent_covariance
from vinejax.calibration.fk import FkFn
from vinejax.calibration.samples import CalibrationSamples

#: The corrections tried, by cause: the Tangent field each one frees.
CAUSES = {"marker_size": "marker_scale", "focal_length": "focal", "principal_point": "principal",
          "joint_offsets": "offsets"}
#: p-value of the significance test.
P_VALUE = 1e-6
#: A correction that moves T_base_cam by more than this many reported σ matters.
IMPACT_SIGMA = 3.0

#: refit(start_fit, extra_fields, mask (N,) bool, reject) -> the solve requests of a Fit
Refit = Callable[[Fit, tuple, np.ndarray, bool], Steps[Fit]]


@dataclass
class Finding:
    """Outcome of one correction.

    Attributes:
        cause: a key of :data:`CAUSES`.
        chi2_drop: χ² removed by the correction / max(1, its reduced χ²).
        threshold: χ²_k at p = 1e-6.
        impact_sigma: max over the 6 T_base_cam components of |change| / reported σ.
        kept: samples the answer rejected as outliers that the corrected fit keeps.
        estimate: the corrected values and their standard deviations.
        message: one sentence naming the cause and the fix.
    """

    cause: str
    chi2_drop: float
    threshold: float
    impact_sigma: float
    kept: list[str] = field(default_factory=list)
    estimate: dict = field(default_factory=dict)
    message: str = ""

    @property
    def significant(self) -> bool:
        return self.chi2_drop > self.threshold

    @property
    def matters(self) -> bool:
        return self.significant and (self.impact_sigma > IMPACT_SIGMA or bool(self.kept))

    def to_json(self) -> dict:
        return {"cause": self.cause, "chi2_drop": round(self.chi2_drop, 2), "threshold": round(self.threshold, 2),
                "impact_sigma": round(self.impact_sigma, 2) if np.isfinite(self.impact_sigma) else None,
                "kept": self.kept, "estimate": self.estimate, "significant": self.significant,
                "matters": self.matters}


def _describe(cause: str, f: Fit, cov: np.ndarray, samples: CalibrationSamples, kept: list[str]) -> tuple[dict, str]:
    s = f.state
    intr = samples.intrinsics
    if cause == "marker_size":
        k = float(np.exp(s.log_marker_scale))
        size, sd = samples.marker.size_m * k * 1e3, samples.marker.size_m * k * 1e3 * float(np.sqrt(cov[0, 0]))
        est = {"marker_size_mm": round(size, 2), "std_mm": round(sd, 2)}
        msg = (f"wrong marker size: the corners fit a {size:.1f} ± {sd:.1f} mm marker, not the "
               f"{samples.marker.size_m * 1e3:.1f} mm given; measure the black square's side and fix marker.size_m")
    elif cause == "focal_length":
        fx, fy = float(s.camera.fx), float(s.camera.fy)
        sdx, sdy = fx * float(np.sqrt(cov[0, 0])), fy * float(np.sqrt(cov[1, 1]))
        est = {"fx": round(fx, 1), "fy": round(fy, 1), "std_fx": round(sdx, 1), "std_fy": round(sdy, 1)}
        msg = (f"wrong intrinsics: the corners fit fx, fy = {fx:.0f} ± {sdx:.0f}, {fy:.0f} ± {sdy:.0f} px, not the "
               f"{intr.fx:.0f}, {intr.fy:.0f} px given; use the camera's own intrinsics at this resolution")
    elif cause == "principal_point":
        cx, cy = float(s.camera.cx), float(s.camera.cy)
        sdx, sdy = float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))
        est = {"cx": round(cx, 1), "cy": round(cy, 1), "std_cx": round(sdx, 1), "std_cy": round(sdy, 1)}
        msg = (f"wrong intrinsics: the corners fit a principal point cx, cy = {cx:.0f} ± {sdx:.0f}, {cy:.0f} ± "
               f"{sdy:.0f} px, not the {intr.cx:.0f}, {intr.cy:.0f} px given; use the camera's own intrinsics")
    else:
        off = np.degrees(np.asarray(s.joint_offsets))
        sd = np.degrees(np.sqrt(np.clip(np.diag(cov), 0, None)))
        est = {f"{n}_deg": round(float(v), 2) for n, v in zip(ARM_JOINTS, off) if v != 0}
        est.update({f"std_{n}_deg": round(float(d), 2) for n, d, v in zip(ARM_JOINTS, sd, off) if v != 0})
        big = ", ".join(f"{n} {v:+.1f}°" for n, v in zip(ARM_JOINTS, off) if abs(v) >= 0.1) or "below 0.1°"
        msg = (f"encoder zero offsets: a fit with joint offsets ({big}) explains the samples"
               + (f" and keeps {', '.join(kept)} that looked like outliers" if kept else "")
               + "; re-run with --joint-offsets (SolveOptions(estimate_joint_offsets=True)) or re-home the servos")
    return est, msg


def diagnose(base: Fit, base_sigma: np.ndarray, samples: CalibrationSamples, fk: FkFn, loss: str,
             refit: Refit, causes: tuple[str, ...]) -> Steps[list[Finding]]:
    """Try each correction in ``causes``; findings sorted by chi2_drop, largest first (a generator
    of solve requests, :data:`vinejax.calibration.fit.Steps`).

    Args:
        base: the answer's fit.  base_sigma: (6,) its reported std of T_base_cam [rot rad, t m].
        refit: solves again from a fit with extra Tangent fields free on a sample mask.
    """
    names = samples.names
    everyone = np.ones(len(samples), bool)
    out = []
    for cause in causes:
        ext = yield from refit(base, (CAUSES[cause],), everyone, True)
        if ext.too_few:
            continue
        same = np.array_equal(ext.inliers, base.inliers)
        ref = base if same and not base.too_few else (yield from refit(base, (), ext.inliers, False))
        k = len(np.flatnonzero(np.asarray(ext.problem.free) - np.asarray(ref.problem.free)))
        drop = (ref.chi2 - ext.chi2) / max(1.0, ext.reduced_chi2)
        impact = (float(np.max(np.abs(pose_difference(base.state, ext.state)) / base_sigma))
                  if not base.too_few else np.inf)
        kept = [n for n, a, b in zip(names, base.inliers, ext.inliers) if b and not a]
        try:
            cov = global_covariance(tangent_covariance(ext, fk, loss), CAUSES[cause]) * max(1.0, ext.reduced_chi2)
        except np.linalg.LinAlgError:
            continue
        est, msg = _describe(cause, ext, cov, samples, kept)
        out.append(Finding(cause, float(drop), float(chi2_dist.isf(P_VALUE, max(k, 1))), impact, kept, est, msg))
    return sorted(out, key=lambda f: -f.chi2_drop)
