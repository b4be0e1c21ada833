"""Joint targets for a grasp given directly in the base frame (tests and hand-placed grasps).

``grasp_targets(position, closing_angle)`` gives the pre-grasp, grasp, lift and place joint
targets the Planner would give for a tool point at ``position`` closing along ``closing_angle``:
the same approach height, place position, tool pointing down and wrist roll rule.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vinejax.control.planner import STAGES, MotionParams, stage_targets
from vinejax.drivers.safety import TOOL_LINK
from vinejax.errors import InputError
from vinejax.kinematics import load_robot


def grasp_targets(position: Any, closing_angle: float, motion: Any = None, robot: Any = None,
                  table_height_m: float = 0.0) -> dict[str, np.ndarray]:
    """Joint targets ``(5,)`` rad per stage for a tool point ``position`` (3,) m, base frame, and a
    closing direction ``closing_angle`` (rad, base frame, about z); the place height is taken
    above ``table_height_m``, as the Planner does.

    Raises:
        InputError: a non-finite position, or a target the IK does not reach within the Planner's
            tolerances (the Planner's own rule: :func:`vinejax.control.planner.stage_targets`).
    """
    motion = motion if motion is not None else MotionParams()
    chain = (robot if robot is not None else load_robot()).chain(TOOL_LINK)
    p = np.asarray(position, float)
    up = np.array([0.0, 0.0, motion.approach_m])
    place = np.asarray(motion.place_m, float) + np.array([0.0, 0.0, table_height_m])  # z above the table
    positions = np.stack([p + up, p, p + up, place, place + np.array([0.0, 0.0, motion.retreat_m])])
    sol = stage_targets(chain, positions, float(closing_angle), motion)   # InputError if not finite
    if not sol.ok.all():
        raise InputError(f"grasp at {np.round(p, 3).tolist()} m: {sol.unreachable()}")
    return {s: sol.q[i] for i, s in enumerate(STAGES)}

__all__ = ["grasp_targets"]
