"""Test oracle: closed-form forward kinematics of the PincherX 150 to ``px150/ar_tag_link``.

Written from Interbotix's published joint table (joint origins and axes, all rpy 0), not from the
URDF, so it checks the URDF-based FK that the calibration uses independently.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

#: Joint limits (rad) of waist, shoulder, elbow, wrist_angle, wrist_rotate, from the same table.
LOWER = np.array([-np.pi, -1.97222, -2.09440, -1.74533, -np.pi])
UPPER = np.array([np.pi, 1.93732, 1.65806, 2.14675, np.pi])


def _translate(x: float, y: float, z: float, dtype) -> jnp.ndarray:
    T = jnp.eye(4, dtype=dtype)
    return T.at[:3, 3].set(jnp.array([x, y, z], dtype=dtype))


def _rot(axis: str, a: jnp.ndarray) -> jnp.ndarray:
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    if axis == "x":
        rows = [[o, z, z, z], [z, c, -s, z], [z, s, c, z], [z, z, z, o]]
    elif axis == "y":
        rows = [[c, z, s, z], [z, o, z, z], [-s, z, c, z], [z, z, z, o]]
    else:
        rows = [[c, -s, z, z], [s, c, z, z], [z, z, o, z], [z, z, z, o]]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def px150_ar_tag_fk(q: jnp.ndarray) -> jnp.ndarray:
    """Pose of ``ar_tag_link`` in ``base_link``.

    Args:
        q: (..., 5) joint angles, rad (waist, shoulder, elbow, wrist_angle, wrist_rotate).
    Returns:
        (..., 4, 4) T_base_artag, metres.
    """
    q = jnp.asarray(q)
    dt = q.dtype
    T = _translate(0, 0, 0.06566, dt) @ _rot("z", q[..., 0])
    T = T @ _translate(0, 0, 0.03891, dt) @ _rot("y", q[..., 1])
    T = T @ _translate(0.05, 0, 0.15, dt) @ _rot("y", q[..., 2])
    T = T @ _translate(0.15, 0, 0, dt) @ _rot("y", q[..., 3])
    T = T @ _translate(0.065, 0, 0, dt) @ _rot("x", q[..., 4])
    # gripper_link → ee_arm_link (0.043, 0, 0) → ar_tag_link (−0.017, 0, 0.04155)
    return T @ _translate(0.043 - 0.017, 0, 0.04155, dt)
