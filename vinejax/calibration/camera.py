"""The calibration's camera model: OpenCV pinhole + 5-term distortion as a small JAX pytree."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np

from vinejax.camera_model import Intrinsics

#: A pytree leaf: a traced/device JAX array, or a float64 NumPy array handed to a jitted call.
Leaf = jax.Array | np.ndarray


@jdc.pytree_dataclass
class PinholeCamera:
    """Intrinsics as traced leaves (changing their values never recompiles).

    Attributes:
        fx, fy, cx, cy: () focal lengths and principal point, px.
        dist: (5,) OpenCV distortion k1, k2, p1, p2, k3.
    """

    fx: Leaf
    fy: Leaf
    cx: Leaf
    cy: Leaf
    dist: Leaf

    @staticmethod
    def from_intrinsics(intr: Intrinsics) -> PinholeCamera:
        """Float64 NumPy leaves (a jitted call takes them as they are; no eager JAX work)."""
        d = (list(intr.dist) + [0.0] * 5)[:5]
        return PinholeCamera(*(np.asarray(v, np.float64) for v in (intr.fx, intr.fy, intr.cx, intr.cy, d)))

    def corrected(self, log_focal: Leaf, principal_px: Leaf) -> "PinholeCamera":
        """fx, fy scaled by exp(log_focal) (2,); cx, cy shifted by principal_px (2,) px."""
        return PinholeCamera(self.fx * jnp.exp(log_focal[0]), self.fy * jnp.exp(log_focal[1]),
                             self.cx + principal_px[0], self.cy + principal_px[1], self.dist)

    def project(self, p_cam: Leaf) -> jax.Array:
        """Pixels (..., 2) of camera-frame points p_cam (..., 3) m (points behind the camera stay finite)."""
        k1, k2, p1, p2, k3 = (self.dist[i] for i in range(5))
        z = jnp.where(p_cam[..., 2] > 1e-6, p_cam[..., 2], 1e-6)
        x, y = p_cam[..., 0] / z, p_cam[..., 1] / z
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return jnp.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], -1)
