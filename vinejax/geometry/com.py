"""Truss centre of mass, batched and masked: ``Σ r³ c / Σ r³`` (tomatoes of equal density)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def center_of_mass(centers: jax.Array, radii: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Centre of mass of the tomato discs as balls of equal density.

    Args:
        centers: ``(..., N, 2)`` px.
        radii: ``(..., N)`` px.
        mask: ``(..., N)`` bool, which entries are tomatoes.

    Returns:
        ``(com, valid)``: ``(..., 2)`` px (zeros without tomatoes) and ``(...,)`` bool.
    """
    r = jnp.where(mask, radii, 0.0)
    # Scale by the largest radius so r³ stays well inside float32 for any image size.
    rmax = jnp.max(r, axis=-1, keepdims=True)
    w = (r / jnp.where(rmax > 0, rmax, 1.0)) ** 3
    total = jnp.sum(w, axis=-1)
    valid = total > 0
    com = jnp.sum(w[..., None] * centers, axis=-2) / jnp.where(valid, total, 1.0)[..., None]
    return jnp.where(valid[..., None], com, 0.0), valid
