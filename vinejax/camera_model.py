"""Pinhole camera intrinsics and the camera-to-base set-up file (``calib/*.json``).

``CameraSetup.pixel_to_plane`` is the one pixel-ray-to-plane intersection of the package (lens
distortion removed first); ``project`` is its inverse. Heights: ``table_height_m`` is the
base-frame z of the table plane, ``peduncle_height_m`` the peduncle's height ABOVE that plane, so
the peduncle lies at ``peduncle_z_m = table_height_m + peduncle_height_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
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


#: Heights used when a set-up file does not give them (m): table at the base frame's z = 0,
#: peduncle 35 mm above it (a truss lying on the belt).
DEFAULT_TABLE_HEIGHT_M = 0.0
DEFAULT_PEDUNCLE_HEIGHT_M = 0.035
_HEIGHT_KEYS = ("table_height_m", "peduncle_height_m")


def _height(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"set-up: {name} must be a number of metres, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"set-up: {name} must be finite, got {value!r}")
    return v


@dataclass
class CameraSetup:
    """Intrinsics plus the camera's pose in the robot base frame.

    Attributes:
        intrinsics: colour-camera intrinsics.
        T_base_cam: 4×4, maps points in the camera's optical frame to the base frame (metres).
        table_height_m: base-frame z of the table plane the trusses lie on (m).
        peduncle_height_m: height of the peduncle ABOVE the table plane (m).
        extra: other keys of the file (residuals, std devs, T_ee_marker...), kept on a round trip.
            ``table_height_m`` / ``peduncle_height_m`` given here (older code) become the fields.
    """

    intrinsics: Intrinsics
    T_base_cam: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)
    table_height_m: float = DEFAULT_TABLE_HEIGHT_M
    peduncle_height_m: float = DEFAULT_PEDUNCLE_HEIGHT_M

    def __post_init__(self) -> None:
        self.extra = dict(self.extra)
        for k in _HEIGHT_KEYS:
            if k in self.extra:
                setattr(self, k, self.extra.pop(k))
        self.table_height_m = _height(self.table_height_m, "table_height_m")
        self.peduncle_height_m = _height(self.peduncle_height_m, "peduncle_height_m")

    @property
    def peduncle_z_m(self) -> float:
        """Base-frame z of the peduncle plane: ``table_height_m + peduncle_height_m`` (m)."""
        return self.table_height_m + self.peduncle_height_m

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
        raw = extra.get("extra")
        nested: dict[str, Any] = raw if isinstance(raw, dict) else {}  # older files kept them there
        heights = {k: extra.pop(k, nested.get(k)) for k in _HEIGHT_KEYS}
        try:
            return cls(intr, T, extra, **{k: v for k, v in heights.items() if v is not None})
        except InputError as e:
            raise InputError(f"{p}: {e}") from None

    def to_json(self) -> dict[str, Any]:
        out = {"intrinsics": self.intrinsics.to_json(), "T_base_cam": self.T_base_cam.tolist(),
               "table_height_m": self.table_height_m, "peduncle_height_m": self.peduncle_height_m}
        out.update(self.extra)
        return out

    # -- pixel <-> base frame ---------------------------------------------------------------
    def normalized(self, xy_px: Any) -> np.ndarray:
        """Undistorted normalised image coordinates ``(..., 2)`` of pixels ``xy_px (..., 2)``."""
        intr = self.intrinsics
        pts = np.asarray(xy_px, np.float64)
        shape = pts.shape
        flat = pts.reshape(-1, 2)
        if any(d != 0 for d in intr.dist):
            und = cv2.undistortPoints(flat.reshape(-1, 1, 2), intr.K, np.asarray(intr.dist, np.float64))
            out = und.reshape(-1, 2)
        else:
            out = np.stack([(flat[:, 0] - intr.cx) / intr.fx, (flat[:, 1] - intr.cy) / intr.fy], axis=1)
        return out.reshape(shape)

    def pixel_to_plane(self, xy_px: Any, plane_z_m: Any) -> np.ndarray:
        """Base-frame points ``(..., 3)`` (m) where the viewing rays of pixels ``xy_px (..., 2)``
        meet the horizontal planes ``z = plane_z_m`` (scalar or ``(...,)``, m); lens distortion is
        removed first. NaN where the plane is behind the camera or parallel to the ray."""
        pts, _depth = self.pixel_to_plane_depth(xy_px, plane_z_m)
        return pts

    def pixel_to_plane_depth(self, xy_px: Any, plane_z_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`pixel_to_plane` and the optical-frame depth (z, m) of each point, ``(...,)``;
        both NaN where the plane is not in front of the camera."""
        n = self.normalized(xy_px)
        d_cam = np.concatenate([n, np.ones_like(n[..., :1])], axis=-1)
        T = np.asarray(self.T_base_cam, np.float64)
        d = d_cam @ T[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.asarray(plane_z_m, np.float64) - T[2, 3]) / d[..., 2]
        t = np.where(np.isfinite(t) & (t > 0), t, np.nan)
        return T[:3, 3] + t[..., None] * d, t

    def plane_depth(self, plane_z_m: float) -> np.ndarray:
        """Depth image (float32 ``(H, W)``, optical-frame z in m) of the plane ``z = plane_z_m``
        as this camera sees it (lens distortion included); 0 where a ray misses the plane."""
        intr = self.intrinsics
        u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
        _, t = self.pixel_to_plane_depth(np.stack([u, v], axis=-1), plane_z_m)
        return np.nan_to_num(t, nan=0.0).astype(np.float32)

    def project(self, p_base: Any) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(..., 2)`` (lens distortion applied) and optical-frame depths ``(...,)`` (m) of
        base-frame points ``p_base (..., 3)`` (m); the inverse of :meth:`pixel_to_plane`."""
        p = np.asarray(p_base, np.float64)
        T = np.asarray(self.T_base_cam, np.float64)
        pc = (p - T[:3, 3]) @ T[:3, :3]
        intr = self.intrinsics
        flat = pc.reshape(-1, 3)
        px, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), intr.K, np.asarray(intr.dist, np.float64))
        return px.reshape(p.shape[:-1] + (2,)), pc[..., 2]

    def px_per_mm(self, plane_z_m: float | None = None) -> float:
        """Image scale (px/mm) at the principal point on the plane ``z = plane_z_m`` (default: the
        peduncle plane ``peduncle_z_m``). InputError if the camera does not see that plane there."""
        h = self.peduncle_z_m if plane_z_m is None else float(plane_z_m)
        intr = self.intrinsics
        _, t = self.pixel_to_plane_depth(np.array([intr.cx, intr.cy]), h)
        if not np.isfinite(t) or not t > 0:
            raise InputError("set-up: the camera does not see the grasp plane at its principal point")
        return float(0.5 * (intr.fx + intr.fy) / (float(t) * 1000.0))


def nominal_px_per_mm(setup: CameraSetup, plane_z_m: float | None = None) -> float:
    """Image scale (px/mm) at the principal point on ``z = plane_z_m`` (default the peduncle plane)."""
    return setup.px_per_mm(plane_z_m)
