"""Pinhole camera intrinsics and the camera-to-base set-up file (``calib/*.json``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.errors import InputError
from vinejax.jsonio import read_json
from vinejax.paths import CALIB_DIR

#: The set-up file used when none is given: D435 colour intrinsics at 1280×720 and a nominal
#: eye-on-base camera pose. Replace with the result of ``vinejax calibrate``.
DEFAULT_SETUP = CALIB_DIR / "default.json"


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with OpenCV's 5-term distortion; pixels, image size in px."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        """3×3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_json(self) -> dict[str, Any]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "dist": list(self.dist), "width": self.width, "height": self.height}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Intrinsics":
        if not isinstance(d, dict):
            raise InputError("intrinsics: expected an object with fx, fy, cx, cy, width, height")
        try:
            vals = {k: float(d[k]) for k in ("fx", "fy", "cx", "cy")}
            w, h = int(d["width"]), int(d["height"])
            dist = tuple(float(v) for v in d.get("dist", [0, 0, 0, 0, 0]))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"intrinsics: missing or non-numeric field ({e})") from None
        if not all(math.isfinite(v) for v in vals.values()) or vals["fx"] <= 0 or vals["fy"] <= 0:
            raise InputError("intrinsics: fx, fy must be positive and all values finite")
        if w <= 0 or h <= 0:
            raise InputError("intrinsics: width and height must be positive")
        return cls(width=w, height=h, dist=dist, **vals)


@dataclass
class CameraSetup:
    """Intrinsics plus the camera's pose in the robot base frame.

    Attributes:
        intrinsics: colour-camera intrinsics.
        T_base_cam: 4×4, maps points in the camera's optical frame to the base frame (metres).
        extra: other keys of the file (residuals, std devs, T_ee_marker...), kept on a round trip.
    """

    intrinsics: Intrinsics
    T_base_cam: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "CameraSetup":
        p = Path(path) if path is not None else DEFAULT_SETUP
        d = read_json(p, "calibration file")
        if not isinstance(d, dict):
            raise InputError(f"{p}: expected a JSON object with intrinsics and T_base_cam")
        try:
            intr = Intrinsics.from_json(d["intrinsics"])
            T = np.asarray(d["T_base_cam"], float)
        except KeyError as e:
            raise InputError(f"{p}: missing key {e}") from None
        except InputError as e:
            raise InputError(f"{p}: {e}") from None
        except (TypeError, ValueError):
            raise InputError(f"{p}: T_base_cam must be a finite 4×4 matrix") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"{p}: T_base_cam must be a finite 4×4 matrix")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise InputError(f"{p}: T_base_cam's rotation is not a rotation matrix")
        extra = {k: v for k, v in d.items() if k not in ("intrinsics", "T_base_cam")}
        return cls(intr, T, extra)

    def to_json(self) -> dict[str, Any]:
        out = {"intrinsics": self.intrinsics.to_json(), "T_base_cam": self.T_base_cam.tolist()}
        out.update(self.extra)
        return out
