"""Calibration result files: a set-up JSON (loadable by ``CameraSetup.load``) and easy_handeye YAML."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.calibration.lie import matrix_to_quaternion_xyzw
from vinejax.calibration.samples import CalibrationSamples
from vinejax.calibration.solve import CalibrationResult
from vinejax.camera_model import DEFAULT_SETUP
from vinejax.errors import InputError
from vinejax.jsonio import atomic_write

#: Keys of the default set-up copied into a result so it can replace ``calib/default.json``.
_SETUP_KEYS = ("peduncle_height_m", "table_height_m")


def result_to_json(result: CalibrationResult, samples: CalibrationSamples, *, source: str | None = None,
                   extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The result file's content.

    Keys: intrinsics, T_base_cam (4×4), T_ee_marker (4×4), rms_px, residuals_px ({name: px}),
    rejected (names), std (translation_mm / rotation_deg per transform), joint_offsets_rad,
    reduced_chi2, noise_scale (factor on the std), mismatch_scale (a further factor on the std for
    a set-up mismatch accepted with --accept-mismatch, else 1), warnings (lines), mismatch_tests (one per
    cause tried), repeats ({kept: [merged]}), marker, n_samples, initial_estimate, samples (path),
    created (UTC ISO time), plus the table/peduncle heights of the default set-up.
    """
    out: dict[str, Any] = {
        "description": "Eye-on-base calibration by 'vinejax calibrate' (reprojection refinement against the URDF).",
        "intrinsics": samples.intrinsics.to_json(),
        "T_base_cam": np.asarray(result.T_base_cam).tolist(),
        "T_ee_marker": np.asarray(result.T_ee_marker).tolist(),
        "rms_px": float(result.rms_px),
        "residuals_px": {n: float(r) for n, r in zip(result.names, result.residuals_px)},
        "rejected": list(result.rejected),
        "std": result.std,
        "joint_offsets_rad": [float(v) for v in result.joint_offsets],
        "reduced_chi2": float(result.reduced_chi2),
        "noise_scale": float(result.noise_scale),
        "mismatch_scale": float(result.mismatch_scale),
        "warnings": list(result.warnings),
        "mismatch_tests": [f.to_json() for f in result.findings],
        "repeats": dict(result.repeats),
        "marker": samples.marker.to_json(),
        "n_samples": int(np.sum(result.inliers)),
        "initial_estimate": result.initial,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    if source:
        out["samples"] = source
    out.update(extra or {})
    try:
        default = json.loads(DEFAULT_SETUP.read_text())
        out.update({k: default[k] for k in _SETUP_KEYS if k in default})
    except (OSError, ValueError):
        pass
    return out


def dumps_compact(d: dict[str, Any]) -> str:
    """JSON with one top-level key per line and each matrix row on one line (readable diffs)."""
    lines = []
    for k, v in d.items():
        if isinstance(v, list) and v and all(isinstance(r, list) for r in v):
            rows = ",\n   ".join(json.dumps(r) for r in v)
            lines.append(f" {json.dumps(k)}: [{rows}]")
        else:
            lines.append(f" {json.dumps(k)}: {json.dumps(v)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def easy_handeye_yaml(T_base_cam: np.ndarray, *, robot_base_frame: str = "px150/base_link",
                      tracking_base_frame: str = "camera_color_optical_frame") -> str:
    """easy_handeye's eye-on-base calibration YAML (translation + quaternion of base → camera)."""
    T = np.asarray(T_base_cam, float)
    qx, qy, qz, qw = matrix_to_quaternion_xyzw(T[:3, :3])
    x, y, z = T[:3, 3]
    return (
        "parameters:\n"
        "  eye_on_hand: false\n"
        f"  robot_base_frame: {robot_base_frame}\n"
        f"  tracking_base_frame: {tracking_base_frame}\n"
        "transformation:\n"
        f"  qw: {qw:.10f}\n  qx: {qx:.10f}\n  qy: {qy:.10f}\n  qz: {qz:.10f}\n"
        f"  x: {x:.10f}\n  y: {y:.10f}\n  z: {z:.10f}\n"
    )


def check_writable(path: str | Path, force: bool) -> Path:
    """Refuse to overwrite an existing file unless force; raises InputError."""
    p = Path(path)
    if p.exists() and not force:
        raise InputError(f"{p} exists; choose another --out or pass --force to overwrite it")
    if p.exists() and p.is_dir():
        raise InputError(f"{p} is a folder; --out needs a file name")
    return p


def write_text_atomic(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as fh:  # a unique temporary name beside the file
        fh.write(text)
    return path


def save_result(path: str | Path, result: CalibrationResult, samples: CalibrationSamples, *,
                yaml_path: str | Path | None = None, force: bool = False, source: str | None = None,
                extra: dict[str, Any] | None = None) -> Path:
    """Write the result JSON (and optionally the YAML); refuses to overwrite unless force."""
    p = check_writable(path, force)
    y = check_writable(yaml_path, force) if yaml_path else None
    write_text_atomic(p, dumps_compact(result_to_json(result, samples, source=source, extra=extra)))
    if y is not None:
        write_text_atomic(y, easy_handeye_yaml(result.T_base_cam))
    return p
