"""Lift an image-plane grasp to a grasp pose in the robot base frame.

The pixel's viewing ray (camera intrinsics, ``T_base_cam``) is intersected with the horizontal
plane at the peduncle's height (the paper's measured constant, ``peduncle_height_m`` of the set-up
file, above ``table_height_m``), or the pixel is back-projected at a measured depth. The gripper
approaches from above (pitch = pi/2); the closing direction is carried to the base x-y plane by
lifting a second pixel a few px along it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import jax.numpy as jnp
import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.errors import InputError
from vinejax.features import Grasp2D

#: Pixels along the closing direction used to carry it into the base frame.
_DIRECTION_PX = 10.0


@dataclass
class GraspPose:
    """A top-down grasp in the robot base frame (metres, radians).

    Attributes:
        position: grasp point (the peduncle), ``(3,)`` m.
        closing_angle: angle of the fingers' closing direction in the base x-y plane,
            rad in ``(-pi/2, pi/2]``.
        pre_grasp: ``(3,)`` m, ``approach_m`` above the grasp point.
        lift: ``(3,)`` m, where to lift the truss to, ``approach_m`` above the grasp point.
        pixel: the image pixel ``(2,)`` it came from.
        extra: how it was lifted (``"plane"`` or ``"depth"``), plane height, camera depth.
    """

    position: np.ndarray
    closing_angle: float
    pre_grasp: np.ndarray
    lift: np.ndarray
    pixel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"position": self.position.tolist(), "closing_angle": self.closing_angle,
                "pre_grasp": self.pre_grasp.tolist(), "lift": self.lift.tolist(),
                "pixel": self.pixel.tolist(), **self.extra}


def wrap_half_pi(a: float) -> float:
    """Wrap an angle to ``(-pi/2, pi/2]`` (a parallel gripper is symmetric)."""
    return math.pi / 2 - math.fmod(math.fmod(math.pi / 2 - a, math.pi) + math.pi, math.pi)


def roll_for_closing_angle(closing_angle: float, yaw: float) -> float:
    """Tool roll for ``R = Rz(yaw) Ry(pi/2) Rx(roll)`` that closes the fingers (tool y axis,
    base-frame angle ``yaw + pi/2 - roll``) along ``closing_angle``; in ``(-pi/2, pi/2]``."""
    return wrap_half_pi(yaw + math.pi / 2 - closing_angle)


def normalized_coordinates(setup: CameraSetup, xy: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates ``(M, 2)`` of pixels ``xy (M, 2)``."""
    intr = setup.intrinsics
    pts = np.asarray(xy, np.float64).reshape(-1, 2)
    if any(d != 0 for d in intr.dist):
        und = cv2.undistortPoints(pts.reshape(-1, 1, 2), intr.K, np.asarray(intr.dist, np.float64))
        return und.reshape(-1, 2)
    return np.stack([(pts[:, 0] - intr.cx) / intr.fx, (pts[:, 1] - intr.cy) / intr.fy], axis=1)


def rays_plane_points(normalized: Any, T_base_cam: Any, plane_z: Any, xp: Any = jnp
                      ) -> tuple[Any, Any]:
    """Intersect viewing rays with horizontal planes (batched; JAX by default, differentiable
    and jittable; ``xp=numpy`` for float64 NumPy).

    Args:
        normalized: ``(..., 2)`` undistorted normalised image coordinates.
        T_base_cam: ``(4, 4)`` camera pose in the base frame (m).
        plane_z: ``(...,)`` plane heights in the base frame (m).

    Returns:
        ``(points (..., 3) m, t (...,))`` with ``t`` the ray parameter (camera-frame depth z);
        ``t <= 0`` or non-finite means the plane is behind the camera or parallel to the ray.
    """
    d_cam = xp.concatenate([normalized, xp.ones_like(normalized[..., :1])], axis=-1)
    d = d_cam @ T_base_cam[:3, :3].T
    o = T_base_cam[:3, 3]
    t = (plane_z - o[2]) / d[..., 2]
    return o + t[..., None] * d, t


def lift_grasp(grasp: Grasp2D, setup: CameraSetup, *, depth_m: float | None = None,
               grasp_height_m: float | None = None, approach_m: float = 0.06) -> GraspPose:
    """The base-frame grasp pose of an image-plane grasp.

    Args:
        grasp: a found :class:`Grasp2D` (px, closing angle in the image).
        setup: intrinsics and ``T_base_cam``.
        depth_m: camera-frame depth (z) of the grasp pixel, e.g. from a RealSense depth image;
            when given it is used instead of the plane.
        grasp_height_m: height of the grasp plane in the base frame; default
            ``table_height_m + peduncle_height_m`` of the set-up file.
        approach_m: height of the pre-grasp and lift poses above the grasp point.

    Raises:
        InputError: grasp not found, non-finite input, no plane height known, or the plane is not
            in front of the camera.
    """
    if not grasp.found:
        raise InputError(f"cannot lift a grasp that was not found ({grasp.reason or 'no reason'})")
    xy = np.asarray(grasp.xy, np.float64)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)) or not math.isfinite(grasp.angle):
        raise InputError("grasp pixel and angle must be finite")
    if not math.isfinite(approach_m):
        raise InputError("approach_m must be finite")
    d = np.array([math.cos(grasp.angle), math.sin(grasp.angle)])
    pix = np.stack([xy, xy - _DIRECTION_PX * d, xy + _DIRECTION_PX * d])
    norm = normalized_coordinates(setup, pix)
    T = np.asarray(setup.T_base_cam, np.float64)
    if depth_m is not None:
        if not (math.isfinite(depth_m) and depth_m > 0):
            raise InputError(f"depth_m must be a positive number, got {depth_m}")
        p_cam = depth_m * np.array([norm[0, 0], norm[0, 1], 1.0])
        position = T[:3, :3] @ p_cam + T[:3, 3]
        plane_z, how = float(position[2]), "depth"
    else:
        if grasp_height_m is None:
            if "peduncle_height_m" not in setup.extra:
                raise InputError("no grasp height: give grasp_height_m or depth_m, or set "
                                 "'peduncle_height_m' in the calibration file")
            grasp_height_m = float(setup.extra.get("table_height_m", 0.0)) + float(setup.extra["peduncle_height_m"])
        if not math.isfinite(grasp_height_m):
            raise InputError("grasp_height_m must be finite")
        plane_z, how = float(grasp_height_m), "plane"
    pts, t = rays_plane_points(norm, T, np.full(3, plane_z), xp=np)
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise InputError(f"the grasp plane z = {plane_z:.3f} m is not in front of the camera")
    if how == "plane":
        position = pts[0]
    direction = pts[2] - pts[1]
    closing = wrap_half_pi(math.atan2(direction[1], direction[0]))
    up = np.array([0.0, 0.0, approach_m])
    return GraspPose(position=position, closing_angle=closing, pre_grasp=position + up,
                     lift=position + up, pixel=xy,
                     extra={"lifted_by": how, "plane_z_m": plane_z, "camera_depth_m": float(t[0])
                            if how == "plane" else float(depth_m)})
