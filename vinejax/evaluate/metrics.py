"""The paper's detection metrics: one-to-one matching, TP / FP / FN, TPR, FDR, errors in mm.

Predictions are matched to labels by an optimal assignment (Hungarian method, SciPy's
``linear_sum_assignment``): among all one-to-one pairings whose distances are within the
threshold, the one with the most pairs and, among those, the smallest total distance. A greedy
nearest-first matching can lose a pair (see the tests); this cannot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from vinejax.errors import InputError
from vinejax.features import TrussFeatures

#: A predicted tomato centre within this distance (mm) of a labelled one can be a true positive.
TOMATO_THRESHOLD_MM = 15.0
#: A predicted junction within this distance (mm) of a labelled one can be a true positive.
JUNCTION_THRESHOLD_MM = 10.0


@dataclass
class Matching:
    """One-to-one matching of predicted to true points.

    Attributes:
        pred_index, truth_index: ``(M,)`` int, matched pairs.
        distance: ``(M,)`` distance of each pair, same unit as the inputs.
        n_pred, n_truth: number of predicted and true points.
    """

    pred_index: np.ndarray
    truth_index: np.ndarray
    distance: np.ndarray
    n_pred: int
    n_truth: int

    @property
    def tp(self) -> int:
        return int(len(self.distance))

    @property
    def fp(self) -> int:
        return self.n_pred - self.tp

    @property
    def fn(self) -> int:
        return self.n_truth - self.tp


def match_points(pred: np.ndarray, truth: np.ndarray, max_distance: float) -> Matching:
    """Optimal one-to-one matching of ``pred`` (P, 2) to ``truth`` (T, 2) within ``max_distance``.

    Maximises the number of pairs with distance ``<= max_distance``, then minimises their total
    distance. Units are whatever the inputs use (px or mm).

    Raises:
        InputError: points not of shape (N, 2), not finite, or a threshold that is not positive.
    """
    p, t = _points(pred, "pred"), _points(truth, "truth")
    if not (math.isfinite(max_distance) and max_distance > 0):
        raise InputError(f"max_distance must be a positive number, got {max_distance}")
    if len(p) == 0 or len(t) == 0:
        empty = np.zeros(0, int)
        return Matching(empty, empty, np.zeros(0), len(p), len(t))
    d = np.linalg.norm(p[:, None, :] - t[None, :, :], axis=-1)
    allowed = d <= max_distance
    # A forbidden pair costs more than any set of allowed pairs, so the assignment first
    # maximises the number of allowed pairs, then minimises their summed distance.
    big = (min(len(p), len(t)) + 1) * (max_distance + 1.0)
    cost = np.where(allowed, d, big)
    rows, cols = linear_sum_assignment(cost)
    keep = allowed[rows, cols]
    return Matching(rows[keep], cols[keep], d[rows[keep], cols[keep]], len(p), len(t))


def _points(a, name: str) -> np.ndarray:
    """(N, 2) finite float points; an empty input gives (0, 2)."""
    try:
        p = np.asarray(a, float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: points must be numbers") from None
    if p.size == 0:
        return np.zeros((0, 2))
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name}: points must have shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name}: points contain NaN or infinity")
    return p


@dataclass
class ImageEvaluation:
    """Metrics of one image (errors in mm, using the label's ``px_per_mm``).

    Attributes:
        image_id: the file id.
        tomatoes, junctions: the matchings (distances in mm).
        center_error_mm, radius_error_mm: ``(TP,)`` per matched tomato (radius: absolute difference).
        com_error_mm: distance between predicted and true centres of mass, or None when either
            has no tomato.
        junction_error_mm: ``(TP,)`` per matched junction.
        grasp_found: whether the prediction holds a grasp.
        status: the prediction's status (``missing`` when there was no prediction file).
    """

    image_id: str
    tomatoes: Matching
    junctions: Matching
    center_error_mm: np.ndarray
    radius_error_mm: np.ndarray
    com_error_mm: float | None
    junction_error_mm: np.ndarray
    grasp_found: bool
    status: str


def evaluate_image(pred: TrussFeatures | None, truth: TrussFeatures, image_id: str = "",
                   tomato_threshold_mm: float = TOMATO_THRESHOLD_MM,
                   junction_threshold_mm: float = JUNCTION_THRESHOLD_MM) -> ImageEvaluation:
    """Compare one prediction with its label; ``pred=None`` (no prediction) detects nothing."""
    ppm = float(truth.px_per_mm)
    status = "missing" if pred is None else pred.status
    if pred is None:
        pred = TrussFeatures(px_per_mm=ppm)
    pc = np.asarray(pred.centers, float).reshape(-1, 2) / ppm
    tc = np.asarray(truth.centers, float).reshape(-1, 2) / ppm
    tom = match_points(pc, tc, tomato_threshold_mm)
    center_err = tom.distance.copy()
    radius_err = np.abs(np.asarray(pred.radii, float)[tom.pred_index]
                        - np.asarray(truth.radii, float)[tom.truth_index]) / ppm
    pcom, tcom = pred.com, truth.com
    com_err = None if pcom is None or tcom is None else float(np.linalg.norm(pcom - tcom) / ppm)
    jun = match_points(np.asarray(pred.junctions, float).reshape(-1, 2) / ppm,
                       np.asarray(truth.junctions, float).reshape(-1, 2) / ppm, junction_threshold_mm)
    found = bool(pred.grasp is not None and pred.grasp.found)
    return ImageEvaluation(image_id, tom, jun, center_err, radius_err, com_err, jun.distance.copy(),
                           found, status)


def _rate(num: int, den: int) -> float:
    return float(num) / den if den else float("nan")


@dataclass
class Summary:
    """Metrics over a data set.

    Attributes:
        images: per-image results, in id order.
        tomato_threshold_mm, junction_threshold_mm: the matching thresholds used.
        missing: ids with a label but no prediction (counted as detecting nothing).
        unlabelled: ids with a prediction but no label (ignored).
    """

    images: list[ImageEvaluation]
    tomato_threshold_mm: float = TOMATO_THRESHOLD_MM
    junction_threshold_mm: float = JUNCTION_THRESHOLD_MM
    missing: list[str] = field(default_factory=list)
    unlabelled: list[str] = field(default_factory=list)

    def counts(self, what: str) -> tuple[int, int, int]:
        """(TP, FP, FN) summed over images, ``what`` = ``"tomatoes"`` or ``"junctions"``."""
        ms = [getattr(e, what) for e in self.images]
        return sum(m.tp for m in ms), sum(m.fp for m in ms), sum(m.fn for m in ms)

    def tpr(self, what: str) -> float:
        """True positive rate TP / (TP + FN); NaN without labelled points."""
        tp, _, fn = self.counts(what)
        return _rate(tp, tp + fn)

    def fdr(self, what: str) -> float:
        """False discovery rate FP / (TP + FP); NaN without predicted points."""
        tp, fp, _ = self.counts(what)
        return _rate(fp, tp + fp)

    def errors(self) -> dict[str, np.ndarray]:
        """All errors in mm: ``center``, ``radius``, ``com``, ``junction``."""
        def cat(name: str) -> np.ndarray:
            parts = [getattr(e, name) for e in self.images]
            return np.concatenate(parts) if parts else np.zeros(0)

        com = np.array([e.com_error_mm for e in self.images if e.com_error_mm is not None])
        return {"center": cat("center_error_mm"), "radius": cat("radius_error_mm"), "com": com,
                "junction": cat("junction_error_mm")}

    @property
    def grasp_found_share(self) -> float:
        """Share of images with a grasp found (NaN without images)."""
        return _rate(sum(e.grasp_found for e in self.images), len(self.images))


def summarize(pairs: list[tuple[str, TrussFeatures | None, TrussFeatures]], *,
              unlabelled: list[str] | None = None,
              tomato_threshold_mm: float = TOMATO_THRESHOLD_MM,
              junction_threshold_mm: float = JUNCTION_THRESHOLD_MM) -> Summary:
    """Evaluate ``(id, prediction or None, label)`` triples into a :class:`Summary`."""
    images = [evaluate_image(p, t, i, tomato_threshold_mm, junction_threshold_mm) for i, p, t in pairs]
    return Summary(images, tomato_threshold_mm, junction_threshold_mm,
                   missing=[i for i, p, _ in pairs if p is None], unlabelled=list(unlabelled or []))
