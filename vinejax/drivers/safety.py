"""Goal checking before anything reaches the bus: joint limits and a table plane.

A move of the PincherX 150 under a time-based profile is a straight line in joint space (every
joint shares the same move and acceleration time), so the guard checks the goal AND
``n_path`` points on the segment from the present position: the fingertips (centre and both
corners, fingers fully open), the tool point (``px150/ee_gripper_link``) and the wrist
(``px150/wrist_link``) must stay ``clearance_m`` above the
table plane ``z = table_z`` of the base frame. Positions come from engineer KIN's
``vinejax.kinematics.load_robot().chain(link).fk``; a closed-form fallback (the URDF origins in
FACTS.md) is used only where that package is unavailable.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from vinejax.checks import float_array
from vinejax.drivers.servos import ServoTable
from vinejax.errors import InputError, LimitError

TOOL_LINK = "px150/ee_gripper_link"
WRIST_LINK = "px150/wrist_link"
#: The fingers' collision boxes reach 0.040 m past fingers_link; the tool point sits at 0.027575.
FINGERTIP_BEYOND_TOOL_M = 0.0125
#: Fingers at their widest (the URDF's left_finger upper limit), m from the tool axis.
FINGER_OPEN_Y_M = 0.037


# --------------------------------------------------------------------------------------------
# Forward kinematics of the check points
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def _kin_chains():
    """KIN's chains for the tool and wrist, or None if vinejax.kinematics is not usable."""
    try:
        from vinejax.kinematics import load_robot

        robot = load_robot()
        return robot.chain(TOOL_LINK), robot.chain(WRIST_LINK)
    except Exception:  # package missing or a URDF problem: fall back to the closed form
        return None


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1.0, -s, c
    return R


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = 1.0, c, -s, s, c
    return R


def _fingertips(p_tool: np.ndarray, R_tool: np.ndarray) -> dict[str, np.ndarray]:
    """Centre and both corners of the fingertips (N, 3), fingers fully open (conservative)."""
    ahead = FINGERTIP_BEYOND_TOOL_M * R_tool[..., :, 0]
    side = FINGER_OPEN_Y_M * R_tool[..., :, 1]
    tip = p_tool + ahead
    return {"fingertip": tip, "left fingertip": tip + side, "right fingertip": tip - side}


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def closed_form_points(q: np.ndarray) -> dict[str, np.ndarray]:
    """Fingertip, tool and wrist positions (N, 3) m for q (N, 5) from the PX150 URDF origins
    (waist z 0.06566, shoulder z 0.03891, elbow (0.05, 0, 0.15), wrist (0.15, 0, 0); then along the
    wrist's x axis gripper_link 0.065 + ee_arm 0.043 + ee_bar 0.023 + ee_gripper 0.027575)."""
    q = np.asarray(q, dtype=np.float64)
    Rz = _rot_z(q[:, 0])
    p_sh = np.array([0.0, 0.0, 0.06566 + 0.03891])
    R1 = Rz @ _rot_y(q[:, 1])
    p_el = p_sh + R1 @ np.array([0.05, 0.0, 0.15])
    R2 = R1 @ _rot_y(q[:, 2])
    p_wr = p_el + R2 @ np.array([0.15, 0.0, 0.0])
    R3 = R2 @ _rot_y(q[:, 3])
    R4 = R3 @ _rot_x(q[:, 4])
    tool_x = 0.065 + 0.043 + 0.023 + 0.027575
    p_tool = p_wr + R4 @ np.array([tool_x, 0.0, 0.0])
    return {**_fingertips(p_tool, R4), "tool": p_tool, "wrist": p_wr}


def check_points(q: np.ndarray) -> dict[str, np.ndarray]:
    """Check points (N, 3) m in the base frame for q (N, 5) rad: the fingertip centre and its two
    corners with the fingers fully open, the tool point and the wrist."""
    chains = _kin_chains()
    if chains is None:
        return closed_form_points(q)
    tool_chain, wrist_chain = chains
    q32 = np.asarray(q, dtype=np.float32)
    T_tool = np.asarray(tool_chain.fk(q32), dtype=np.float64)
    T_wrist = np.asarray(wrist_chain.fk(q32[:, : wrist_chain.n]), dtype=np.float64)
    return {**_fingertips(T_tool[:, :3, 3], T_tool[:, :3, :3]), "tool": T_tool[:, :3, 3], "wrist": T_wrist[:, :3, 3]}


# --------------------------------------------------------------------------------------------
# The guard
# --------------------------------------------------------------------------------------------


class GoalGuard:
    """Refuses joint goals outside the limits or with the tool/wrist near the table.

    ``lower``/``upper`` (5,) rad are the servo position limits intersected with the URDF limits.
    ``table_z`` (m, base frame) is the table plane, ``clearance_m`` the margin every check point
    keeps above it; ``n_path`` samples of the joint-space segment are checked.
    """

    def __init__(self, table: ServoTable, *, table_z: float = 0.0, clearance_m: float = 0.005, n_path: int = 16):
        if not (math.isfinite(table_z) and math.isfinite(clearance_m) and clearance_m >= 0):
            raise InputError(f"table plane z={table_z} m and clearance {clearance_m} m must be finite, clearance >= 0")
        self.table = table
        self.joint_names = table.arm_joints
        lo, hi = table.arm_limits_rad()
        chains = _kin_chains()
        if chains is not None:
            lo = np.maximum(lo, chains[0].lower)
            hi = np.minimum(hi, chains[0].upper)
        self.lower, self.upper = lo, hi
        self.table_z = float(table_z)
        self.clearance_m = float(clearance_m)
        self.n_path = int(n_path)

    def as_goal(self, q) -> np.ndarray:
        """q as a finite float64 (5,) array; InputError otherwise."""
        q = float_array(q, "joint goal")
        if q.shape != (len(self.joint_names),):
            raise InputError(f"joint goal must have shape ({len(self.joint_names)},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InputError(f"joint goal has a NaN or infinite value: {q.tolist()}")
        return q

    def check(self, q_goal, q_now=None) -> np.ndarray:
        """Check a goal (and the path from ``q_now`` to it); returns the goal (5,) rad.

        Raises LimitError naming the joint or the point and its height if anything is outside.
        """
        q = self.as_goal(q_goal)
        for name, v, lo, hi in zip(self.joint_names, q, self.lower, self.upper):
            if not lo <= v <= hi:
                raise LimitError(f"joint {name} goal {v:.4f} rad is outside its limits [{lo:.4f}, {hi:.4f}] rad")
        if q_now is None:
            samples = q[None, :]
        else:
            q0 = np.clip(self.as_goal(q_now), self.lower, self.upper)
            s = np.linspace(0.0, 1.0, self.n_path + 1)[:, None]
            samples = q0[None, :] + s * (q - q0)[None, :]
        points = check_points(samples)
        floor = self.table_z + self.clearance_m
        for name, p in points.items():
            k = int(np.argmin(p[:, 2]))
            if p[k, 2] < floor:
                where = "at the goal" if k == len(samples) - 1 else f"on the way ({k}/{len(samples) - 1})"
                raise LimitError(
                    f"the {name} would be at z={p[k, 2]:.4f} m {where}, below the table plane z={self.table_z:.3f} m "
                    f"+ {self.clearance_m:.3f} m clearance"
                )
        return q

    def warm_up(self) -> None:
        """Run the FK once at the shapes :meth:`check` uses (JAX compiles on the first call)."""
        mid = 0.5 * (self.lower + self.upper)
        check_points(np.tile(mid, (self.n_path + 1, 1)))
        check_points(mid[None, :])

    def lowest_point(self, q) -> float:
        """The lowest check point's z (m) at q (5,)."""
        pts = check_points(self.as_goal(q)[None, :])
        return float(min(p[0, 2] for p in pts.values()))
