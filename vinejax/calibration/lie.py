"""Small SO(3) / SE(3) helpers used by the calibration: rotation vectors, quaternions, errors.

Two flavours: ``jnp`` functions (jittable, differentiable, safe at zero angle) for the solver, and
``np`` functions (float64) for I/O, initial estimates and error reports.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def so3_exp(omega: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues), differentiable at 0.

    Args:
        omega: (..., 3) axis × angle, rad.
    Returns:
        (..., 3, 3) rotation matrices.
    """
    theta2 = jnp.sum(omega * omega, axis=-1)[..., None, None]
    small = theta2 < 1e-12
    safe2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe2)
    # Taylor expansions near 0 keep the gradient finite.
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
    wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
    zero = jnp.zeros_like(wx)
    K = jnp.stack([jnp.stack([zero, -wz, wy], -1),
                   jnp.stack([wz, zero, -wx], -1),
                   jnp.stack([-wy, wx, zero], -1)], -2)
    eye = jnp.eye(3, dtype=omega.dtype)
    return eye + a * K + b * (K @ K)


def rotvec_to_matrix(omega: np.ndarray) -> np.ndarray:
    """NumPy float64 twin of :func:`so3_exp`; (..., 3) rad → (..., 3, 3)."""
    omega = np.asarray(omega, float)
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta < 1e-8, 1.0, np.sin(theta) / np.where(theta < 1e-8, 1, theta))
        b = np.where(theta < 1e-8, 0.5, (1 - np.cos(theta)) / np.where(theta < 1e-8, 1, theta**2))
    wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
    z = np.zeros_like(wx)
    K = np.stack([np.stack([z, -wz, wy], -1), np.stack([wz, z, -wx], -1),
                  np.stack([-wy, wx, z], -1)], -2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a 3×3 rotation matrix (robust near 0 and π)."""
    from scipy.spatial.transform import Rotation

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
    """4×4 homogeneous transform from a 3×3 rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a (..., 4, 4) rigid transform."""
    T = np.asarray(T, float)
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -(R @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (Frobenius) to a 3×3 matrix, via SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(M, float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def matrix_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w ≥ 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return -q if q[3] < 0 else q
