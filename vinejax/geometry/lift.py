"""Lift an image-plane grasp to a grasp pose in the robot base frame.

The pixel's viewing ray is intersected with the peduncle plane ``CameraSetup.peduncle_z_m``
(``CameraSetup.pixel_to_plane``, lens distortion removed), or the pixel is back-projected at a
measured depth. The gripper approaches from above (pitch = pi/2); the closing direction is carried
to the base x-y plane by lifting two pixels a few px on either side along it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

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


def lift_grasp(grasp: Grasp2D, setup: CameraSetup, *, depth_m: float | None = None,
               grasp_height_m: float | None = None, approach_m: float = 0.06) -> GraspPose:
    """The base-frame grasp pose of an image-plane grasp.

    Args:
        grasp: a found :class:`Grasp2D` (px, closing angle in the image).
        setup: intrinsics and ``T_base_cam``.
        depth_m: camera-frame depth (z) of the grasp pixel, e.g. from a RealSense depth image;
            when given it is used instead of the plane.
        grasp_height_m: base-frame z of the grasp plane (m); default the set-up's peduncle
            plane ``setup.peduncle_z_m`` (``table_height_m + peduncle_height_m``).
        approach_m: height of the pre-grasp and lift poses above the grasp point.

    Raises:
        InputError: grasp not found, non-finite input, or the plane is not in front of the camera.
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
    T = np.asarray(setup.T_base_cam, np.float64)
    if depth_m is not None:
        if not (math.isfinite(depth_m) and depth_m > 0):
            raise InputError(f"depth_m must be a positive number, got {depth_m}")
        n = setup.normalized(xy)
        position = T[:3, :3] @ (depth_m * np.array([n[0], n[1], 1.0])) + T[:3, 3]
        plane_z, how = float(position[2]), "depth"
    else:
        if grasp_height_m is None:
            grasp_height_m = setup.peduncle_z_m
        if not math.isfinite(grasp_height_m):
            raise InputError("grasp_height_m must be finite")
        plane_z, how = float(grasp_height_m), "plane"
    pts, t = setup.pixel_to_plane_depth(pix, plane_z)
    if not np.all(np.isfinite(t)):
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
