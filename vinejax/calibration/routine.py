"""The calibration routine of the real set-up: move, settle, grab, detect, record, save — per pose.

Works with anything that has the drivers' interfaces: an arm with ``move(q, duration_s, wait)``,
``read_state().position / .velocity`` and ``home()`` (``PincherArm``, also over the servo emulator),
and a camera with ``get_frame() -> Frame`` (``RealSenseCamera``, or :class:`SimMarkerCamera`).
The samples file is rewritten (atomically) after every pose, so nothing is lost if it stops halfway;
poses where the marker was not found are kept with ``corners: null``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.calibration.fk import FkFn
from vinejax.calibration.marker import MarkerDetector
from vinejax.calibration.poses import generate_poses
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import CameraSetup
from vinejax.errors import LimitError


def wait_until_settled(arm: Any, *, max_speed_rad_s: float = 0.02, hold_s: float = 0.3,
                       timeout_s: float = 3.0, poll_s: float = 0.05) -> bool:
    """Poll the arm until every joint is slower than max_speed_rad_s for hold_s; False on timeout."""
    t0 = time.monotonic()
    still_since = None
    while time.monotonic() - t0 < timeout_s:
        v = np.abs(np.asarray(arm.read_state().velocity, float))
        now = time.monotonic()
        if np.all(v < max_speed_rad_s):
            still_since = still_since or now
            if now - still_since >= hold_s:
                return True
        else:
            still_since = None
        time.sleep(poll_s)
    return False


def measured_joints(arm: Any, reads: int = 3) -> np.ndarray:
    """Mean of a few joint readings (5,) rad, which halves the encoder read noise."""
    return np.mean([np.asarray(arm.read_state().position, float) for _ in range(reads)], axis=0)


def _feasible(arm: Any, poses: np.ndarray, log: Callable[[str], None]) -> np.ndarray:
    """Poses that pass the driver's own goal and path check (limits, table plane), before any motion."""
    check = getattr(arm, "check_goal", None)
    if check is None:
        return poses
    keep, prev = [], None
    for i, q in enumerate(poses):
        try:
            check(q, prev)
        except LimitError as e:
            log(f"planned pose {i:02d} dropped before moving: {e}")
            continue
        keep.append(q)
        prev = q
    return np.reshape(keep, (-1, 5))


def record_samples(arm: Any, camera: Any, fk: FkFn, setup: CameraSetup, out_path: str | Path, *,
                   marker: MarkerSpec | None = None, n_poses: int = 15, seed: int = 0,
                   poses: np.ndarray | None = None, move_duration_s: float = 2.0,
                   plan_margin_px: float = 100.0, progress: bool = True,
                   log: Callable[[str], None] = print) -> CalibrationSamples:
    """Drive the arm through visible poses and record a samples file.

    Args:
        arm: connected arm (driver interface above), torque on.
        camera: camera serving frames with ``.rgb`` and ``.intrinsics``.
        fk: FK of the marker link (to plan visible poses).
        setup: the nominal set-up (T_base_cam guess; the intrinsics are taken from the camera).
        out_path: samples JSON, rewritten after every pose.
        poses: (M, 5) rad to use instead of generating n_poses.
        plan_margin_px: planned marker corners stay this far inside the image (set-up error allowance).
    Returns:
        The recorded samples (also in ``out_path``).
    """
    from tqdm import tqdm

    marker = marker or MarkerSpec()
    first = camera.get_frame()
    intr = first.intrinsics
    setup = CameraSetup(intr, setup.T_base_cam)
    if poses is None:
        # a wide margin: the nominal T_base_cam may be centimetres off
        poses = generate_poses(fk, setup, n_poses, marker=marker, seed=seed, margin_px=plan_margin_px)
    poses = _feasible(arm, np.asarray(poses, float), log)
    detector = MarkerDetector(marker)
    joints, corners, names = [], [], []
    bar = tqdm(poses, desc="calibration poses", unit="pose", disable=not progress)
    seen = 0
    for i, q in enumerate(bar):
        try:
            arm.move(np.asarray(q, float), duration_s=move_duration_s, wait=True)
        except LimitError as e:
            log(f"pose {i:02d} skipped: {e}")
            continue
        wait_until_settled(arm)
        camera.get_frame()  # drop a frame that may predate the stop
        frame = camera.get_frame()
        c = detector.detect(frame.rgb)
        joints.append(measured_joints(arm))
        corners.append(np.full((4, 2), np.nan) if c is None else c)
        names.append(f"pose {i:02d}")
        seen += c is not None
        bar.set_postfix(seen=seen)
        CalibrationSamples(intr, marker, np.array(joints), np.array(corners), list(names)).save(out_path)
    bar.close()
    return CalibrationSamples(intr, marker, np.reshape(joints, (-1, 5)), np.reshape(corners, (-1, 4, 2)), names)
