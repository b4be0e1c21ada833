"""The gripper's top-view footprint as the grasp planner models it (millimetres).

Seen from above, each finger is a rectangle ``finger_width_mm`` long along the stem and
``finger_thickness_mm`` deep across it; when opened for the grasp the two fingers' inner faces are
``opening_mm`` apart, centred on the stem. ``space_mm`` is the paper's distance L that a grasp must
keep from every junction along the stem (L > finger width).

Tomatoes are modelled as balls whose tops touch the underside of the peduncle (the peduncle rests
on them, stem facing up, as in the paper's trusses); the fingertips reach ``finger_depth_mm`` below
the peduncle's underside to cage it. A fingertip at horizontal distance d from a tomato's centre then hits it only
where the ball is higher than the fingertip, d < sqrt(D (2R - D)) (D = depth, R = radius): the
*effective* obstacle disc of :func:`effective_tomato_radius`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import jax
import numpy as np

from vinejax.errors import InputError
from vinejax.jsonio import read_json
from vinejax.paths import PX150_DIR

#: The PincherX 150 gripper description read by :meth:`GripperParams.default`.
GRIPPER_JSON = PX150_DIR / "gripper.json"

_FIELDS = ("finger_width_mm", "finger_thickness_mm", "opening_mm", "space_mm",
           "stem_margin_mm", "tomato_margin_mm", "finger_depth_mm", "stem_width_mm",
           "position_error_mm", "angle_step_deg", "max_penetration_mm")


@dataclass(frozen=True)
class GripperParams:
    """Finger footprint and grasp-spacing parameters, all in millimetres (a JAX pytree of 11
    scalars: pass it to compiled functions as it is; numbers are validated on construction).

    Attributes:
        finger_width_mm: finger extent along the stem (the paper's w).
        finger_thickness_mm: finger (plus foam) extent across the stem, in the closing direction.
        opening_mm: distance between the fingers' inner faces when opened for the grasp.
        space_mm: L, minimum arc-length distance of the grasp centre from every junction; > width.
        stem_margin_mm: clearance kept between a finger and other stem parts (pedicel half-thickness).
        tomato_margin_mm: clearance kept between a finger and a tomato's effective disc.
        finger_depth_mm: how far the fingertips reach below the peduncle's underside (sets the
            effective tomato discs; a value >= the radius gives the full disc).
        stem_width_mm: peduncle thickness the open fingers must straddle.
        position_error_mm: positioning error of the arm the open fingers must absorb on each
            side: the narrowest opening tried is ``stem_width + 2 * position_error``
            (:attr:`min_opening_mm`), the widest ``opening_mm``.
        angle_step_deg: step of the approach-angle offsets tried around the stem-aligned
            closing direction (0, +-step, +-2 step); 0 = stem-aligned only.
        max_penetration_mm: when no candidate is clear, the least-obstructed one satisfying
            (a) and (b) is returned (``extra["clear"] = False``) if its fingers penetrate the
            obstacles by at most this much; 0 = only clear grasps (the strict rule (c)).
    """

    finger_width_mm: float = 8.0
    finger_thickness_mm: float = 10.0
    opening_mm: float = 35.0
    space_mm: float = 10.0
    stem_margin_mm: float = 1.5
    tomato_margin_mm: float = 0.0
    finger_depth_mm: float = 3.0
    stem_width_mm: float = 4.0
    position_error_mm: float = 6.0
    angle_step_deg: float = 10.0
    max_penetration_mm: float = 1000.0

    def __post_init__(self) -> None:
        if not all(isinstance(getattr(self, n), numbers.Real) for n in _FIELDS):
            return   # a copy JAX rebuilds with traced or array leaves inside a compiled function
        for name in _FIELDS:
            v = getattr(self, name)
            if not math.isfinite(v):
                raise InputError(f"gripper: {name} must be a finite number, got {v!r}")
        for name in ("finger_width_mm", "finger_thickness_mm", "opening_mm", "space_mm",
                     "finger_depth_mm"):
            if getattr(self, name) <= 0:
                raise InputError(f"gripper: {name} must be positive, got {getattr(self, name)}")
        for name in ("stem_margin_mm", "tomato_margin_mm", "stem_width_mm", "position_error_mm",
                     "max_penetration_mm"):
            if getattr(self, name) < 0:
                raise InputError(f"gripper: {name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.angle_step_deg <= 22.5:
            raise InputError(f"gripper: angle_step_deg must be in [0, 22.5] (offsets up to 45 deg), "
                             f"got {self.angle_step_deg}")
        if self.space_mm <= self.finger_width_mm:
            raise InputError(f"gripper: space_mm (L = {self.space_mm}) must exceed "
                             f"finger_width_mm ({self.finger_width_mm})")

    @property
    def min_opening_mm(self) -> float:
        """Narrowest opening tried: the stem plus the positioning error on each side (never more
        than ``opening_mm``)."""
        return min(self.opening_mm, self.stem_width_mm + 2.0 * self.position_error_mm)

    @classmethod
    def default(cls) -> "GripperParams":
        """The PincherX 150 values of ``robots/pincherx150/gripper.json``."""
        return cls.load(GRIPPER_JSON)

    @classmethod
    def load(cls, path: str | Path) -> "GripperParams":
        """Read the fields of :class:`GripperParams` from a JSON file (other keys ignored)."""
        p = Path(path)
        d = read_json(p, "gripper file")
        try:
            return cls(**{k: float(d[k]) for k in _FIELDS if k in d})
        except (TypeError, ValueError):
            raise InputError(f"{p}: gripper fields must be numbers") from None

    def with_(self, **changes: float) -> "GripperParams":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_json(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}



# A pytree: compiled functions read ``g.finger_width_mm`` etc. as traced scalars, so a gripper
# with other values runs the same executable.
jax.tree_util.register_dataclass(GripperParams, data_fields=list(_FIELDS), meta_fields=[])


def effective_tomato_radius(radius: Any, depth: Any, xp: Any = np) -> Any:
    """Radius of the disc inside which a fingertip reaching ``depth`` below the top of a ball of
    ``radius`` hits the ball: ``sqrt(d (2 r - d))`` with ``d = min(depth, r)`` (same units;
    ``xp`` = ``numpy`` or ``jax.numpy``)."""
    d = xp.minimum(depth, radius)
    return xp.sqrt(d * (2 * radius - d))


def fruit_penetration_3d(tool_xyz: Any, closing_angle: float, opening_mm: float, centers_m: Any,
                         radii_m: Any, gripper: GripperParams, tip_below_tool_m: float) -> np.ndarray:
    """How deep each tomato ball reaches into the volume the open fingers sweep (base frame, m).

    The fingers come straight down onto the stem and then close across it, so everything they
    pass through is one box: ``finger_width_mm`` along the stem, ``opening_mm + 2 *
    finger_thickness_mm`` across it (both fingers and the gap they close through), from the
    fingertips, ``tip_below_tool_m`` below the tool point, upwards (the fingers and the gripper
    above them). ``tomato_margin_mm`` is kept around each ball.

    Args:
        tool_xyz: tool point at the grasp ``(3,)`` m (the fingertips end ``tip_below_tool_m``
            below it; the tool points straight down).
        closing_angle: closing direction in the base frame, rad about z.
        opening_mm: distance between the fingers' inner faces (mm).
        centers_m / radii_m: tomato balls ``(N, 3)`` / ``(N,)`` m.
        gripper: the finger dimensions.
        tip_below_tool_m: fingertip offset below the tool point (m, from the arm's URDF).

    Returns:
        ``(N,)`` penetration in m: ``radius + margin - distance`` from the ball's centre to the
        box (> 0: the fingers meet that tomato).
    """
    p = np.asarray(tool_xyz, float).reshape(3)
    c = np.asarray(centers_m, float).reshape(-1, 3)
    r = np.asarray(radii_m, float).reshape(-1)
    across = np.array([math.cos(closing_angle), math.sin(closing_angle)])
    along = np.array([-across[1], across[0]])
    d = c[:, :2] - p[:2]
    u, v = d @ along, d @ across
    half_u = 0.5e-3 * gripper.finger_width_mm
    half_v = 1e-3 * (0.5 * opening_mm + gripper.finger_thickness_mm)
    z_tip = p[2] - tip_below_tool_m
    du = np.maximum(np.abs(u) - half_u, 0.0)
    dv = np.maximum(np.abs(v) - half_v, 0.0)
    dz = np.maximum(z_tip - c[:, 2], 0.0)
    return r + 1e-3 * gripper.tomato_margin_mm - np.sqrt(du * du + dv * dv + dz * dz)
