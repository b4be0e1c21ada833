"""Diverse, reachable arm poses that keep the marker visible and facing the camera.

Candidates are drawn in joint space inside the URDF limits (so every one is reachable), pushed
through FK and kept only if the visibility test passes: all four marker corners inside the image
with a margin, the marker large enough, its normal within a cone around the line of sight, and the
marker above the table. A farthest-point selection over position and orientation then picks the
requested number, so the rotations between poses span several axes (hand-eye needs that); of a
dozen such sets the one with the smallest predicted uncertainty of T_base_cam (from the solver's
information matrix at the nominal set-up) is used.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.calibration.fk import FkFn, marker_link_limits
from vinejax.calibration.lie import invert
from vinejax.calibration.samples import MarkerSpec
from vinejax.calibration.solve import predicted_covariance
from vinejax.camera_model import CameraSetup
from vinejax.errors import CalibrationError

#: Gripper points in the ar_tag_link frame (from the URDF's joint origins): ee_gripper_link is at
#: (0.023 + 0.027575 + 0.017, 0, −0.04155) from ar_tag_link; the fingers reach ±0.037 m along y.
_TOOL_POINTS = np.array([[0.067575, 0.0, -0.04155], [0.067575, 0.037, -0.04155], [0.067575, -0.037, -0.04155]])


def project_points(T_cam_points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection without distortion.

    Args:
        T_cam_points: (..., 3) points in the camera frame, m.
        K: (3, 3) camera matrix.
    Returns:
        ((..., 2) px, (...,) depth z m).
    """
    z = T_cam_points[..., 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    x = K[0, 0] * T_cam_points[..., 0] / zs + K[0, 2]
    y = K[1, 1] * T_cam_points[..., 1] / zs + K[1, 2]
    return np.stack([x, y], -1), z


def visibility(T_base_marker: np.ndarray, setup: CameraSetup, marker: MarkerSpec, *,
               margin_px: float = 40.0, min_side_px: float = 40.0, max_view_angle_deg: float = 55.0,
               min_height_m: float = 0.08) -> np.ndarray:
    """Visibility test of the marker at many poses.

    Args:
        T_base_marker: (B, 4, 4) marker poses in the base frame, m.
        setup: camera intrinsics and T_base_cam.
    Returns:
        (B,) bool: corners inside the image (± margin), side ≥ min_side_px, marker normal within
        max_view_angle_deg of the direction to the camera, marker centre above min_height_m.
    """
    intr = setup.intrinsics
    T_cam_marker = invert(setup.T_base_cam) @ T_base_marker
    obj = np.c_[marker.object_points(), np.ones(4)]
    pts = np.einsum("bij,nj->bni", T_cam_marker, obj)[..., :3]
    px, z = project_points(pts, intr.K)
    inside = np.all((px[..., 0] > margin_px) & (px[..., 0] < intr.width - margin_px)
                    & (px[..., 1] > margin_px) & (px[..., 1] < intr.height - margin_px) & (z > 0.05), -1)
    side = np.linalg.norm(px[:, 1] - px[:, 0], axis=-1)
    centre = T_cam_marker[:, :3, 3]
    normal = T_cam_marker[:, :3, 2]
    to_cam = -centre / np.linalg.norm(centre, axis=-1, keepdims=True)
    facing = np.sum(normal * to_cam, -1) > np.cos(np.radians(max_view_angle_deg))
    high = T_base_marker[:, 2, 3] > min_height_m
    return inside & (side >= min_side_px) & facing & high


def _farthest_points(features: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    chosen = [int(rng.integers(len(features)))]
    d = np.linalg.norm(features - features[chosen[0]], axis=1)
    for _ in range(n - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(features - features[i], axis=1))
    return np.array(chosen)


@functools.lru_cache(maxsize=8)
def batched_fk(fk: FkFn):
    """jit(vmap(fk)), compiled once per FK function and batch shape."""
    return jax.jit(jax.vmap(fk))


def design_score(q: np.ndarray, fk: FkFn, setup: CameraSetup, marker: MarkerSpec, T_ee_marker: np.ndarray) -> float:
    """Predicted T_base_cam variance of a pose set, in units of the targets: Σ var_t/(1 mm)² + Σ var_r/(0.1°)²."""
    cov = predicted_covariance(q, fk, setup.intrinsics, marker, setup.T_base_cam, T_ee_marker)
    d = np.diag(cov)
    score = float(np.sum(d[3:6]) / 1e-3**2 + np.sum(d[0:3]) / np.radians(0.1) ** 2)
    return score if np.isfinite(score) else np.inf


def generate_poses(fk: FkFn, setup: CameraSetup, n: int, *, marker: MarkerSpec | None = None,
                   T_ee_marker: np.ndarray | None = None, lower: np.ndarray | None = None,
                   upper: np.ndarray | None = None, seed: int = 0, n_candidates: int = 6000,
                   max_view_angle_deg: float = 50.0, n_designs: int = 12,
                   min_tool_height_m: float = 0.03, **visibility_kw) -> np.ndarray:
    """n diverse joint configurations with the marker visible and facing the camera.

    Args:
        fk: q (B, 5) rad → T_base_markerlink (B, 4, 4).
        setup: camera set-up the poses must be visible in (nominal T_base_cam is enough).
        n: number of poses.
        T_ee_marker: (4, 4) nominal marker mount on the link (default: identity, marker on +z).
        lower, upper: (5,) joint limits, rad (default: the URDF's, ``marker_link_limits()``).
        seed: random seed; the result is deterministic per seed.
        min_tool_height_m: lowest allowed height of the gripper tip and fingers (m, base frame).
    Returns:
        (n, 5) joint angles, rad, in a travel-friendly order (sorted by waist angle).
    Raises:
        CalibrationError: fewer than n candidates pass the visibility test.
    """
    marker = marker or MarkerSpec()
    if lower is None or upper is None:
        urdf_lower, urdf_upper = marker_link_limits()
        lower = urdf_lower if lower is None else lower
        upper = urdf_upper if upper is None else upper
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    T_em = np.eye(4) if T_ee_marker is None else np.asarray(T_ee_marker, float)
    rng = np.random.default_rng(seed)
    m = n_candidates
    # Sample the tool pitch directly (wrist_angle follows), so most candidates face up.
    q = np.empty((m, 5))
    q[:, 0] = rng.uniform(-0.7, 0.7, m)
    q[:, 1] = rng.uniform(-0.9, 0.5, m)
    q[:, 2] = rng.uniform(-1.2, 0.6, m)
    pitch = rng.uniform(-0.6, 0.6, m)
    q[:, 3] = pitch - q[:, 1] - q[:, 2]
    q[:, 4] = rng.uniform(-0.7, 0.7, m)
    T_link = np.asarray(batched_fk(fk)(jnp.asarray(q, jnp.float32)), float)
    T = T_link @ T_em
    ok = visibility(T, setup, marker, max_view_angle_deg=max_view_angle_deg, **visibility_kw)
    ok &= np.all((q > lo + 0.05) & (q < hi - 0.05), axis=1)
    # keep the fingers well above the table (the driver refuses goals below it + clearance)
    tool_z = np.einsum("bj,nj->bn", T_link[:, 2, :3], _TOOL_POINTS) + T_link[:, 2, 3:4]
    ok &= np.all(tool_z > min_tool_height_m, axis=1)

    q, T = q[ok], T[ok]
    if len(q) < n:
        raise CalibrationError(f"only {len(q)} of {m} candidate poses keep the marker visible; "
                               "check T_base_cam of the set-up or ask for fewer poses")
    # Several diverse sets (farthest-point selections from random starts and random halves of the
    # candidates); keep the one with the smallest predicted uncertainty of T_base_cam.
    feats = np.c_[T[:, :3, 3] / 0.05, T[:, :3, :3].reshape(-1, 9) / 0.35]
    best, best_score = None, np.inf
    for k in range(max(1, n_designs)):
        pool = np.arange(len(q)) if k == 0 else np.sort(rng.choice(len(q), max(n, len(q) // 2), replace=False))
        pick = pool[_farthest_points(feats[pool], n, rng)]
        score = design_score(q[pick], fk, setup, marker, T_em) if n_designs > 1 else 0.0
        if score < best_score:
            best, best_score = pick, score
    q = q[best]
    return q[np.argsort(q[:, 0])]
