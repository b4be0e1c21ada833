"""Geometric IK seeds for arms of the PincherX type (waist + planar 3-link arm + tool roll).

Detected from the chain's zero-configuration geometry, not hard-coded: a chain qualifies when its
five joints are a waist about the base z axis (through x = y = 0), three joints about ±y, and a
roll about ±x whose axis carries the tip, with every joint and the tip in the base x–z plane and
the tip frame unrotated at zero. For such a chain a target position + tool x/y axes give the joint
angles in closed form (two waist branches × two elbow branches); out-of-reach targets give the
stretched/folded nearest configuration. LM then polishes the seeds and enforces the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from vinejax.kinematics.robot import Chain

_TOL = 1e-9


@dataclass(frozen=True)
class PlanarArm:
    """Zero-configuration geometry in the arm plane (r, z), metres; ``sign`` (5,) axis signs."""

    shoulder: tuple[float, float]  # joint 1 position
    upper: tuple[float, float]  # joint 2 − joint 1
    fore: tuple[float, float]  # joint 3 − joint 2
    tool: tuple[float, float]  # tip − joint 3
    sign: tuple[float, ...]


def _zero_config_joints(chain: Chain):
    """Base-frame joint frames (4×4) and axes at q = 0, and the tip frame, in float64 NumPy."""
    T = np.eye(4)
    frames = []
    for spec in chain._specs:
        T = T @ spec.origin
        if spec.moves:
            if spec.is_prismatic or spec.multiplier != 1.0 or spec.offset != 0.0:
                return None, None
            frames.append((T.copy(), T[:3, :3] @ spec.axis))
    return frames, T


def detect_planar_arm(chain: Chain) -> PlanarArm | None:
    """The chain's :class:`PlanarArm` geometry, or None if it is not of that type."""
    if chain.n != 5:
        return None
    frames, tip = _zero_config_joints(chain)
    if frames is None or len(frames) != 5:
        return None
    want = [2, 1, 1, 1, 0]  # axis index: z, y, y, y, x
    sign = []
    for (_, a), k in zip(frames, want):
        if abs(abs(a[k]) - 1.0) > _TOL:
            return None
        sign.append(float(np.sign(a[k])))
    pts = [T[:3, 3] for T, _ in frames] + [tip[:3, 3]]
    if any(abs(p[1]) > _TOL for p in pts) or abs(pts[0][0]) > _TOL:
        return None
    if abs(tip[2, 3] - pts[4][2]) > _TOL or not np.allclose(tip[:3, :3], np.eye(3), atol=_TOL):
        return None  # the roll axis must carry the tip, and the tip frame be unrotated at zero
    rz = [(float(p[0]), float(p[2])) for p in pts]
    diff = lambda a, b: (a[0] - b[0], a[1] - b[1])  # noqa: E731
    return PlanarArm(shoulder=rz[1], upper=diff(rz[2], rz[1]), fore=diff(rz[3], rz[2]),
                     tool=diff(rz[5], rz[3]), sign=tuple(sign))


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def planar_arm_seeds(arm: PlanarArm, p, x_axis, y_axis):
    """Closed-form joint angles (..., 4, 5) for targets p, tool x and y axes (..., 3) in the base frame.

    Seeds: (waist toward the target, elbow up / down), (waist turned by π, reaching over, up / down).
    """
    psi0 = jnp.arctan2(p[..., 1], p[..., 0])  # yaw = atan2(y, x); 0 on the z axis
    out = []
    for psi in (psi0, _wrap(psi0 + jnp.pi)):
        c, s = jnp.cos(psi), jnp.sin(psi)
        r = c * p[..., 0] + s * p[..., 1]  # radial coordinate in the arm plane
        z = p[..., 2]
        xr = c * x_axis[..., 0] + s * x_axis[..., 1]
        pitch = jnp.arctan2(-x_axis[..., 2], xr)
        sp, cp = jnp.sin(pitch), jnp.cos(pitch)
        y_perp = -s * y_axis[..., 0] + c * y_axis[..., 1]
        y_up = sp * (c * y_axis[..., 0] + s * y_axis[..., 1]) + cp * y_axis[..., 2]
        roll = jnp.arctan2(y_up, y_perp)
        # wrist point = target − Ry(pitch)·tool, in (r, z): Ry(θ)(x, z) = (x c + z s, −x s + z c)
        tx, tz = arm.tool
        wr = r - (tx * cp + tz * sp)
        wz = z - (-tx * sp + tz * cp)
        # planar 2-link in complex form u = x − i z, where Ry(θ) is multiplication by e^{iθ}
        dx, dz = wr - arm.shoulder[0], wz - arm.shoulder[1]
        a_arg, b_arg = np.arctan2(-arm.upper[1], arm.upper[0]), np.arctan2(-arm.fore[1], arm.fore[0])
        la, lb = float(np.hypot(*arm.upper)), float(np.hypot(*arm.fore))
        d2 = dx * dx + dz * dz
        cos_g = jnp.clip((d2 - la * la - lb * lb) / (2 * la * lb), -1.0, 1.0)
        for branch in (1.0, -1.0):
            gamma = branch * jnp.arccos(cos_g)
            phi2 = gamma + a_arg - b_arg
            cx = la * np.cos(a_arg) + lb * jnp.cos(b_arg + phi2)
            cy = la * np.sin(a_arg) + lb * jnp.sin(b_arg + phi2)
            phi1 = jnp.arctan2(-dz, dx) - jnp.arctan2(cy, cx)
            phi3 = pitch - phi1 - phi2
            q = jnp.stack([psi, _wrap(phi1), _wrap(phi2), _wrap(phi3), roll], axis=-1)
            out.append(q * jnp.asarray(arm.sign, dtype=q.dtype))
    return jnp.stack(out, axis=-2)
