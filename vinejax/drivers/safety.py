"""Goal checking before anything reaches the bus: joint limits and the table plane.

A move of the PincherX 150 under a time-based profile is a straight line in joint space (every
joint shares the same move and acceleration time), so :class:`GoalGuard` checks the goal AND
``n_path`` points on the segment from the present position. At each, every part of the arm's
collision model (:class:`ArmCollision`, read from the URDF) must stay ``clearance_m`` above the
table plane ``z = table_z`` of the base frame: the corners of each link's collision boxes, points
on the rims of its collision cylinders (16 per rim: within 2 % of the radius of the exact lowest
point), and the origin of every link without collision geometry (e.g. the marker mount
``px150/ar_tag_link``). The fingers are checked fully open. The table is checked outside a
vertical cylinder of ``mount_radius_m`` around the base axis, where the arm stands.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from vinejax.checks import float_array
from vinejax.drivers.servos import ServoTable
from vinejax.errors import DriverError, InputError, LimitError, RobotModelError
from vinejax.kinematics import load_robot

TOOL_LINK = "px150/ee_gripper_link"
FINGER_LINK = "px150/left_finger_link"
FINGER_JOINT = "left_finger"
#: Points per collision-cylinder rim.
_RIM_POINTS = 16

#: ``q (N, 5) rad -> {part name: base-frame points (N, P, 3) m}``: what the guard checks.
PointsFn = Callable[[np.ndarray], dict[str, np.ndarray]]


class GuardUnavailable(DriverError):
    """The goal guard has no forward kinematics of the arm, so the arm refuses to move."""


def _box_corners(size: np.ndarray) -> np.ndarray:
    h = 0.5 * np.asarray(size, float)
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return s * h


def _cylinder_rims(radius: float, length: float, n: int = _RIM_POINTS) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    return np.concatenate([np.column_stack([ring, np.full(n, z)]) for z in (-length / 2, length / 2)])


@dataclass(frozen=True)
class CollisionPart:
    """One checked part: ``points (P, 3)`` m in the frame of ``link``."""

    name: str
    link: str
    points: np.ndarray


class ArmCollision:
    """The collision model of an arm read from its URDF: one :class:`CollisionPart` per
    collision box / cylinder and per link without collision geometry (its origin).

    ``points(q)`` maps arm joint angles ``q (N, 5)`` rad (waist … wrist_rotate) to base-frame
    points per part; the fingers are set to their open limit. ``lower``/``upper`` (5,) rad are
    the URDF's limits of the arm joints.

    Raises:
        RobotModelError: the URDF does not parse, or has geometry other than boxes and cylinders.
    """

    def __init__(self, urdf_path: str | Path | None = None, arm_joints: tuple[str, ...] | None = None):
        self.robot = load_robot(urdf_path)
        names = self.robot.joint_names
        arm = tuple(arm_joints) if arm_joints is not None else names[:5]
        try:
            self._arm_index = np.array([names.index(j) for j in arm])
        except ValueError as e:
            raise RobotModelError(f"arm joint not in the URDF: {e}") from None
        self.lower = np.asarray(self.robot.lower, float)[self._arm_index]
        self.upper = np.asarray(self.robot.upper, float)[self._arm_index]
        base = np.clip(np.zeros(self.robot.n_q), self.robot.lower, self.robot.upper)
        if FINGER_JOINT in names:  # fingers fully open: their corners reach farthest
            base[names.index(FINGER_JOINT)] = self.robot.upper[names.index(FINGER_JOINT)]
        self._q_base = base
        import yourdfpy  # here: its import (trimesh) costs ~0.6 s that the planner's import need not pay

        try:
            urdf = yourdfpy.URDF.load(self.robot.source, build_scene_graph=False, load_meshes=False,
                                      build_collision_scene_graph=False, load_collision_meshes=False)
        except Exception as e:  # yourdfpy/lxml raise many kinds; the robot already loaded once
            raise RobotModelError(f"cannot read collision geometry of {self.robot.source}: {e}") from None
        parts: list[CollisionPart] = []
        for link in urdf.robot.links:
            if not link.collisions:
                parts.append(CollisionPart(link.name, link.name, np.zeros((1, 3))))
                continue
            for k, c in enumerate(link.collisions):
                g = c.geometry
                if g.box is not None:
                    local = _box_corners(g.box.size)
                elif g.cylinder is not None:
                    local = _cylinder_rims(float(g.cylinder.radius), float(g.cylinder.length))
                else:
                    raise RobotModelError(f"link {link.name}: only box and cylinder collision geometry "
                                          "is supported by the goal guard")
                T = np.eye(4) if c.origin is None else np.asarray(c.origin, float)
                pts = local @ T[:3, :3].T + T[:3, 3]
                suffix = f" collision {k}" if len(link.collisions) > 1 else ""
                parts.append(CollisionPart(link.name + suffix, link.name, pts))
        self.parts = tuple(parts)
        self._link_index = np.array([self.robot.link_names.index(p.link) for p in parts])

    def full_q(self, q: np.ndarray) -> np.ndarray:
        """The robot's full joint vector ``(N, n_q)`` for arm angles ``q (N, 5)``."""
        q = np.asarray(q, np.float64).reshape(-1, len(self._arm_index))
        full = np.tile(self._q_base, (q.shape[0], 1))
        full[:, self._arm_index] = q
        return full

    def points(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Base-frame points ``(N, P, 3)`` m of every part for ``q (N, 5)`` rad."""
        T = np.asarray(self.robot.fk(self.full_q(q).astype(np.float32)), np.float64)  # (N, L, 4, 4)
        out = {}
        for part, li in zip(self.parts, self._link_index):
            R, t = T[:, li, :3, :3], T[:, li, :3, 3]
            out[part.name] = np.einsum("nij,pj->npi", R, part.points) + t[:, None, :]
        return out

    def fingertip_beyond_tool_m(self) -> float:
        """How far the finger pads reach past the tool point ``px150/ee_gripper_link`` along the
        tool's x axis (m): the finger collision box's far end in the tool frame."""
        T = np.asarray(self.robot.fk(self._q_base.astype(np.float32)), np.float64)
        names = self.robot.link_names
        T_tool = T[names.index(TOOL_LINK)]
        finger = next(p for p in self.parts if p.link == FINGER_LINK)
        T_f = T[names.index(FINGER_LINK)]
        in_tool = (finger.points @ T_f[:3, :3].T + T_f[:3, 3] - T_tool[:3, 3]) @ T_tool[:3, :3]
        return float(np.max(in_tool[:, 0]))


@lru_cache(maxsize=4)
def arm_collision(urdf_path: str | None = None) -> ArmCollision:
    """The (cached) collision model of the PincherX 150 URDF (or of ``urdf_path``)."""
    return ArmCollision(urdf_path)


def fingertip_beyond_tool_m() -> float:
    """The PincherX 150's fingertip offset past the tool point (m), read from its URDF
    (finger boxes end 40 mm past ``fingers_link``, the tool point is 27.575 mm past it)."""
    return arm_collision().fingertip_beyond_tool_m()


class GoalGuard:
    """Refuses joint goals outside the limits or with any part of the arm near the table.

    Args:
        table: the servo table; its position limits (intersected with ``limits``) bound the goal.
        points_fn: ``q (N, 5) -> {part: points (N, P, 3)}`` base-frame points to keep above the
            table (e.g. ``ArmCollision.points``). None: every check raises GuardUnavailable.
        limits: ``(lower (5,), upper (5,))`` rad from the robot model, or None.
        table_z: base-frame z of the table plane (m).
        clearance_m: margin every point keeps above the table (m).
        mount_radius_m: the table is checked only outside this distance from the base axis (m).
        n_path: samples of the joint-space segment from the present position to the goal.
    """

    def __init__(self, table: ServoTable, *, points_fn: PointsFn | None,
                 limits: tuple[np.ndarray, np.ndarray] | None = None, table_z: float = 0.0,
                 clearance_m: float = 0.005, mount_radius_m: float = 0.08, n_path: int = 16):
        vals = (table_z, clearance_m, mount_radius_m)
        if not (all(math.isfinite(v) for v in vals) and clearance_m >= 0 and mount_radius_m >= 0):
            raise InputError(f"table plane z={table_z} m, clearance {clearance_m} m and mount radius "
                             f"{mount_radius_m} m must be finite, clearance and radius >= 0")
        self.table = table
        self.joint_names = table.arm_joints
        lo, hi = table.arm_limits_rad()
        if limits is not None:
            lo, hi = np.maximum(lo, limits[0]), np.minimum(hi, limits[1])
        self.lower, self.upper = lo, hi
        self.points_fn = points_fn
        self.table_z = float(table_z)
        self.clearance_m = float(clearance_m)
        self.mount_radius_m = float(mount_radius_m)
        self.n_path = int(n_path)

    @classmethod
    def for_px150(cls, table: ServoTable, **kwargs) -> "GoalGuard":
        """A guard with the PincherX 150's URDF collision model and limits."""
        model = arm_collision()
        return cls(table, points_fn=model.points, limits=(model.lower, model.upper), **kwargs)

    def as_goal(self, q) -> np.ndarray:
        """q as a finite float64 (5,) array; InputError otherwise."""
        q = float_array(q, "joint goal")
        if q.shape != (len(self.joint_names),):
            raise InputError(f"joint goal must have shape ({len(self.joint_names)},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InputError(f"joint goal has a NaN or infinite value: {q.tolist()}")
        return q

    def _points(self, samples: np.ndarray) -> dict[str, np.ndarray]:
        if self.points_fn is None:
            raise GuardUnavailable("no forward kinematics for the goal guard: refusing to move")
        return self.points_fn(samples)

    def lowest(self, samples: np.ndarray) -> tuple[str, int, float]:
        """``(part, sample index, z m)`` of the lowest checked point over ``samples (N, 5)``
        (points within ``mount_radius_m`` of the base axis are not checked)."""
        best = ("", 0, math.inf)
        for name, p in self._points(samples).items():
            z = np.where(np.hypot(p[..., 0], p[..., 1]) > self.mount_radius_m, p[..., 2], np.inf)
            k = np.unravel_index(int(np.argmin(z)), z.shape)[0]
            zk = float(np.min(z[k]))
            if zk < best[2]:
                best = (name, int(k), zk)
        return best

    def check(self, q_goal, q_now=None) -> np.ndarray:
        """Check a goal (and the path from ``q_now`` to it); returns the goal (5,) rad.

        Raises:
            LimitError: a joint outside its limits, or a part below the table plane + clearance
                (named, with its height and where on the path).
            GuardUnavailable: no forward kinematics (``points_fn`` None).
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
        name, k, z = self.lowest(samples)
        if z < self.table_z + self.clearance_m:
            where = "at the goal" if k == len(samples) - 1 else f"on the way ({k}/{len(samples) - 1})"
            raise LimitError(f"{name} would be at z={z:.4f} m {where}, below the table plane "
                             f"z={self.table_z:.3f} m + {self.clearance_m:.3f} m clearance")
        return q

    def warm_up(self) -> None:
        """Run the FK once at the shapes :meth:`check` uses (JAX compiles on the first call);
        nothing without ``points_fn`` (then every check refuses)."""
        if self.points_fn is None:
            return
        mid = 0.5 * (self.lower + self.upper)
        self._points(np.tile(mid, (self.n_path + 1, 1)))
        self._points(mid[None, :])
