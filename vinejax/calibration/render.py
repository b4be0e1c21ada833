"""Image-level synthetic frames: the real ArUco marker drawn into a camera image by homography.

The marker texture comes from ``cv2.aruco.generateImageMarker`` (with a white quiet zone, as
printed), is warped with the plane-to-image homography ``K·[r1 r2 t]`` at 3× resolution and area-
averaged down (anti-aliasing), then blurred slightly and given sensor noise. Pinhole only (the
intrinsics' distortion is ignored), which is what the image-level test uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.calibration.lie import invert
from vinejax.calibration.samples import MarkerSpec
from vinejax.camera_model import Intrinsics

_CELL_PX = 40  # texture pixels per marker bit


def _texture(marker: MarkerSpec) -> tuple[np.ndarray, int, int]:
    """Marker texture (grey uint8), its quiet-zone width and the black square's side, px."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, marker.dictionary))
    bits = dictionary.markerSize + 2  # data bits + the black border
    side = bits * _CELL_PX
    img = cv2.aruco.generateImageMarker(dictionary, marker.id, side, borderBits=1)
    quiet = _CELL_PX
    return cv2.copyMakeBorder(img, quiet, quiet, quiet, quiet, cv2.BORDER_CONSTANT, value=255), quiet, side


def marker_homography(T_cam_marker: np.ndarray, intrinsics: Intrinsics, marker: MarkerSpec,
                      quiet: int, side: int, supersample: int) -> np.ndarray:
    """3×3 homography from texture pixels to (supersampled) image pixels, pixel-centre convention."""
    s = marker.size_m / side
    # texture pixel centre (u, v) → marker plane (X, Y) m; image v down = marker −y
    A_tex = np.array([[s, 0, (0.5 - quiet - side / 2) * s], [0, -s, -(0.5 - quiet - side / 2) * s], [0, 0, 1]])
    P = intrinsics.K @ np.c_[T_cam_marker[:3, 0], T_cam_marker[:3, 1], T_cam_marker[:3, 3]]
    A_hi = np.array([[supersample, 0, 0.5 * supersample - 0.5], [0, supersample, 0.5 * supersample - 0.5], [0, 0, 1]])
    return A_hi @ P @ A_tex


def render_marker(T_cam_marker: np.ndarray, intrinsics: Intrinsics, marker: MarkerSpec | None = None, *,
                  rng: np.random.Generator | None = None, noise_sigma: float = 2.0, blur_sigma_px: float = 0.6,
                  supersample: int = 3) -> np.ndarray:
    """A camera frame showing the marker at the given pose.

    Args:
        T_cam_marker: (4, 4) marker pose in the camera's optical frame, m.
        intrinsics: camera intrinsics (image size from it).
        noise_sigma: σ of the additive Gaussian sensor noise, grey levels.
    Returns:
        (H, W, 3) RGB uint8.
    """
    marker = marker or MarkerSpec()
    rng = rng or np.random.default_rng(0)
    W, H = intrinsics.width, intrinsics.height
    tex, quiet, side = _texture(marker)
    Hm = marker_homography(np.asarray(T_cam_marker, float), intrinsics, marker, quiet, side, supersample)
    size = (W * supersample, H * supersample)
    warped = cv2.warpPerspective(tex.astype(np.float32), Hm, size, flags=cv2.INTER_LINEAR)
    cover = cv2.warpPerspective(np.ones_like(tex, np.float32), Hm, size, flags=cv2.INTER_LINEAR)
    # a dim, smoothly shaded background (belt / workshop) behind the marker
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    bg = 70 + 30 * np.sin(xx / 97.0) * np.cos(yy / 61.0)
    bg = cv2.resize(bg, size, interpolation=cv2.INTER_LINEAR)
    hi = warped * cover + bg * (1 - cover)
    lo = cv2.resize(hi, (W, H), interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        lo = cv2.GaussianBlur(lo, (0, 0), blur_sigma_px)
    lo = lo + rng.normal(0, noise_sigma, lo.shape)
    grey = np.clip(np.rint(lo), 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


@dataclass
class SimFrame:
    """Same fields as the drivers' ``Frame``: rgb (H, W, 3) uint8, depth_m (None), intrinsics."""

    rgb: np.ndarray
    depth_m: np.ndarray | None
    intrinsics: Intrinsics


class SimMarkerCamera:
    """A camera that renders the marker where the arm really is (for ``vinejax calibrate --sim``).

    Args:
        pose_of_marker_link: callable returning the marker link's true pose (4, 4) in the base frame
            now (e.g. FK of the emulated arm's present joint angles).
        T_base_cam, T_ee_marker: the truth the frames are rendered from (4, 4) m.
    """

    def __init__(self, pose_of_marker_link, intrinsics: Intrinsics, T_base_cam: np.ndarray,
                 T_ee_marker: np.ndarray, marker: MarkerSpec | None = None, seed: int = 0):
        self._pose = pose_of_marker_link
        self.intrinsics = intrinsics
        self.T_base_cam = np.asarray(T_base_cam, float)
        self.T_ee_marker = np.asarray(T_ee_marker, float)
        self.marker = marker or MarkerSpec()
        self._rng = np.random.default_rng(seed)

    def get_frame(self) -> SimFrame:
        T_cm = invert(self.T_base_cam) @ np.asarray(self._pose(), float) @ self.T_ee_marker
        return SimFrame(render_marker(T_cm, self.intrinsics, self.marker, rng=self._rng), None, self.intrinsics)

    def close(self) -> None:
        pass
