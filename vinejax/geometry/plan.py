"""Plan caging grasps: one truss (NumPy in/out) or a whole :class:`TrussBatch` (JAX)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from vinejax import devices as devs
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry.batch import CANDIDATE_BUCKETS, TrussBatch, bucket, pack_features
from vinejax.geometry.candidates import REASONS, GraspBatch, plan_batch_jit
from vinejax.geometry.gripper import GripperParams
from vinejax.geometry.lift import wrap_half_pi
from vinejax.geometry.winners import GraspWinners, plan_winners, warm_winners

#: Minimum padded sizes :func:`plan_grasp` uses for a single truss.
SINGLE_TRUSS_SIZES = {"N": 16, "J": 16, "S": 32, "C": 128}


def plan_batch(batch: TrussBatch, gripper: GripperParams | None = None,
               devices: devs.Devices = None) -> GraspBatch:
    """Score all candidates of all trusses and pick each winner (compiled; a new padded size
    compiles once, a new gripper does not recompile).

    Args:
        batch: B trusses (px), from :func:`~vinejax.geometry.batch.pack_features`.
        gripper: mm; default :meth:`GripperParams.default`.
        devices: the batch is split over these local JAX devices (see
            :func:`vinejax.devices.local_devices`; default all of them); the same result.

    Returns:
        :class:`~vinejax.geometry.candidates.GraspBatch` (px, rad), winners and candidates.
    """
    g = gripper or GripperParams.default()
    mesh = devs.batch_mesh(devices)
    result = devs.on_rows(plan_batch_jit, (batch,), mesh, g)
    need = int(np.max(np.asarray(result.needed))) if batch.size else 0
    if need > batch.n_candidates:   # packed for a larger L: sample every window, not a prefix
        batch = dataclasses.replace(batch, n_candidates=bucket(need, CANDIDATE_BUCKETS))
        result = devs.on_rows(plan_batch_jit, (batch,), mesh, g)
    return result


def _winner_grasp(result: Any, i: int, px_per_mm: float, extra: dict[str, Any]) -> Grasp2D:
    """Truss ``i``'s winner (fields shared by :class:`GraspBatch` and :class:`GraspWinners`)
    as a :class:`Grasp2D`, adding the winner's figures to ``extra``."""
    extra["com"] = [float(v) for v in np.asarray(result.com[i])]
    if not bool(result.found[i]):
        return Grasp2D(False, np.zeros(2), 0.0, REASONS[int(result.reason[i])], extra)
    clear = bool(result.winner_clear[i])
    extra["s_mm"] = float(result.s[i]) / px_per_mm
    extra["com_distance_mm"] = float(result.distance[i]) / px_per_mm
    extra["clear"] = clear
    extra["penetration_mm"] = float(result.penetration[i])
    extra["angle_offset_deg"] = math.degrees(float(result.offset[i]))
    if not clear:
        extra["note"] = ("no clear candidate: the least-obstructed grasp satisfying caging (a) "
                         "and space (b); the fingers penetrate tomatoes/pedicels by penetration_mm")
    return Grasp2D(True, np.asarray(result.xy[i], np.float64), wrap_half_pi(float(result.angle[i])), "", extra,
                   opening_mm=float(result.opening[i]))


def grasp_from_batch(result: GraspBatch, i: int, px_per_mm: float) -> Grasp2D:
    """Truss ``i`` of a :class:`GraspBatch` as a :class:`Grasp2D` (NumPy), with ``extra``
    holding the arc length (mm), the distance to the centre of mass (mm), candidate counts and,
    when no clear candidate exists, the paper's (clearance-blind) choice as ``fallback``."""
    extra: dict[str, Any] = {
        "n_candidates": int(np.asarray(result.cand_valid[i]).sum()),
        "n_feasible": int(np.asarray(result.feasible[i]).sum()),
    }
    grasp = _winner_grasp(result, i, px_per_mm, extra)
    if grasp.reason == "no_clear_candidate":
        paper = np.asarray(result.caged[i]) & np.asarray(result.spaced[i])
        d = np.where(paper, np.asarray(result.cand_distance[i]), np.inf)
        j = int(np.argmin(d))
        extra["fallback"] = {"xy": [float(v) for v in np.asarray(result.cand_xy[i, j])],
                             "angle": wrap_half_pi(float(result.cand_angle[i, j])),
                             "note": "closest to the centre of mass ignoring clearance (the paper's rule)"}
    return grasp


def grasp_from_winners(result: GraspWinners, i: int, px_per_mm: float) -> Grasp2D:
    """Truss ``i`` of a :class:`GraspWinners` as a :class:`Grasp2D` (NumPy): the same grasp and
    winner figures as :func:`grasp_from_batch`, with ``n_candidates`` but without the counts and
    the paper's choice that need every candidate scored."""
    return _winner_grasp(result, i, px_per_mm, {"n_candidates": int(result.needed[i])})


def plan_grasp(features: TrussFeatures, gripper: GripperParams | None = None) -> Grasp2D:
    """Plan the caging grasp of one truss.

    Args:
        features: the truss (pixels); needs tomatoes, a peduncle polyline and >= 2 junctions.
        gripper: mm; default :meth:`GripperParams.default` (PincherX 150).

    Returns:
        :class:`Grasp2D`: ``xy`` px, ``angle`` = closing direction in the image (rad); or
        ``found=False`` with reason ``no_tomatoes``, ``no_peduncle``, ``no_junction_pair``,
        ``no_space`` (no place L from the junctions) or ``no_clear_candidate`` (fingers blocked
        beyond ``gripper.max_penetration_mm``). ``extra["clear"]`` says whether the grasp satisfies
        the clearance rule (c); when False it is the least-obstructed grasp satisfying (a) and (b),
        with ``extra["penetration_mm"]``; ``opening_mm`` and ``extra["angle_offset_deg"]``
        give the finger opening and the approach-angle offset from the stem-aligned direction.

    Raises:
        InputError: NaN coordinates, non-positive radii or px_per_mm.
    """
    # Generous fixed padding for one truss: the control loop compiles once, not per tomato count.
    g = gripper or GripperParams.default()
    batch = pack_features([features], min_sizes=SINGLE_TRUSS_SIZES, space_mm=g.space_mm)
    if batch.n_candidates < SINGLE_TRUSS_SIZES["C"]:
        batch = dataclasses.replace(batch, n_candidates=SINGLE_TRUSS_SIZES["C"])
    result = plan_batch(batch, g)
    grasp = grasp_from_batch(jax.device_get(result), 0, float(features.px_per_mm))  # one copy, then NumPy
    if grasp.found and not (np.all(np.isfinite(grasp.xy)) and math.isfinite(grasp.angle)):
        return Grasp2D(False, reason="numerical_error")  # never hand a NaN to the arm
    return grasp


#: Padded sizes of the grasp core's batch (tomatoes N, junctions J, stem segments S) and its
#: candidate count: one compiled shape for every ordinary truss (the core's own buckets would
#: compile a new shape for a truss with more tomatoes or a longer stem). The control loop's sizes.
GRASP_PAD = {"N": 16, "J": 16, "S": 256}
GRASP_CANDIDATES = 512
#: The nearest-first passes of :func:`plan_grasp_padded` (see
#: :func:`~vinejax.geometry.winners.plan_winners`; any schedule gives the same winner): one
#: pass over the 32 candidates nearest the centre of mass. For one truss a call costs about
#: its dispatch whatever its candidate count, so one pass of 32 beats the batch default's
#: passes of 4, 8 and 20, which a rendered truss often needs two of (the grasp stage of
#: ``benchmarks/bench_planner.py`` shows the difference).
GRASP_SCHEDULE = (32,)


def plan_grasp_padded(features: TrussFeatures, gripper: Any = None) -> Grasp2D:
    """The grasp of :func:`plan_grasp` (same rule, same winner) at the fixed padded
    sizes :data:`GRASP_PAD` / :data:`GRASP_CANDIDATES`, by the winners-only planner: no
    recompilation between trusses once :func:`warm_grasp_core` has run, and less time than
    scoring the whole candidate set. ``extra`` has the winner's figures, not the candidate counts.

    Args:
        features: the truss, pixels (status ``ok``).
        gripper: ``GripperParams`` (default PincherX 150).

    Returns:
        :class:`Grasp2D` (px; closing angle rad); ``found=False`` with the core's reason.
    """
    g = gripper if gripper is not None else GripperParams.default()
    won = plan_winners(_pack_padded(features), g, GRASP_SCHEDULE, rescore_full_size=True)      # NumPy out
    grasp = grasp_from_winners(won, 0, float(features.px_per_mm))
    if grasp.found and not (np.all(np.isfinite(grasp.xy)) and math.isfinite(grasp.angle)):
        return Grasp2D(False, reason="numerical_error")  # never hand a NaN to the arm
    return grasp


def warm_grasp_core(features: TrussFeatures, gripper: Any = None) -> None:
    """Compile every shape :func:`plan_grasp_padded` can run (the winners-only passes and the
    full scorer they fall back to, at the fixed padded sizes)."""
    warm_winners(_pack_padded(features), gripper if gripper is not None else GripperParams.default(), GRASP_SCHEDULE)


def _pack_padded(features: TrussFeatures):
    """One truss as a ``TrussBatch`` at the fixed sizes :data:`GRASP_PAD` / :data:`GRASP_CANDIDATES`."""
    return pack_features([features], min_sizes=GRASP_PAD, n_candidates=GRASP_CANDIDATES, to_device=False)
