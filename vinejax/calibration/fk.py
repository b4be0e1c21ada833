"""The forward kinematics the calibration uses: base_link → ``px150/ar_tag_link`` from the URDF."""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from vinejax.kinematics import load_robot

#: The link the marker is mounted on (its +z is the marker's normal at the nominal mount).
MARKER_LINK = "px150/ar_tag_link"

#: FK signature the calibration accepts: q (..., n) rad → T_base_link (..., 4, 4) m.
FkFn = Callable[[jnp.ndarray], jnp.ndarray]


@functools.lru_cache(maxsize=4)
def _chain(urdf_path):
    return load_robot(urdf_path).chain(MARKER_LINK)


def marker_link_fk(urdf_path=None) -> tuple[FkFn, tuple[str, ...]]:
    """FK of the marker link from the URDF in ``robots/pincherx150/`` (or ``urdf_path``).

    Returns:
        (fk, joint_names): fk maps (..., 5) joint angles (rad) to (..., 4, 4) T_base_artag;
        joint_names is the chain's joint order (waist, shoulder, elbow, wrist_angle, wrist_rotate).
    Raises:
        RobotModelError: the URDF is missing or has no such chain.
    """
    chain = _chain(urdf_path)
    return chain.fk, tuple(chain.joint_names)


def marker_link_limits(urdf_path=None) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits (lower, upper), (5,) rad each, of the chain to the marker link, from the URDF."""
    chain = _chain(urdf_path)
    return np.asarray(chain.lower, float).copy(), np.asarray(chain.upper, float).copy()
