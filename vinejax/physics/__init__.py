"""MuJoCo physics of the pick-and-place cell: the PincherX 150 from its URDF, trusses as bodies.

    from vinejax.physics.run import run_physics      # vinejax pick --physics
    from vinejax.physics.truss import truss_body     # TrussFeatures -> 3D truss geometry
    from vinejax.physics.cell import Cell            # the MuJoCo model of arm, table and truss
    from vinejax.physics.pick import execute          # joint targets -> outcome from contacts

Needs the optional ``mujoco`` package (``pip install -e '.[physics]'``); importing this package
without it works, :func:`require_mujoco` raises :class:`~vinejax.errors.InputError` with the
install line.
"""

from __future__ import annotations

from typing import Any

from vinejax.errors import InputError

#: The one-line hint printed when mujoco is missing.
INSTALL_HINT = "the physics simulation needs MuJoCo: python3 -m pip install -e '.[physics]' (or: pip install mujoco)"


def require_mujoco() -> Any:
    """The ``mujoco`` module; InputError with the install line when it is not installed."""
    try:
        import mujoco
    except ImportError:
        raise InputError(INSTALL_HINT) from None
    return mujoco


__all__ = ["INSTALL_HINT", "require_mujoco"]
