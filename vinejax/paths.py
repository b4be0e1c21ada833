"""Where vinejax finds its data files: the robot description, the camera set-ups, the shared real data.

``robots/`` and ``calib/`` live at the top of the source checkout and are also installed inside
the package (``vinejax/_robots``, ``vinejax/_calib``) by ``pip install .``; the installed copy is
used when present, the checkout's otherwise (``pip install -e .``, or running from the checkout).
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent

#: Root of the source checkout this module sits in (not meaningful for an installed wheel).
REPO_ROOT = _PACKAGE_DIR.parent


def data_dir(name: str) -> Path:
    """The folder ``name`` (``"robots"`` or ``"calib"``): ``vinejax/_<name>`` when installed,
    else ``<checkout>/<name>``."""
    installed = _PACKAGE_DIR / f"_{name}"
    return installed if installed.is_dir() else REPO_ROOT / name


#: The PincherX 150 description folder: URDF, gripper and servo tables.
PX150_DIR = data_dir("robots") / "pincherx150"
PX150_URDF = PX150_DIR / "px150.urdf"

#: Camera intrinsics and camera-to-base results, one file per set-up.
CALIB_DIR = data_dir("calib")


def shared_real_data_dir() -> Path | None:
    """The folder holding the real labelled images (003.png, ...), or None if absent.

    Looked up as ``$VINEJAX_SHARED/data/real`` or ``<checkout>/../shared/data/real``.
    """
    env = os.environ.get("VINEJAX_SHARED")
    candidates = [Path(env) / "data" / "real"] if env else []
    candidates.append(REPO_ROOT.parent / "shared" / "data" / "real")
    for c in candidates:
        if (c / "003.png").is_file():
            return c
    return None


def enable_compile_cache() -> None:
    """Keep XLA programs between processes in ``$VINEJAX_CACHE/jax`` (default
    ``~/.cache/vinejax/jax``; ``VINEJAX_CACHE=off``: not at all), so a second CLI run or a
    restarted worker loads what the first compiled instead of compiling for seconds again."""
    import jax  # here, not at the top: the data paths above must not pull in JAX

    if os.environ.get("VINEJAX_CACHE", "") == "off":
        return
    cache = Path(os.environ.get("VINEJAX_CACHE", Path.home() / ".cache" / "vinejax")) / "jax"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except (OSError, AttributeError):  # read-only home or an older jax: compile each time
        pass
