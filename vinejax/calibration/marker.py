"""Fiducial detection (OpenCV 5 ArUco / ChArUco) and the per-sample PnP first guess of the marker pose."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.calibration.lie import make_transform
from vinejax.calibration.samples import MarkerSpec
from vinejax.camera_model import Intrinsics
from vinejax.errors import ImageError, InputError


def _dictionary(name: str):
    if not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50)")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _grey(image_rgb: np.ndarray) -> np.ndarray:
    img = np.asarray(image_rgb)
    if img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ImageError("expected an RGB uint8 (H, W, 3) or grey (H, W) image")
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


class MarkerDetector:
    """Finds one ArUco marker (by id) with sub-pixel corner refinement.

    Args:
        marker: dictionary, id and size of the marker on the arm.
        subpix_window: half-size (px) of the ``cornerSubPix`` search window; scale it with the
            marker's size in the image (5 suits 60–200 px markers).
    """

    def __init__(self, marker: MarkerSpec, *, subpix_window: int = 5):
        self.marker = marker
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = subpix_window
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        self._detector = cv2.aruco.ArucoDetector(_dictionary(marker.dictionary), params)

    def detect(self, image_rgb: np.ndarray) -> np.ndarray | None:
        """Corners of the marker.

        Args:
            image_rgb: (H, W, 3) RGB uint8 (or (H, W) grey).
        Returns:
            (4, 2) float64 px in OpenCV ArUco order (TL, TR, BR, BL of the marker's black square),
            or None when the marker with that id is not in the image (or seen more than once).
        """
        corners, ids, _ = self._detector.detectMarkers(_grey(image_rgb))
        if ids is None:
            return None
        hits = [c for c, i in zip(corners, ids.ravel()) if int(i) == self.marker.id]
        if len(hits) != 1:
            return None
        return np.asarray(hits[0], float).reshape(4, 2)


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: squares across × down, square and marker side (m), dictionary."""

    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_4X4_50"

    def board(self):
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m,
                                      _dictionary(self.dictionary))


def detect_charuco(image_rgb: np.ndarray, spec: CharucoSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """Chessboard corners of a ChArUco board (the option for a bigger, more accurate target).

    Returns:
        (object_points (M, 3) m in the board frame, image_points (M, 2) px), or None when fewer
        than 4 corners are found.
    """
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    ch_corners, ch_ids, _, _ = detector.detectBoard(_grey(image_rgb))
    if ch_ids is None or len(ch_ids) < 4:
        return None
    obj, img = board.matchImagePoints(ch_corners, ch_ids)
    return np.asarray(obj, float).reshape(-1, 3), np.asarray(img, float).reshape(-1, 2)


@dataclass(frozen=True)
class MarkerPose:
    """PnP pose of the marker in one frame.

    Attributes:
        T_cam_marker: (4, 4) metres.
        reprojection_px: RMS corner reprojection error of the chosen solution, px.
        ambiguous: True when the other IPPE solution fits almost as well (a possible flip).
    """

    T_cam_marker: np.ndarray
    reprojection_px: float
    ambiguous: bool


def marker_pose_pnp(corners: np.ndarray, intrinsics: Intrinsics, marker: MarkerSpec) -> MarkerPose:
    """IPPE_SQUARE pose of a square marker from its four corners.

    Args:
        corners: (4, 2) px, OpenCV ArUco order.
    """
    obj = marker.object_points()
    img = np.asarray(corners, float).reshape(4, 1, 2)
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, intrinsics.K, np.asarray(intrinsics.dist, float),
                                                flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if n == 0:
        raise InputError("PnP failed on the marker corners (degenerate corner set)")
    errs = np.asarray(errs, float).ravel()
    best = int(np.argmin(errs))
    R, _ = cv2.Rodrigues(rvecs[best])
    ambiguous = bool(n > 1 and errs[1 - best] < 1.5 * errs[best] + 0.05)
    return MarkerPose(make_transform(R, np.asarray(tvecs[best]).ravel()), float(errs[best]), ambiguous)
