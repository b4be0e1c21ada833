"""URDF → a static kinematic tree (plain NumPy/Python data), read with yourdfpy.

Works for any URDF whose joints are ``revolute``, ``continuous``, ``prismatic`` or ``fixed``, with
``<mimic>`` joints; ``floating`` and ``planar`` joints are refused. Nothing here is specific to the
PincherX 150.
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinejax.errors import RobotModelError

JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class JointSpec:
    """One URDF joint. ``origin`` (4, 4) maps child-at-zero to parent; ``axis`` (3,) unit, joint frame.

    ``variable`` is the index into the tree's actuated joints that drives this joint (``-1`` for fixed);
    a mimic joint's value is ``multiplier * q[variable] + offset`` (``1, 0`` for a non-mimic joint).
    Limits are in rad or m (``-inf``/``inf`` for continuous joints), velocity in rad/s or m/s.
    """

    name: str
    type: str
    parent: int  # link index
    child: int  # link index
    origin: np.ndarray
    axis: np.ndarray
    variable: int
    multiplier: float
    offset: float
    lower: float
    upper: float
    velocity: float

    @property
    def moves(self) -> bool:
        return self.type != "fixed"

    @property
    def is_prismatic(self) -> bool:
        return self.type == "prismatic"


@dataclass(frozen=True)
class KinematicTree:
    """A robot's links in topological order (``links[0]`` is the root) and its joints.

    ``parent_joint[k]`` is the index of the joint whose child is link ``k`` (``-1`` for the root).
    ``actuated`` lists the joints that have their own variable (moving, not mimic), in URDF order.
    """

    name: str
    links: tuple[str, ...]
    joints: tuple[JointSpec, ...]
    parent_joint: tuple[int, ...]
    actuated: tuple[str, ...]
    lower: np.ndarray  # (n_q,)
    upper: np.ndarray  # (n_q,)
    velocity: np.ndarray  # (n_q,)

    def link_index(self, link: str) -> int:
        try:
            return self.links.index(link)
        except ValueError:
            raise RobotModelError(
                f"unknown link {link!r} in robot {self.name!r}; links are: {', '.join(self.links)}"
            ) from None

    def path_to(self, link: str) -> list[int]:
        """Joint indices from the root to ``link``, root first."""
        k = self.link_index(link)
        path = []
        while self.parent_joint[k] >= 0:
            j = self.parent_joint[k]
            path.append(j)
            k = self.joints[j].parent
        return path[::-1]


def load_tree(source: str | Path | bytes) -> KinematicTree:
    """Parse a URDF file path, or URDF XML given as ``bytes``, into a :class:`KinematicTree`.

    Raises RobotModelError when the file is missing, does not parse, is not a single tree, or uses
    an unsupported joint type.
    """
    import yourdfpy

    label = "URDF text" if isinstance(source, bytes) else str(source)
    if not isinstance(source, bytes):
        if Path(source).is_dir():
            raise RobotModelError(f"URDF path is a folder, not a file: {source}")
        if not Path(source).is_file():
            raise RobotModelError(f"URDF file not found: {source}")
    # yourdfpy logs the XML error and a retry note to stderr before raising; our one line says it.
    yourdfpy_log = logging.getLogger("yourdfpy")
    level = yourdfpy_log.level
    yourdfpy_log.setLevel(logging.CRITICAL)
    try:
        handle = io.BytesIO(source) if isinstance(source, bytes) else str(source)
        urdf = yourdfpy.URDF.load(handle, build_scene_graph=False, load_meshes=False,
                                  build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as e:  # lxml / yourdfpy raise many kinds; the user needs one line
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RobotModelError(f"cannot parse URDF {label}: {msg}") from None
    finally:
        yourdfpy_log.setLevel(level)
    return _tree_from_yourdfpy(urdf, label)


def _tree_from_yourdfpy(urdf, label: str) -> KinematicTree:
    robot = urdf.robot
    link_names = [link.name for link in robot.links]
    if not link_names:
        raise RobotModelError(f"URDF {label} has no links")
    if len(set(link_names)) != len(link_names):
        raise RobotModelError(f"URDF {label} has duplicate link names")
    children: dict[str, list] = {}
    has_parent: dict[str, str] = {}
    for j in robot.joints:
        if j.type not in JOINT_TYPES:
            raise RobotModelError(f"joint {j.name!r} in {label} has unsupported type {j.type!r}")
        for end in (j.parent, j.child):
            if end not in link_names:
                raise RobotModelError(f"joint {j.name!r} in {label} names unknown link {end!r}")
        if j.child in has_parent:
            raise RobotModelError(f"link {j.child!r} in {label} has two parent joints")
        has_parent[j.child] = j.name
        children.setdefault(j.parent, []).append(j)
    roots = [n for n in link_names if n not in has_parent]
    if len(roots) != 1:
        raise RobotModelError(f"URDF {label} is not a single tree: root links {roots}")

    # Breadth-first order: a parent link always comes before its children.
    order, joint_order = [roots[0]], []
    for name in order:
        for j in children.get(name, []):
            order.append(j.child)
            joint_order.append(j)
    if len(order) != len(link_names):
        raise RobotModelError(f"URDF {label} has links not connected to the root {roots[0]!r}")

    by_name = {j.name: j for j in robot.joints}
    actuated = [j.name for j in robot.joints if j.type != "fixed" and j.mimic is None]
    lower, upper, velocity = [], [], []
    for name in actuated:
        lo, hi, vel = _limits(by_name[name])
        lower.append(lo), upper.append(hi), velocity.append(vel)

    def source_of(j, depth=0):  # follow mimic-of-mimic to the actuated joint
        if j.mimic is None:
            return j.name, 1.0, 0.0
        if depth > len(by_name) or j.mimic.joint not in by_name:
            raise RobotModelError(f"joint {j.name!r} in {label} mimics unknown joint {j.mimic.joint!r}")
        src, m, o = source_of(by_name[j.mimic.joint], depth + 1)
        mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
        return src, mult * m, mult * o + off  # value = mult * (m q + o) + off

    link_index = {n: k for k, n in enumerate(order)}
    specs, parent_joint = [], [-1] * len(order)
    for j in joint_order:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=np.float64)
        if j.type == "fixed":
            var, mult, off, axis = -1, 1.0, 0.0, np.zeros(3)
        else:
            src, mult, off = source_of(j)
            if by_name[src].type == "fixed":
                raise RobotModelError(f"joint {j.name!r} in {label} mimics fixed joint {src!r}")
            var = actuated.index(src)
            axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, dtype=np.float64)
            norm = np.linalg.norm(axis)
            if not np.isfinite(norm) or norm < 1e-12:
                raise RobotModelError(f"joint {j.name!r} in {label} has a zero axis")
            axis = axis / norm
        if not np.all(np.isfinite(origin)):
            raise RobotModelError(f"joint {j.name!r} in {label} has a non-finite origin")
        lo, hi, vel = _limits(j) if j.type != "fixed" else (0.0, 0.0, 0.0)
        parent_joint[link_index[j.child]] = len(specs)
        specs.append(JointSpec(j.name, j.type, link_index[j.parent], link_index[j.child], origin, axis,
                               var, mult, off, lo, hi, vel))
    return KinematicTree(
        name=robot.name, links=tuple(order), joints=tuple(specs), parent_joint=tuple(parent_joint),
        actuated=tuple(actuated), lower=np.array(lower, dtype=np.float64),
        upper=np.array(upper, dtype=np.float64), velocity=np.array(velocity, dtype=np.float64),
    )


def _limits(j) -> tuple[float, float, float]:
    lim = j.limit
    vel = float(lim.velocity) if lim is not None and lim.velocity is not None else float("inf")
    if j.type == "continuous" or lim is None or lim.lower is None or lim.upper is None:
        return -float("inf"), float("inf"), vel
    lo, hi = float(lim.lower), float(lim.upper)
    if not lo <= hi:
        raise RobotModelError(f"joint {j.name!r} has lower limit {lo} above upper limit {hi}")
    return lo, hi, vel
