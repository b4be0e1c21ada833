"""Is a planned 2D grasp on the TRUE peduncle? The check of simulated picks against synthetic truth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vinejax import polyline
from vinejax.features import Grasp2D, TrussFeatures


def project_on_polyline(poly: np.ndarray, p: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Nearest point of a polyline to ``p``.

    Args:
        poly: ``(K, 2)`` px, K ≥ 2.
        p: ``(2,)`` px.

    Returns:
        ``(distance px, arc length px at the foot, unit tangent (2,) there)``.
    """
    pr = polyline.project(poly, p)
    return float(pr.distance[0]), float(pr.s[0]), pr.tangent[0]


@dataclass
class TruthCheck:
    """Result of :func:`check_grasp_on_truth` (distances in mm)."""

    ok: bool
    reason: str
    off_stem_mm: float = float("nan")
    junction_clearance_mm: float = float("nan")
    angle_err_deg: float = float("nan")
    tolerances: dict[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "reason": self.reason, "tolerances": self.tolerances,
                **{k: (None if not math.isfinite(v) else round(v, 3))
                   for k, v in (("off_stem_mm", self.off_stem_mm),
                                ("junction_clearance_mm", self.junction_clearance_mm),
                                ("angle_err_deg", self.angle_err_deg))}}


#: Largest angle between the closing direction and the true stem normal that still closes the
#: fingers across the stem (the grasp core tilts its approach by up to 45 deg to clear obstacles).
ANGLE_TOL_DEG = 45.0


def check_grasp_on_truth(grasp: Grasp2D, truth: TrussFeatures, *, stem_tol_mm: float = 3.0,
                         junction_clear_mm: float = 4.0, angle_tol_deg: float = ANGLE_TOL_DEG) -> TruthCheck:
    """Does a 2D grasp lie on the true peduncle, between two true junctions, closing across it?

    Args:
        grasp: the planned grasp (pixels; ``angle`` = closing direction, rad).
        truth: the synthetic truth (peduncle polyline and junctions, px; ``px_per_mm``).
        stem_tol_mm: largest distance of the grasp centre from the true peduncle.
        junction_clear_mm: smallest arc-length distance from every true junction (half a finger).
        angle_tol_deg: largest deviation of the closing direction from the stem's normal.
    """
    tols = {"stem_tol_mm": stem_tol_mm, "junction_clear_mm": junction_clear_mm, "angle_tol_deg": angle_tol_deg}
    if not grasp.found:
        return TruthCheck(False, "no grasp", tolerances=tols)
    ppm = float(truth.px_per_mm)
    poly = np.asarray(truth.peduncle, float)
    junc = np.asarray(truth.junctions, float)
    if len(poly) < 2 or len(junc) < 2:
        return TruthCheck(False, "truth has fewer than two junctions", tolerances=tols)
    dist, s, tangent = project_on_polyline(poly, np.asarray(grasp.xy, float))
    s_j = np.sort(polyline.project(poly, junc).s)
    clear = float(np.min(np.abs(s_j - s))) / ppm
    closing = np.array([math.cos(grasp.angle), math.sin(grasp.angle)])
    # angle between the closing direction and the stem normal = asin|closing · tangent|
    err = math.degrees(math.asin(min(1.0, abs(float(closing @ tangent)))))
    out = TruthCheck(True, "", dist / ppm, clear, err, tols)
    if dist / ppm > stem_tol_mm:
        out.ok, out.reason = False, f"grasp {dist / ppm:.1f} mm off the true peduncle"
    elif not (s_j[0] < s < s_j[-1]):
        out.ok, out.reason = False, "grasp not between two true junctions"
    elif clear < junction_clear_mm:
        out.ok, out.reason = False, f"grasp {clear:.1f} mm from a true junction"
    elif err > angle_tol_deg:
        out.ok, out.reason = False, f"closing direction {err:.0f} deg off the stem normal"
    return out
