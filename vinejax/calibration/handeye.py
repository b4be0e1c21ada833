"""Closed-form eye-on-base estimates with OpenCV's hand-eye solvers (the refinement's starting point
and the benchmark's baselines).

The camera is fixed and the marker rides on the arm, so the loop is
``T_base_cam · T_cam_marker = T_base_ee · T_ee_marker``. OpenCV's solvers are written for a camera
on the hand; the eye-on-base case needs these inversions:

- ``calibrateHandEye``: pass ``T_ee_base = FK⁻¹`` as "gripper2base" and ``T_cam_marker`` as
  "target2cam"; its "cam2gripper" is then ``T_base_cam``.
- ``calibrateRobotWorldHandEye`` (solves ``A·X = Z·B``): pass ``T_marker_cam`` as "world2cam" and
  ``T_ee_base`` as "base2gripper"; then "base2world" is ``T_cam_base`` and "gripper2cam" is
  ``T_marker_ee``.

Tsai's method breaks near a 180° hand-eye rotation, which a camera looking straight down has.
"""

from __future__ import annotations

import cv2
import numpy as np

from vinejax.calibration.lie import invert, make_transform, project_to_rotation
from vinejax.errors import CalibrationError

#: calibrateHandEye methods by name.
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
#: calibrateRobotWorldHandEye methods by name.
ROBOT_WORLD_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}


def _split(T: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return [t[:3, :3].copy() for t in T], [t[:3, 3].reshape(3, 1).copy() for t in T]


def _check(T_base_ee: np.ndarray, T_cam_marker: np.ndarray) -> None:
    if len(T_base_ee) != len(T_cam_marker) or len(T_base_ee) < 3:
        raise CalibrationError("hand-eye needs at least 3 samples with both FK and a marker pose")


def marker_mount(T_base_cam: np.ndarray, T_base_ee: np.ndarray, T_cam_marker: np.ndarray) -> np.ndarray:
    """T_ee_marker (4, 4) that best closes the loop for a known T_base_cam (chordal mean)."""
    each = invert(T_base_ee) @ T_base_cam @ T_cam_marker
    return make_transform(project_to_rotation(each[:, :3, :3].sum(0)), each[:, :3, 3].mean(0))


def hand_eye(T_base_ee: np.ndarray, T_cam_marker: np.ndarray, method: str = "park") -> tuple[np.ndarray, np.ndarray]:
    """Eye-on-base estimate with ``cv2.calibrateHandEye``.

    Args:
        T_base_ee: (N, 4, 4) FK of the marker link, m.
        T_cam_marker: (N, 4, 4) per-sample marker poses (PnP), m.
        method: one of :data:`HAND_EYE_METHODS`.
    Returns:
        (T_base_cam, T_ee_marker), 4×4 each.
    """
    _check(T_base_ee, T_cam_marker)
    Rg, tg = _split(invert(T_base_ee))
    Rt, tt = _split(T_cam_marker)
    try:
        R, t = cv2.calibrateHandEye(Rg, tg, Rt, tt, method=HAND_EYE_METHODS[method])
    except cv2.error as e:
        raise CalibrationError(f"OpenCV hand-eye ({method}) failed: {e.err}") from None
    T_base_cam = make_transform(project_to_rotation(R), np.asarray(t).ravel())
    return T_base_cam, marker_mount(T_base_cam, T_base_ee, T_cam_marker)


def robot_world_hand_eye(T_base_ee: np.ndarray, T_cam_marker: np.ndarray,
                         method: str = "shah") -> tuple[np.ndarray, np.ndarray]:
    """Eye-on-base estimate of both unknowns with ``cv2.calibrateRobotWorldHandEye``.

    Args/Returns: as :func:`hand_eye`; method one of :data:`ROBOT_WORLD_METHODS`.
    """
    _check(T_base_ee, T_cam_marker)
    Rw, tw = _split(invert(T_cam_marker))
    Rb, tb = _split(invert(T_base_ee))
    try:
        R_cb, t_cb, R_me, t_me = cv2.calibrateRobotWorldHandEye(Rw, tw, Rb, tb, method=ROBOT_WORLD_METHODS[method])
    except cv2.error as e:
        raise CalibrationError(f"OpenCV robot-world hand-eye ({method}) failed: {e.err}") from None
    T_cam_base = make_transform(project_to_rotation(R_cb), np.asarray(t_cb).ravel())
    T_marker_ee = make_transform(project_to_rotation(R_me), np.asarray(t_me).ravel())
    return invert(T_cam_base), invert(T_marker_ee)


def all_closed_form(T_base_ee: np.ndarray, T_cam_marker: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every OpenCV estimate by name (``"tsai"``, ..., ``"rw_shah"``, ``"rw_li"``); failures left out."""
    out = {}
    for name in HAND_EYE_METHODS:
        try:
            out[name] = hand_eye(T_base_ee, T_cam_marker, name)
        except CalibrationError:
            pass
    for name in ROBOT_WORLD_METHODS:
        try:
            out[f"rw_{name}"] = robot_world_hand_eye(T_base_ee, T_cam_marker, name)
        except CalibrationError:
            pass
    return {k: v for k, v in out.items() if np.all(np.isfinite(v[0])) and np.all(np.isfinite(v[1]))}
