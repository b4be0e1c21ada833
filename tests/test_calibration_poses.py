"""Pose planning (reachable, visible, facing, diverse) and the recording routine on the emulated arm."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.lie import invert, make_transform, matrix_to_rotvec
from vinejax.calibration.poses import batched_fk, generate_poses
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import CameraSetup
from vinejax.errors import CalibrationError, CameraError


@pytest.fixture(scope="module")
def fk():
    return marker_link_fk()


def test_poses_are_within_limits_visible_facing_and_diverse(fk):
    fk_fn, _ = fk
    from vinejax.kinematics import load_robot

    chain = load_robot().chain("px150/ar_tag_link")
    setup = CameraSetup.load()
    marker = MarkerSpec()
    q = generate_poses(fk_fn, setup, 15, seed=2)
    assert q.shape == (15, 5)
    assert np.all(q > chain.lower) and np.all(q < chain.upper)
    T = np.asarray(batched_fk(fk_fn)(np.asarray(q, np.float32)), float)
    T_cm = invert(setup.T_base_cam) @ T
    for Ti in T_cm:  # independent check with OpenCV's projection
        rvec, _ = cv2.Rodrigues(Ti[:3, :3])
        px, _ = cv2.projectPoints(marker.object_points(), rvec, Ti[:3, 3], setup.intrinsics.K, np.zeros(5))
        px = px.reshape(4, 2)
        assert np.all(px > 0) and np.all(px < [1280, 720])
        to_cam = -Ti[:3, 3] / np.linalg.norm(Ti[:3, 3])
        assert Ti[:3, 2] @ to_cam > np.cos(np.radians(50.5))
    assert np.all(T[:, 2, 3] > 0.08)  # marker above the table
    tip = np.asarray(batched_fk(load_robot().chain("px150/ee_gripper_link").fk)(np.asarray(q, np.float32)))
    assert np.all(tip[:, 2, 3] > 0.03)  # and the gripper too
    rel = np.array([np.linalg.norm(matrix_to_rotvec(T[0, :3, :3].T @ Ti[:3, :3])) for Ti in T])
    assert np.degrees(rel.max()) > 30
    np.testing.assert_array_equal(q, generate_poses(fk_fn, setup, 15, seed=2))  # deterministic


def test_camera_that_cannot_see_the_workspace(fk):
    setup = CameraSetup.load()
    away = setup.T_base_cam.copy()
    away[:3, 3] += [3.0, 0, 0]  # three metres off
    with pytest.raises(CalibrationError, match="keep the marker visible"):
        generate_poses(fk[0], CameraSetup(setup.intrinsics, away), 15)


class _StopsAfter:
    """A camera that dies after some frames (an unplugged cable), over the simulated camera."""

    def __init__(self, camera, frames: int):
        self.camera, self.left = camera, frames

    def get_frame(self):
        if self.left == 0:
            raise CameraError("camera stopped delivering frames")
        self.left -= 1
        return self.camera.get_frame()


def test_routine_saves_every_pose_before_a_failure(fk, tmp_path):
    import jax.numpy as jnp

    from vinejax.calibration.render import SimMarkerCamera
    from vinejax.calibration.routine import record_samples
    from vinejax.sim.arm import start_sim_arm

    fk_fn, _ = fk
    setup = CameraSetup.load()
    out = tmp_path / "partial.samples.json"
    with start_sim_arm(time_scale=5.0) as (arm, _emu):
        def pose_now():
            return np.asarray(fk_fn(jnp.asarray(arm.read_state().position, jnp.float32)), float)

        T_em = make_transform(np.eye(3), [0.0, 0.0, 0.0])
        cam = _StopsAfter(SimMarkerCamera(pose_now, setup.intrinsics, setup.T_base_cam, T_em), 1 + 2 * 3)
        with pytest.raises(CameraError):
            record_samples(arm, cam, fk_fn, setup, out, n_poses=6, move_duration_s=0.4, progress=False)
        got = CalibrationSamples.load(out)
        assert len(got) == 3 and got.seen.all()
        # the recorded joints are the arm's measured ones, close to the planned poses
        planned = generate_poses(fk_fn, setup, 6, margin_px=100.0)
        np.testing.assert_allclose(got.joints, planned[:3], atol=0.03)
