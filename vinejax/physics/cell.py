"""The MuJoCo model of the cell: the arm from the URDF on the table, the camera, optionally a truss.

    cell = Cell(truss_body(features, setup), setup)
    cell.set_arm(q)                        # joints and servo goals, (5,) rad
    cell.step(n)                           # n steps of ``timestep`` s
    cell.contacts()                        # [(class_a, class_b, geom_a, geom_b, normal force N)]

The base frame of the planner is MuJoCo's world frame; the table's top is at the set-up's
``table_height_m``. Geom contact classes are those of :mod:`vinejax.physics.arm`.
"""

from __future__ import annotations

import math

import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.errors import InputError
from vinejax.physics import require_mujoco
from vinejax.physics.arm import ARM, ARM_JOINTS, FINGER_JOINT, FRUIT, STEM, TABLE, ArmDynamics, arm_mjcf, contact_attrs
from vinejax.physics.truss import TrussBody

#: The arm's tool point (between the fingertips' centres), as in the Planner.
TOOL_BODY = "px150/ee_gripper_link"
#: Finger bodies (each carries the URDF finger box and its foam pad).
FINGER_BODIES = ("px150/left_finger_link", "px150/right_finger_link")
#: The arm's base stands on the table: its contacts with the table are not collisions.
BASE_BODY = "px150/base_link"


def _camera_xml(name: str, T_base_cam: np.ndarray, fovy_deg: float) -> str:
    """A MuJoCo camera at an OpenCV optical frame (x right, y down, z forward)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(T_base_cam[:3, :3], float) @ np.diag([1.0, -1.0, -1.0])  # MuJoCo looks along -z, y up
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    p = T_base_cam[:3, 3]
    return (f'<camera name="{name}" pos="{p[0]:.6g} {p[1]:.6g} {p[2]:.6g}" '
            f'quat="{w:.6g} {x:.6g} {y:.6g} {z:.6g}" fovy="{fovy_deg:.6g}"/>')


def _look_at(name: str, pos: tuple[float, float, float], target: tuple[float, float, float], fovy_deg: float) -> str:
    """A MuJoCo camera at ``pos`` looking at ``target`` with the world z axis up in the image."""
    p, t = np.asarray(pos, float), np.asarray(target, float)
    z = (p - t) / np.linalg.norm(p - t)             # MuJoCo cameras look along their -z
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    axes = " ".join(f"{v:.6g}" for v in (*x, *y))
    return f'<camera name="{name}" pos="{p[0]:.6g} {p[1]:.6g} {p[2]:.6g}" xyaxes="{axes}" fovy="{fovy_deg:.6g}"/>'


class Cell:
    """Arm, table, camera and (optionally) one truss as a compiled MuJoCo model.

    Args:
        truss: the truss bodies (:func:`~vinejax.physics.truss.truss_body`), or None.
        setup: the camera set-up (the table height and the camera pose; default ``calib/default.json``).
        dyn: arm masses and drives.
        timestep: physics step, s (2 ms; the stem capsules are light and stiff: not much more).
    """

    def __init__(self, truss: TrussBody | None = None, setup: CameraSetup | None = None,
                 dyn: ArmDynamics | None = None, timestep: float = 0.002):
        mujoco = require_mujoco()
        self.mj = mujoco
        self.setup = setup if setup is not None else CameraSetup.load()
        self.dyn = dyn if dyn is not None else ArmDynamics()
        self.truss = truss
        self.table_height_m = self.setup.table_height_m
        self.xml = self._xml(timestep)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as e:
            raise InputError(f"physics: the cell model does not compile: {e}") from None
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.arm_qpos = np.array([m.jnt_qposadr[m.joint(n).id] for n in ARM_JOINTS])
        self.arm_qvel = np.array([m.jnt_dofadr[m.joint(n).id] for n in ARM_JOINTS])
        self.arm_act = np.array([m.actuator(n).id for n in ARM_JOINTS])
        self.grip_act = m.actuator("gripper").id
        self.finger_qpos = m.jnt_qposadr[m.joint(FINGER_JOINT).id]
        self.finger_qvel = m.jnt_dofadr[m.joint(FINGER_JOINT).id]
        self.mimic_qpos = m.jnt_qposadr[m.joint("right_finger").id]
        self.tool_body = m.body(TOOL_BODY).id
        self.finger_body = tuple(m.body(b).id for b in FINGER_BODIES)
        self.base_body = m.body(BASE_BODY).id
        self.geom_class = np.asarray(m.geom_contype, int)
        # each geom's side: 0 left finger, 1 right finger, -1 elsewhere
        self.geom_finger = np.full(m.ngeom, -1)
        for side, b in enumerate(self.finger_body):
            self.geom_finger[np.asarray(m.geom_bodyid) == b] = side
        self.truss_root = m.body(truss.root_body).id if truss is not None else -1
        self.tomato_geom = {m.geom(n).id: i for i, n in enumerate(truss.tomato_geoms)} if truss else {}
        self._force = np.zeros(6)
        self.reset()

    # -- model ------------------------------------------------------------------------------
    def _xml(self, timestep: float) -> str:
        arm = arm_mjcf(self.dyn)
        intr = self.setup.intrinsics
        fovy = math.degrees(2 * math.atan(intr.height / 2 / intr.fy))
        zt = self.table_height_m
        truss = self.truss.mjcf() if self.truss is not None else ""
        return f"""<mujoco model="vinejax_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"
          iterations="50" ls_iterations="20"/>
  <visual><global offwidth="{max(640, intr.width)}" offheight="{max(480, intr.height)}"/>
    <quality shadowsize="2048"/></visual>
  <default><geom solref="0.01 1" solimp="0.95 0.99 0.001"/></default>
  <worldbody>
    <light pos="0.2 0 1.2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="-0.3 -0.5 0.8" dir="0.4 0.6 -0.7" diffuse="0.4 0.4 0.4"/>
    <geom name="table" type="box" size="0.45 0.45 0.02" pos="0.15 0 {zt - 0.02:.6g}"
          {contact_attrs(TABLE)} friction="0.6 0.005 0.0001" rgba="0.2 0.35 0.75 1"/>
    {_camera_xml("overhead", np.asarray(self.setup.T_base_cam, float), fovy)}
    {_look_at("side", (0.42, -0.30, 0.22), (0.16, 0.0, 0.04), 50.0)}
    {arm.body}
    {truss}
  </worldbody>
  <actuator>{arm.actuators}</actuator>
  <equality>{arm.equality}</equality>
</mujoco>"""

    # -- state ------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None, finger_m: float = 0.037) -> None:
        """Initial state: arm at ``q`` (default home), fingers at ``finger_m``, truss as built."""
        self.mj.mj_resetData(self.model, self.data)
        self.set_arm(np.zeros(5) if q is None else q)
        self.data.qpos[self.finger_qpos] = finger_m
        self.data.qpos[self.mimic_qpos] = -finger_m
        self.mj.mj_forward(self.model, self.data)

    def set_arm(self, q: np.ndarray) -> None:
        """Put the arm at ``q`` (5,) rad, at rest, with the servo goals there."""
        q = np.asarray(q, float)
        self.data.qpos[self.arm_qpos] = q
        self.data.qvel[self.arm_qvel] = 0.0
        self.data.ctrl[self.arm_act] = q

    @property
    def time(self) -> float:
        return float(self.data.time)

    def arm_q(self) -> np.ndarray:
        return np.array(self.data.qpos[self.arm_qpos])

    def finger_m(self) -> float:
        return float(self.data.qpos[self.finger_qpos])

    def finger_speed(self) -> float:
        return float(self.data.qvel[self.finger_qvel])

    def tool_position(self) -> np.ndarray:
        return np.array(self.data.xpos[self.tool_body])

    def truss_com(self) -> np.ndarray:
        """Centre of mass of the whole truss, (3,) m."""
        return np.array(self.data.subtree_com[self.truss_root]) if self.truss_root >= 0 else np.full(3, np.nan)

    def goal(self, q: np.ndarray, gripper_force_n: float | None = None) -> None:
        """Set the servo goals ``q`` (5,) rad and, when given, the gripper drive force (N, + opens)."""
        self.data.ctrl[self.arm_act] = q
        if gripper_force_n is not None:
            self.data.ctrl[self.grip_act] = gripper_force_n

    def step(self, n: int = 1) -> None:
        self.mj.mj_step(self.model, self.data, nstep=int(n))

    # -- contacts ---------------------------------------------------------------------------
    def contacts(self) -> list[tuple[int, int, int, int, float]]:
        """Current contacts between classes that matter: ``(class a, class b, geom a, geom b,
        normal force N)`` with ``class a <= class b``; truss–table and base–table contacts left out."""
        d = self.data
        n = int(d.ncon)
        if n == 0:
            return []
        geoms = np.asarray(d.contact.geom[:n], int)
        ca, cb = self.geom_class[geoms[:, 0]], self.geom_class[geoms[:, 1]]
        out = []
        for i in np.nonzero((ca == ARM) | (cb == ARM))[0]:
            ga, gb = int(geoms[i, 0]), int(geoms[i, 1])
            a, b = int(ca[i]), int(cb[i])
            if a > b:
                a, b, ga, gb = b, a, gb, ga
            if b == TABLE and self.model.geom_bodyid[ga] == self.base_body:
                continue
            self.mj.mj_contactForce(self.model, d, int(i), self._force)
            out.append((a, b, ga, gb, float(abs(self._force[0]))))
        return out

    def depth_image(self, mask: np.ndarray | None = None, stride: int = 2) -> np.ndarray:
        """What a depth camera at the set-up's pose sees now: camera-frame depth (m) per pixel,
        float32 ``(H, W)``, 0 where nothing is hit. Rays are cast (table and truss; the arm is
        left out, as it stands clear of the view when the picture is taken) only at the pixels
        of ``mask`` (bool ``(H, W)``), on a grid of every ``stride``-th pixel whose depth fills its
        ``stride × stride`` block; elsewhere the table plane is used."""
        intr = self.setup.intrinsics
        T = np.asarray(self.setup.T_base_cam, float)
        H, W = intr.height, intr.width
        v, u = np.mgrid[0:H, 0:W]
        xy = np.stack([u.ravel(), v.ravel()], 1).astype(float)
        n = self.setup.normalized(xy)
        rays = np.concatenate([n, np.ones((len(n), 1))], 1) @ T[:3, :3].T  # camera z = 1 per ray
        o = T[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (self.table_height_m - o[2]) / rays[:, 2]
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
        want = np.ones((H, W), bool) if mask is None else np.asarray(mask, bool)
        grid = np.zeros((H, W), bool)
        grid[::stride, ::stride] = True
        sel = np.flatnonzero((want & grid).ravel())
        if sel.size:
            vec = rays[sel]
            norm = np.linalg.norm(vec, axis=1)
            unit = np.ascontiguousarray((vec / norm[:, None]).ravel())
            dist = np.zeros(sel.size)
            gid = np.zeros(sel.size, np.int32)
            group = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # table and truss (group 0)
            self.mj.mj_multiRay(self.model, self.data, o.astype(float), unit, group, 1, -1, gid, dist,
                                None, int(sel.size), 10.0)
            hit = dist >= 0
            cast = np.zeros(len(depth))
            cast[sel[hit]] = dist[hit] / norm[hit]   # distance along the unit ray -> camera z
            cast = cast.reshape(H, W)[::stride, ::stride]
            block = np.kron(cast, np.ones((stride, stride)))[:H, :W]
            depth = np.where(want.ravel() & (block.ravel() > 0), block.ravel(), depth)
        return depth.reshape(H, W).astype(np.float32)

    def geom_name(self, g: int) -> str:
        return self.model.geom(int(g)).name


CLASS_NAMES = {ARM: "arm", TABLE: "table", FRUIT: "tomato", STEM: "stem"}

__all__ = ["BASE_BODY", "CLASS_NAMES", "Cell", "FINGER_BODIES", "TOOL_BODY"]
