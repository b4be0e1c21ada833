"""NumPy (float64) rotation and rigid-transform helpers for I/O, OpenCV results and error reports.

The solver itself works on ``jaxlie.SE3`` values (:mod:`vinejax.calibration.model`); these helpers
handle plain (4, 4) matrices around it. Rotation vectors and quaternions go through SciPy's
``Rotation``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rotvec_to_matrix(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors omega (..., 3), axis × angle in rad."""
    omega = np.asarray(omega, float)
    return Rotation.from_rotvec(omega.reshape(-1, 3)).as_matrix().reshape(omega.shape[:-1] + (3, 3))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a 3×3 rotation matrix (robust near 0 and π)."""
    return Rotation.from_matrix(np.asarray(R, float)).as_rotvec()


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad, 0…π) of a 3×3 rotation matrix."""
    c = (np.trace(np.asarray(R, float)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def transform_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation error (m) and rotation error (rad) between two 4×4 transforms."""
    T_est, T_true = np.asarray(T_est, float), np.asarray(T_true, float)
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return dt, rotation_angle(T_est[:3, :3].T @ T_true[:3, :3])


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a 3×3 rotation and a (3,) translation (m)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    T = np.asarray(T, float)
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -(R @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (Frobenius) to a 3×3 matrix, via SVD (cleans OpenCV's float results)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def matrix_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w ≥ 0."""
    q = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return -q if q[3] < 0 else q
