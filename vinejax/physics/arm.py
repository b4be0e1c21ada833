"""The PincherX 150 as MuJoCo bodies, generated from the project's URDF (``robots/pincherx150/px150.urdf``).

Every URDF link becomes a body with the URDF's collision boxes and cylinders (visual-only geometry
as non-colliding geoms), every revolute/prismatic joint a MuJoCo joint with the URDF's axis and
limits, the mimic finger an equality constraint. The URDF has no inertial data: link masses come
from :class:`ArmDynamics` (the XL430 servos each link carries), spread over its geoms by volume.

The servos are modelled as the XL430-W250 behaves in position mode with P gain only: torque =
``stall * clip(Kp * error_ticks / PWM_limit, ±1) - stall * velocity / no_load_speed`` per servo
(shoulder and elbow have two), i.e. a position actuator with ``kp``, a force range of the stall
torque and joint damping for the back-EMF. The gripper is driven in PWM mode: a force on the
left finger ``(PWM / PWM_limit) * stall / horn_radius`` with the same back-EMF as damping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from vinejax import paths
from vinejax.control.pick_place import FINGER_INNER_OFFSET_M
from vinejax.errors import RobotModelError
from vinejax.geometry import GripperParams
from vinejax.jsonio import read_json

#: Contact classes (MuJoCo contype bits): a geom of class X collides with the classes in
#: ``COLLIDES_WITH[X]``. The arm does not collide with itself, tomatoes not with tomatoes, stem
#: parts not with stem parts (the truss is one tree whose parts overlap where they join).
ARM, TABLE, FRUIT, STEM = 1, 2, 4, 8
COLLIDES_WITH = {ARM: TABLE | FRUIT | STEM, TABLE: ARM | FRUIT | STEM, FRUIT: ARM | TABLE | STEM,
                 STEM: ARM | TABLE | FRUIT}

#: The five arm joints in the Planner's order and the finger joints.
ARM_JOINTS = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
FINGER_JOINT, MIMIC_FINGER_JOINT = "left_finger", "right_finger"


def contact_attrs(kind: int) -> str:
    """``contype``/``conaffinity`` attributes of a geom of contact class ``kind``."""
    return f'contype="{kind}" conaffinity="{COLLIDES_WITH[kind]}"'


@dataclass(frozen=True)
class ArmDynamics:
    """Masses, servo and gripper-drive parameters of the simulated arm (SI units).

    Attributes:
        link_mass_kg: mass per URDF link (servos it carries at 57.2 g each, brackets, tubes;
            our estimate, the URDF has no inertial data).
        stall_torque_nm: XL430-W250 stall torque at the arm's 12 V supply (1.5 N·m; 1.0 at 9 V).
        no_load_speed_rad_s: XL430-W250 no-load speed at 12 V (61 rpm).
        p_gain_raw: Position P Gain register (640, the factory value); Kp = raw / 128 PWM per tick.
        pwm_limit: PWM Limit register (885 = full voltage).
        armature_kgm2: reflected rotor inertia per servo (an estimate: ~1e-7 kg·m² × 258.5²).
        friction_nm: gear-train Coulomb friction per servo (an estimate).
        gripper_pwm: PWM the gripper opens and closes with (Interbotix's ±250).
        horn_radius_m: gripper horn radius (Interbotix's px150.yaml).
        pad_friction: sliding friction of the foam finger pads.
    """

    link_mass_kg: dict[str, float] = field(default_factory=lambda: {
        "px150/base_link": 0.30, "px150/shoulder_link": 0.125, "px150/upper_arm_link": 0.135,
        "px150/forearm_link": 0.095, "px150/wrist_link": 0.075, "px150/gripper_link": 0.080,
        "px150/gripper_prop_link": 0.005, "px150/gripper_bar_link": 0.030,
        "px150/left_finger_link": 0.012, "px150/right_finger_link": 0.012})
    stall_torque_nm: float = 1.5
    no_load_speed_rad_s: float = 61.0 * 2 * math.pi / 60
    p_gain_raw: float = 640.0
    pwm_limit: float = 885.0
    armature_kgm2: float = 0.004
    friction_nm: float = 0.02
    gripper_pwm: float = 250.0
    horn_radius_m: float = 0.014
    pad_friction: float = 1.0

    @property
    def kp_per_servo(self) -> float:
        """Position stiffness of one servo below saturation, N·m/rad."""
        ticks_per_rad = 4096 / (2 * math.pi)
        return self.stall_torque_nm * (self.p_gain_raw / 128.0) * ticks_per_rad / self.pwm_limit

    @property
    def back_emf_nms(self) -> float:
        """Back-EMF damping of one servo, N·m·s/rad."""
        return self.stall_torque_nm / self.no_load_speed_rad_s

    @property
    def gripper_force_n(self) -> float:
        """Force on the finger drive at the gripper PWM, N (both fingers share it)."""
        return self.gripper_pwm / self.pwm_limit * self.stall_torque_nm / self.horn_radius_m

    @property
    def gripper_damping_nsm(self) -> float:
        """Back-EMF damping of the gripper servo seen at the fingers, N·s/m."""
        return self.back_emf_nms / self.horn_radius_m ** 2


def servo_counts(servos_json: str | Path | None = None) -> dict[str, int]:
    """Number of servos driving each joint (``robots/pincherx150/servos.json``: shadows too)."""
    data = read_json(Path(servos_json) if servos_json else paths.PX150_DIR / "servos.json", "servo table")
    counts: dict[str, int] = {}
    for s in data["servos"]:
        counts[s["joint"]] = counts.get(s["joint"], 0) + 1
    return counts


def _f(v: Any) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(np.asarray(v, float)))


def _quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return np.array([w, x, y, z])


def _pose(T: np.ndarray) -> str:
    return f'pos="{_f(T[:3, 3])}" quat="{_f(_quat(T[:3, :3]))}"'


def _volume(geom: Any) -> float:
    if geom.box is not None:
        return float(np.prod(geom.box.size))
    if geom.cylinder is not None:
        return math.pi * geom.cylinder.radius ** 2 * geom.cylinder.length
    if geom.sphere is not None:
        return 4 / 3 * math.pi * geom.sphere.radius ** 3
    return 0.0


def _geom_shape(geom: Any) -> str:
    if geom.box is not None:
        return f'type="box" size="{_f(np.asarray(geom.box.size) / 2)}"'
    if geom.cylinder is not None:
        return f'type="cylinder" size="{_f([geom.cylinder.radius, geom.cylinder.length / 2])}"'
    if geom.sphere is not None:
        return f'type="sphere" size="{_f(geom.sphere.radius)}"'
    raise RobotModelError("physics: only box, cylinder and sphere geometry can be simulated (no meshes)")


@dataclass
class ArmXML:
    """MJCF pieces of the arm: ``body`` (the base body, to put in the worldbody), ``actuators``,
    ``equality``; ``finger_pads`` the names of the fingertip pad geoms."""

    body: str
    actuators: str
    equality: str
    finger_pads: tuple[str, str]


def arm_mjcf(dyn: ArmDynamics | None = None, urdf: str | Path | None = None,
             pad: tuple[float, float, float] | None = None,
             knob: tuple[float, float] = (0.0025, 0.0025)) -> ArmXML:
    """MJCF of the arm from the URDF.

    The fingers' URDF boxes are kept as non-colliding geoms; each finger collides through its
    pad (``pad``), the fingertip the grasp planner and the routine's opening model assume.

    Args:
        dyn: masses and drive parameters (default :class:`ArmDynamics`).
        urdf: URDF path (default the PincherX 150 of ``robots/``).
        pad: the fingertip pad added on the inner side of each finger, ``(inner offset, thickness
            across, width along the stem)`` in m: the foam pad the grasp core models (default:
            ``FINGER_INNER_OFFSET_M`` of the routine and ``gripper.json``'s thickness and width).
            The pad's inner face is the offset inside the finger joint's position and it spans
            the finger box's length along the tool axis.
        knob: the rubber knob at each fingertip, ``(how far it reaches in past the pad, its
            height along the tool axis)`` in m: with the fingertips below the stem (the Planner
            puts them ``finger_depth_mm`` below its underside) the knobs close under the stem and
            cage it, so it cannot slide out downwards.
    """
    import yourdfpy

    dyn = dyn if dyn is not None else ArmDynamics()
    if pad is None:
        g = GripperParams.default()
        pad = (FINGER_INNER_OFFSET_M, g.finger_thickness_mm / 1000, g.finger_width_mm / 1000)
    path = Path(urdf) if urdf is not None else paths.PX150_URDF
    if not path.is_file():
        raise RobotModelError(f"URDF file not found: {path}")
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                               build_collision_scene_graph=False).robot
    links = {link.name: link for link in robot.links}
    children: dict[str, list[Any]] = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
    child_links = {j.child for j in robot.joints}
    roots = [name for name in links if name not in child_links]
    if len(roots) != 1:
        raise RobotModelError(f"physics: the URDF must be one tree, found roots {roots}")
    counts = servo_counts()
    pads: list[str] = []
    finger_links = {j.child for j in robot.joints if j.name in (FINGER_JOINT, MIMIC_FINGER_JOINT)}

    def geoms(link: Any) -> list[str]:
        out = []
        mass = dyn.link_mass_kg.get(link.name, 0.0)
        vols = [_volume(c.geometry) for c in link.collisions]
        total = sum(vols)
        for k, (c, v) in enumerate(zip(link.collisions, vols)):
            T = c.origin if c.origin is not None else np.eye(4)
            m = mass * v / total if total > 0 else 0.0
            # a finger's URDF box is a rough enclosure of the finger plate; what touches the
            # stem and the fruit is its pad (below), so the box is shown but does not collide
            contact = 'contype="0" conaffinity="0"' if link.name in finger_links else contact_attrs(ARM)
            out.append(f'<geom name={quoteattr(f"{link.name}/c{k}")} {_geom_shape(c.geometry)} {_pose(T)} '
                       f'mass="{m:.6g}" {contact} rgba="0.15 0.15 0.15 1" group="2"/>')
        if not link.collisions:
            for k, vis in enumerate(link.visuals):
                T = vis.origin if vis.origin is not None else np.eye(4)
                out.append(f'<geom name={quoteattr(f"{link.name}/v{k}")} {_geom_shape(vis.geometry)} '
                           f'{_pose(T)} mass="{mass:.6g}" contype="0" conaffinity="0" '
                           f'rgba="0.15 0.15 0.15 1" group="1"/>')
        return out

    def finger_pad(link: Any, side: float) -> str:
        """The foam pad of one finger: ``side`` +1 for the finger on +y (inner face towards -y)."""
        box = next(c for c in link.collisions if c.geometry.box is not None)
        length = float(box.geometry.box.size[0])
        inner, thick, width = pad
        y = -side * (inner - thick / 2)
        name = f"{link.name}/pad"
        pads.append(name)
        k_in, k_h = knob
        surface = (f'{contact_attrs(ARM)} condim="4" friction="{dyn.pad_friction} 0.003 0.0001" '
                   f'solref="0.008 1" group="2"')
        # the rubber knob: at the fingertip, reaching k_in further in, so that it closes under the stem
        y_knob = -side * (inner + k_in / 2)
        return (f'<geom name={quoteattr(name)} type="box" size="{_f([length / 2, thick / 2, width / 2])}" '
                f'pos="{_f([length / 2, y, 0.0])}" mass="0.002" {surface} rgba="0.9 0.55 0.1 1"/>'
                f'<geom name={quoteattr(f"{link.name}/knob")} type="box" size="{_f([k_h / 2, k_in / 2, width / 2])}" '
                f'pos="{_f([length - k_h / 2, y_knob, 0.0])}" mass="0.0005" {surface} rgba="0.2 0.2 0.2 1"/>')

    def body(name: str, joint: Any | None, depth: int) -> str:
        link = links[name]
        pose = _pose(joint.origin) if joint is not None and joint.origin is not None else ""
        lines = [f'<body name={quoteattr(name)} {pose}>']
        if joint is not None and joint.type in ("revolute", "prismatic") or (
                joint is not None and joint.type == "continuous" and joint.name != "gripper"):
            lines.append(_joint_xml(joint, dyn, counts))
        lines += geoms(link)
        if joint is not None and joint.name in (FINGER_JOINT, MIMIC_FINGER_JOINT):
            lines.append(finger_pad(link, 1.0 if joint.name == FINGER_JOINT else -1.0))
        for cj in children.get(name, []):
            lines.append(body(cj.child, cj, depth + 1))
        lines.append("</body>")
        return "\n".join(lines)

    act = []
    for name in ARM_JOINTS:
        n = counts.get(name, 1)
        act.append(f'<position name="{name}" joint="{name}" kp="{dyn.kp_per_servo * n:.6g}" '
                   f'forcelimited="true" forcerange="{-dyn.stall_torque_nm * n:.6g} {dyn.stall_torque_nm * n:.6g}"/>')
    f_stall = dyn.stall_torque_nm / dyn.horn_radius_m
    act.append(f'<motor name="gripper" joint="{FINGER_JOINT}" gear="1" ctrllimited="true" '
               f'ctrlrange="{-f_stall:.6g} {f_stall:.6g}"/>')
    mimic = next((j for j in robot.joints if j.mimic is not None), None)
    eq = ""
    if mimic is not None:
        eq = (f'<joint joint1="{mimic.name}" joint2="{mimic.mimic.joint}" '
              f'polycoef="{mimic.mimic.offset or 0.0:.6g} {mimic.mimic.multiplier:.6g} 0 0 0" solref="0.005 1"/>')
    return ArmXML(body(roots[0], None, 0), "\n".join(act), eq, (pads[0], pads[1]) if len(pads) == 2 else ("", ""))


def _joint_xml(joint: Any, dyn: ArmDynamics, counts: dict[str, int]) -> str:
    kind = "slide" if joint.type == "prismatic" else "hinge"
    attrs = [f'name="{joint.name}"', f'type="{kind}"', f'axis="{_f(joint.axis)}"']
    lim = joint.limit
    if joint.type != "continuous" and lim is not None and lim.lower is not None and lim.upper is not None:
        attrs.append(f'limited="true" range="{lim.lower:.9g} {lim.upper:.9g}"')
    if joint.name in ARM_JOINTS:
        n = counts.get(joint.name, 1)
        attrs.append(f'damping="{dyn.back_emf_nms * n:.6g}" armature="{dyn.armature_kgm2 * n:.6g}" '
                     f'frictionloss="{dyn.friction_nm * n:.6g}"')
    elif joint.name == FINGER_JOINT:  # the gripper servo's back-EMF and rotor, seen at the finger
        attrs.append(f'damping="{dyn.gripper_damping_nsm:.6g}" '
                     f'armature="{dyn.armature_kgm2 / dyn.horn_radius_m ** 2:.6g}"')
    else:
        attrs.append('damping="1" armature="0.01"')
    return f"<joint {' '.join(attrs)}/>"


__all__ = ["ARM", "ARM_JOINTS", "ArmDynamics", "ArmXML", "COLLIDES_WITH", "FINGER_JOINT", "FRUIT",
           "STEM", "TABLE", "arm_mjcf", "contact_attrs", "servo_counts"]
