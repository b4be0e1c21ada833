"""The forward kinematics the calibration uses: base_link → ``px150/ar_tag_link`` from the URDF."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from vinejax.errors import RobotModelError

#: The link the marker is mounted on (its +z is the marker's normal at the nominal mount).
MARKER_LINK = "px150/ar_tag_link"

#: FK signature the calibration accepts: q (..., n) rad → T_base_link (..., 4, 4) m.
FkFn = Callable[[jnp.ndarray], jnp.ndarray]


def marker_link_fk(urdf_path=None) -> tuple[FkFn, tuple[str, ...]]:
    """FK of the marker link from the URDF in ``robots/pincherx150/`` (or ``urdf_path``).

    Returns:
        (fk, joint_names): fk maps (..., 5) joint angles (rad) to (..., 4, 4) T_base_artag;
        joint_names is the chain's joint order (waist, shoulder, elbow, wrist_angle, wrist_rotate).
    Raises:
        RobotModelError: the kinematics package or the URDF is not available.
    """
    try:
        from vinejax.kinematics import load_robot
    except ImportError as e:  # pragma: no cover - only while the kinematics package is missing
        raise RobotModelError(f"vinejax.kinematics is not available ({e})") from None
    chain = load_robot(urdf_path).chain(MARKER_LINK)
    return chain.fk, tuple(chain.joint_names)
