"""Synthetic calibration data from a known truth: corner noise, encoder noise, outliers.

The truth geometry is the nominal set-up of ``calib/default.json`` (camera above the belt in front
of the arm, looking down), perturbed, and a marker on ``ar_tag_link`` with an unknown in-plane
mounting angle and a small offset/tilt. Corners are projected with ``cv2.projectPoints`` (an
implementation independent of the solver's).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from vinejax.calibration.checks import TICK_RAD
from vinejax.calibration.fk import FkFn
from vinejax.calibration.lie import invert, make_transform, rotvec_to_matrix
from vinejax.calibration.poses import batched_fk, generate_poses
from vinejax.calibration.samples import CalibrationSamples, MarkerSpec
from vinejax.camera_model import CameraSetup, Intrinsics


@dataclass
class SyntheticTruth:
    """The known answer of a synthetic data set.

    Attributes:
        T_base_cam: (4, 4) m.
        T_ee_marker: (4, 4) m, marker frame in the marker link's frame.
        intrinsics: camera intrinsics.
        marker: marker spec.
        joint_offsets: (5,) rad, encoder zero errors: the encoders read q_true − joint_offsets.
        outliers: names of the samples corrupted on purpose.
    """

    T_base_cam: np.ndarray
    T_ee_marker: np.ndarray
    intrinsics: Intrinsics
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    joint_offsets: np.ndarray = field(default_factory=lambda: np.zeros(5))
    outliers: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"T_base_cam": self.T_base_cam.tolist(), "T_ee_marker": self.T_ee_marker.tolist(),
                "joint_offsets": list(map(float, self.joint_offsets)), "outliers": list(self.outliers)}


def random_truth(rng: np.random.Generator, setup: CameraSetup | None = None, *,
                 cam_rot_deg: float = 3.0, cam_trans_m: float = 0.02) -> SyntheticTruth:
    """A perturbed nominal set-up: camera rotated ≤ cam_rot_deg and moved ≤ cam_trans_m per axis;
    marker mounted at a random multiple of 90° ± 5° about its normal, tilted ≤ 2°, offset ≤ 3 mm."""
    setup = setup or CameraSetup.load()
    dR = rotvec_to_matrix(rng.uniform(-1, 1, 3) * np.radians(cam_rot_deg) / np.sqrt(3))
    T_bc = make_transform(dR @ setup.T_base_cam[:3, :3], setup.T_base_cam[:3, 3] + rng.uniform(-1, 1, 3) * cam_trans_m)
    yaw = rng.integers(4) * np.pi / 2 + np.radians(rng.uniform(-5, 5))
    tilt = rotvec_to_matrix(np.r_[rng.uniform(-1, 1, 2) * np.radians(2.0), 0.0])
    R_em = tilt @ rotvec_to_matrix(np.array([0.0, 0.0, yaw]))
    T_em = make_transform(R_em, rng.uniform(-0.003, 0.003, 3))
    return SyntheticTruth(T_bc, T_em, setup.intrinsics)


def project_marker(truth: SyntheticTruth, fk: FkFn, q_true: np.ndarray) -> np.ndarray:
    """Exact corners (N, 4, 2) px of the marker at true joint angles q_true (N, 5) rad."""
    with jax.enable_x64(True):  # exact synthetic corners
        T_be = np.asarray(batched_fk(fk)(jnp.asarray(q_true, jnp.float64)), float)
    T_cm = invert(truth.T_base_cam) @ T_be @ truth.T_ee_marker
    intr = truth.intrinsics
    out = []
    for T in T_cm:
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        px, _ = cv2.projectPoints(truth.marker.object_points(), rvec, T[:3, 3], intr.K, np.asarray(intr.dist, float))
        out.append(px.reshape(4, 2))
    return np.array(out)


def make_samples(truth: SyntheticTruth, fk: FkFn, q_true: np.ndarray, rng: np.random.Generator, *,
                 pixel_noise_px: float = 0.5, joint_noise_rad: float = TICK_RAD,
                 outlier_fraction: float = 0.0) -> CalibrationSamples:
    """Noisy samples of the truth at the given true joint angles.

    Args:
        q_true: (N, 5) rad, where the arm really is.
        pixel_noise_px: σ of the Gaussian corner noise, px.
        joint_noise_rad: σ of the Gaussian encoder noise, rad (default one tick, 0.088°).
        outlier_fraction: share of samples corrupted on purpose: half of them with a joint reading
            3–8° off (a servo that slipped / had not settled), half with corners displaced 8–25 px
            (a bad detection). Their names go to ``truth.outliers``.
    Returns:
        CalibrationSamples with the measured joints (q_true − offsets + noise) and noisy corners;
        ``extra["truth"]`` holds the truth.
    """
    q_true = np.asarray(q_true, float)
    n = len(q_true)
    corners = project_marker(truth, fk, q_true) + rng.normal(0, pixel_noise_px, (n, 4, 2))
    joints = q_true - truth.joint_offsets + rng.normal(0, joint_noise_rad, (n, 5))
    names = [f"pose {i:02d}" for i in range(n)]
    k = int(round(outlier_fraction * n))
    bad = rng.choice(n, k, replace=False) if k else np.array([], int)
    for j, i in enumerate(bad):
        if j % 2 == 0:
            joint = rng.choice([0, 1, 2, 3])
            joints[i, joint] += rng.choice([-1, 1]) * np.radians(rng.uniform(3, 8))
        else:
            ang = rng.uniform(0, 2 * np.pi)
            corners[i] += rng.uniform(8, 25) * np.array([np.cos(ang), np.sin(ang)]) + rng.normal(0, 2, (4, 2))
    truth.outliers = sorted(names[i] for i in bad)
    return CalibrationSamples(truth.intrinsics, truth.marker, joints, corners, names, {"truth": truth.to_json()})


def synthetic_dataset(seed: int, fk: FkFn, *, n_poses: int = 15, setup: CameraSetup | None = None,
                      **noise) -> tuple[CalibrationSamples, SyntheticTruth, np.ndarray]:
    """Truth, diverse visible poses and noisy samples in one call (deterministic per seed).

    Returns:
        (samples, truth, q_true (n_poses, 5) rad).
    """
    rng = np.random.default_rng(seed)
    truth = random_truth(rng, setup)
    q = generate_poses(fk, CameraSetup(truth.intrinsics, truth.T_base_cam), n_poses,
                       marker=truth.marker, T_ee_marker=truth.T_ee_marker, seed=seed)
    return make_samples(truth, fk, q, rng, **noise), truth, q
