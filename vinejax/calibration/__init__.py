"""Eye-on-base camera-to-base calibration against the URDF (marker on ``px150/ar_tag_link``).

Public API (imported lazily, so ``vinejax --help`` stays fast)::

    from vinejax.calibration import (CalibrationSamples, MarkerSpec, MarkerDetector, marker_pose_pnp,
        hand_eye, robot_world_hand_eye, calibrate, calibrate_many, SolveOptions, CalibrationResult,
        save_result,
        easy_handeye_yaml, synthetic_dataset, render_marker, generate_poses, record_samples,
        marker_link_fk, marker_link_limits, Finding)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CalibrationSamples": "samples", "MarkerSpec": "samples",
    "MarkerDetector": "marker", "marker_pose_pnp": "marker", "detect_charuco": "marker", "CharucoSpec": "marker",
    "hand_eye": "handeye", "robot_world_hand_eye": "handeye", "all_closed_form": "handeye",
    "calibrate": "solve", "calibrate_many": "solve", "SolveOptions": "solve", "CalibrationResult": "solve",
    "reprojection_rms": "solve",
    "save_result": "result", "easy_handeye_yaml": "result", "result_to_json": "result",
    "synthetic_dataset": "synthetic", "random_truth": "synthetic", "make_samples": "synthetic",
    "render_marker": "render", "SimMarkerCamera": "render",
    "generate_poses": "poses", "visibility": "poses",
    "record_samples": "routine",
    "marker_link_fk": "fk", "marker_link_limits": "fk",
    "Finding": "diagnose",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"vinejax.calibration.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'vinejax.calibration' has no attribute {name!r}")
