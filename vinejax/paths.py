"""Where vinejax finds its data files (robot description, calibration, the shared real data)."""

from __future__ import annotations

import os
from pathlib import Path

#: Root of the source checkout (vinejax is installed editable from it).
REPO_ROOT = Path(__file__).resolve().parent.parent

#: The PincherX 150 description folder: URDF, gripper and servo tables.
PX150_DIR = REPO_ROOT / "robots" / "pincherx150"
PX150_URDF = PX150_DIR / "px150.urdf"

#: Camera intrinsics and camera-to-base results, one file per set-up.
CALIB_DIR = REPO_ROOT / "calib"


def shared_real_data_dir() -> Path | None:
    """The folder holding the paper authors' real labelled image (003.png), or None if absent.

    Looked up as ``$VINEJAX_SHARED/data/real`` or ``<repo>/../shared/data/real``.
    """
    env = os.environ.get("VINEJAX_SHARED")
    candidates = [Path(env) / "data" / "real"] if env else []
    candidates.append(REPO_ROOT.parent / "shared" / "data" / "real")
    for c in candidates:
        if (c / "003.png").is_file():
            return c
    return None
