"""Marker detection, PnP and the image-level chain render → detect → solve against the truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.lie import invert, make_transform, rotvec_to_matrix, transform_error
from vinejax.calibration.marker import CharucoSpec, MarkerDetector, detect_charuco, marker_pose_pnp
from vinejax.calibration.poses import batched_fk, generate_poses
from vinejax.calibration.render import render_marker
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.calibration.solve import calibrate
from vinejax.calibration.synthetic import TICK_RAD, random_truth
from vinejax.camera_model import CameraSetup, Intrinsics
from vinejax.errors import ImageError

INTR = Intrinsics(910.0, 910.0, 640.0, 360.0, 1280, 720)


def _project(T_cam_obj, obj, intr=INTR):
    rvec, _ = cv2.Rodrigues(T_cam_obj[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(obj, float), rvec, T_cam_obj[:3, 3], intr.K, np.zeros(5))
    return px.reshape(-1, 2)


@pytest.fixture(scope="module")
def scene():
    """Truth, 15 visible poses and their rendered frames."""
    fk = marker_link_fk()[0]
    rng = np.random.default_rng(21)
    truth = random_truth(rng)
    q = generate_poses(fk, CameraSetup(truth.intrinsics, truth.T_base_cam), 15, T_ee_marker=truth.T_ee_marker, seed=21)
    T_be = np.asarray(batched_fk(fk)(np.asarray(q, np.float32)), float)
    T_cm = invert(truth.T_base_cam) @ T_be @ truth.T_ee_marker
    frames = [render_marker(T, truth.intrinsics, truth.marker, rng=rng) for T in T_cm]
    return fk, truth, q, T_cm, frames


def test_rendered_corners_are_detected_to_sub_pixel(scene):
    _, truth, _, T_cm, frames = scene
    det = MarkerDetector(truth.marker)
    errs = []
    for T, img in zip(T_cm, frames):
        assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
        c = det.detect(img)
        assert c is not None
        errs.append(c - _project(T, truth.marker.object_points()))
    errs = np.array(errs)
    assert np.abs(errs).max() < 0.6
    assert np.sqrt(np.mean(errs**2)) < 0.25
    assert np.all(np.abs(errs.reshape(-1, 2).mean(0)) < 0.08)  # no systematic half-pixel shift


def test_pnp_recovers_the_marker_pose():
    marker = MarkerSpec()
    T = make_transform(rotvec_to_matrix([0.3, -0.2, 1.0]), [0.05, -0.03, 0.35])
    pose = marker_pose_pnp(_project(T, marker.object_points()), INTR, marker)
    dt, dr = transform_error(pose.T_cam_marker, T)
    assert dt < 1e-6 and dr < 1e-6 and pose.reprojection_px < 1e-4


def test_other_ids_and_empty_frames_are_not_the_marker(scene):
    _, truth, _, _, frames = scene
    assert MarkerDetector(MarkerSpec(id=3)).detect(frames[0]) is None
    assert MarkerDetector(truth.marker).detect(np.full((720, 1280, 3), 90, np.uint8)) is None
    with pytest.raises(ImageError):
        MarkerDetector(truth.marker).detect(np.zeros((10, 10, 3), np.float32))


def test_image_level_calibration_recovers_the_truth(scene):
    fk, truth, q, _, frames = scene
    det = MarkerDetector(truth.marker)
    corners = np.array([det.detect(f) for f in frames])
    measured = q + np.random.default_rng(4).normal(0, TICK_RAD, q.shape)
    samples = CalibrationSamples(truth.intrinsics, truth.marker, measured, corners)
    r = calibrate(samples, fk)
    dt, dr = transform_error(r.T_base_cam, truth.T_base_cam)
    assert dt < 2e-3 and np.degrees(dr) < 0.2, (dt, np.degrees(dr))
    assert r.rejected == [] and r.rms_px < 1.0


def test_charuco_board_corners():
    spec = CharucoSpec()
    board = spec.board()
    ppm = 4000  # board image px per metre
    w, h = int(spec.squares_x * spec.square_m * ppm), int(spec.squares_y * spec.square_m * ppm)
    tex = board.generateImage((w, h), marginSize=0)
    tex = cv2.copyMakeBorder(tex, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    T = make_transform(rotvec_to_matrix([0.2, -0.15, 0.1]), [-0.08, -0.1, 0.45])
    # texture pixel (u, v) → board plane (X, Y) m (the board frame has y down the image rows, z away
    # from the viewer, so a frontal view has R ≈ I)
    A = np.array([[1 / ppm, 0, (0.5 - 40) / ppm], [0, 1 / ppm, (0.5 - 40) / ppm], [0, 0, 1]])
    H = INTR.K @ np.c_[T[:3, 0], T[:3, 1], T[:3, 3]] @ A
    img = cv2.warpPerspective(tex, H, (1280, 720), flags=cv2.INTER_LINEAR, borderValue=128)
    found = detect_charuco(np.repeat(img[..., None], 3, 2), spec)
    assert found is not None
    obj, px = found
    assert len(obj) >= 12
    np.testing.assert_allclose(px, _project(T, obj), atol=0.6)
