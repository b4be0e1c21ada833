"""Robot and Chain: batched forward kinematics and geometric Jacobians in JAX, from a URDF.

``q`` arrays have the joint variables on the last axis and any leading batch shape ``(...)``.
Transforms are 4×4 ``T_base_link`` (metres). The computations are pure ``jax.numpy``: jittable,
vmappable and differentiable; float32 or float64 follow the dtype of ``q``.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vinejax import devices as devs
from vinejax import paths
from vinejax.errors import InputError
from vinejax.kinematics import _entries as E
from vinejax.kinematics import host
from vinejax.kinematics.urdf import JointSpec, KinematicTree, load_tree


def _as_q(q, n: int, what: str) -> jax.Array:
    # device_put, not jnp.asarray: that compiles a copy for every new shape of NumPy input
    q = q if isinstance(q, jax.Array) else jax.device_put(np.asarray(q))
    if q.ndim == 0 or q.shape[-1] != n:
        raise InputError(f"{what}: joint array must have shape (..., {n}), got {tuple(q.shape)}")
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    return q


def _result_dtype(dtype: np.dtype) -> np.dtype:
    """The dtype :func:`_as_q` gives an array of ``dtype`` (float64 only with x64 enabled)."""
    if dtype.kind != "f":
        return np.dtype(np.float32)
    return np.dtype(jax.dtypes.canonicalize_dtype(dtype))


#: Row counts a sharded :meth:`Chain.fk` pads its configurations to (powers of two beyond).
FK_ROW_SIZES = (16, 256, 2048)


def _joint_frame(spec: JointSpec, value: jax.Array | None) -> E.Frame:
    """Parent→child transform of one joint at ``value`` (``None`` for a fixed joint)."""
    origin = E.Frame.constant(spec.origin)
    if value is None:
        return origin
    if spec.is_prismatic:
        return origin @ E.translation_along(spec.axis, value)
    return origin @ E.rotation_about(spec.axis, value)


def _joint_value(spec: JointSpec, qs) -> jax.Array:
    v = qs[spec.variable]
    if spec.multiplier != 1.0:
        v = v * spec.multiplier
    if spec.offset != 0.0:
        v = v + spec.offset
    return v


class Chain:
    """The joints from the root link to one ``tip`` link.

    Attributes: ``joint_names`` (n,) the actuated joints that move the tip (a mimic joint on the
    path brings in the joint it follows), ``lower``/``upper`` (n,) limits in rad or m (±inf for
    continuous joints), ``velocity`` (n,) limits, ``tip`` the link name, ``q_index`` (n,) positions
    of these joints in ``robot.joint_names``.
    """

    def __init__(self, robot: Robot, tip: str):
        tree = robot.tree
        self.robot = robot
        self.tip = tip
        self._path = [tree.joints[j] for j in tree.path_to(tip)]
        used = sorted({s.variable for s in self._path if s.moves})
        self.q_index = np.array(used, dtype=np.int64)
        self.joint_names: tuple[str, ...] = tuple(tree.actuated[k] for k in used)
        self.lower = tree.lower[self.q_index].copy()
        self.upper = tree.upper[self.q_index].copy()
        self.velocity = tree.velocity[self.q_index].copy()
        self.n = len(used)
        by_name = {s.name: s for s in tree.joints}
        self._is_prismatic = np.array([by_name[tree.actuated[k]].is_prismatic for k in used], dtype=bool)
        local = {k: i for i, k in enumerate(used)}
        # Path joints with their variable renumbered to this chain's q.
        self._specs = [
            JointSpec(s.name, s.type, s.parent, s.child, s.origin, s.axis,
                      local[s.variable] if s.moves else -1, s.multiplier, s.offset,
                      s.lower, s.upper, s.velocity)
            for s in self._path
        ]
        self._fk = jax.jit(self._fk_impl)
        self._jac = jax.jit(self._jacobian_impl)

    def __repr__(self) -> str:
        return f"Chain(tip={self.tip!r}, joints={list(self.joint_names)})"

    # --- entry-level kernels (used by IK too) -----------------------------------------------------
    def frames(self, qs, boundaries: bool = True) -> tuple[E.Frame, list[tuple[E.Frame, JointSpec]]]:
        """Tip frame and, for each moving joint on the path, its frame in the base (at the joint).

        ``qs`` is a sequence of n arrays of the batch shape. The joint frame is taken after the
        joint's origin and before its motion, so its axis and position are those of the joint.
        ``boundaries``: materialise each joint's frame (see ``_entries.barrier``) — needed when
        many outputs share the chain (Jacobians, LM); a single scalar output compiles faster without.
        """
        T = E.Frame.identity()
        moving = []
        for spec in self._specs:
            T = T @ E.Frame.constant(spec.origin)
            if spec.moves:
                moving.append((T, spec))
                value = _joint_value(spec, qs)
                if spec.is_prismatic:
                    motion = E.translation_along(spec.axis, value)
                else:
                    motion = E.rotation_about(spec.axis, value, boundary=boundaries)
                T = T @ motion
                if boundaries:
                    T = E.barrier(T)
        return T, moving

    def tip_and_jacobian(self, qs):
        """Tip frame and the geometric Jacobian as 6 rows × n columns of entries (base frame)."""
        T, moving = self.frames(qs)
        cols: list[list[E.Entry]] = [[0.0] * 6 for _ in range(self.n)]
        for Tj, spec in moving:
            a = Tj.rotate(tuple(float(x) for x in spec.axis))
            if spec.is_prismatic:
                lin, ang = a, (0.0, 0.0, 0.0)
            else:
                r = tuple(E.sub(T.t[i], Tj.t[i]) for i in range(3))
                lin, ang = E.cross(a, r), a
            m = spec.multiplier
            col = cols[spec.variable]
            for i, v in enumerate((*lin, *ang)):
                col[i] = E.add(col[i], E.mul(v, m))
        return T, cols

    # --- public array API -------------------------------------------------------------------------
    def _fk_impl(self, q):
        qs = [q[..., i] for i in range(self.n)]
        T, _ = self.frames(qs)
        return E.frame_to_matrix(T, q.shape[:-1], q.dtype)

    def _jacobian_impl(self, q):
        qs = [q[..., i] for i in range(self.n)]
        _, cols = self.tip_and_jacobian(qs)
        shape = q.shape[:-1]
        J = jnp.stack([jnp.stack([E.materialize(e, shape, q.dtype) for e in col], axis=-1)
                       for col in cols], axis=-1)
        return J

    def fk(self, q, devices: devs.Devices = None) -> jax.Array | np.ndarray:
        """Pose of the tip, ``T_base_tip`` (..., 4, 4), for ``q`` (..., n) in rad / m.

        A NumPy array or list of at most :data:`host.FK_HOST_MAX_ROWS` configurations is computed on
        the host in float64 (no JAX dispatch) and returned as NumPy in the dtype JAX would give.
        Otherwise, outside a trace, the configurations are split over ``devices``
        (:func:`vinejax.devices.local_devices`; default all local devices), padded to a few
        bucketed row counts.
        """
        if not isinstance(q, jax.Array):
            qn = np.asarray(q)
            if (qn.ndim >= 1 and qn.shape[-1] == self.n and qn.size <= host.FK_HOST_MAX_ROWS * self.n
                    and qn.dtype.kind in "fiub" and qn.size):
                T = host.fk_rows(self, qn.reshape(-1, self.n).astype(np.float64))
                return T.reshape(qn.shape[:-1] + (4, 4)).astype(_result_dtype(qn.dtype), copy=False)
        q = _as_q(q, self.n, f"chain to {self.tip}")
        mesh = None if isinstance(q, jax.core.Tracer) else devs.batch_mesh(devices)
        if mesh is None or q.ndim < 2:
            return self._fk(q)
        rows = np.asarray(q).reshape(-1, self.n)
        T = devs.on_rows(self._fk, (rows,), mesh, sizes=FK_ROW_SIZES)   # NumPy: reshaped on the host
        return jax.device_put(T.reshape(q.shape[:-1] + (4, 4)))

    def jacobian(self, q) -> jax.Array:
        """Geometric Jacobian of the tip (..., 6, n): rows vx, vy, vz, wx, wy, wz in the base frame,
        the linear rows for the tip origin."""
        return self._jac(_as_q(q, self.n, f"chain to {self.tip}"))

    def within_limits(self, q, tol: float = 0.0) -> np.ndarray:
        """(...,) bool: every joint within ``[lower - tol, upper + tol]``."""
        q = np.asarray(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    def clip(self, q) -> jax.Array:
        """``q`` clipped into the joint limits."""
        return jnp.clip(q, jnp.asarray(self.lower, q.dtype), jnp.asarray(self.upper, q.dtype))


class Robot:
    """A robot loaded from a URDF.

    ``joint_names`` (n_q,) the actuated joints (moving, not mimic) in URDF order; ``link_names``
    (n_links,) in topological order (root first); ``lower``/``upper``/``velocity`` (n_q,).
    """

    def __init__(self, tree: KinematicTree, source: str = ""):
        self.tree = tree
        self.source = source
        self.name = tree.name
        self.joint_names: tuple[str, ...] = tree.actuated
        self.link_names: tuple[str, ...] = tree.links
        self.lower, self.upper, self.velocity = tree.lower, tree.upper, tree.velocity
        self.n_q = len(self.joint_names)
        self._chains: dict[str, Chain] = {}
        self._fk_all = jax.jit(self._fk_all_impl)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, joints={list(self.joint_names)}, links={len(self.link_names)})"

    def chain(self, link: str) -> Chain:
        """The :class:`Chain` from the root to ``link`` (cached). RobotModelError for an unknown link."""
        if link not in self._chains:
            self.tree.link_index(link)  # raises with the list of links
            self._chains[link] = Chain(self, link)
        return self._chains[link]

    def _fk_all_impl(self, q):
        shape, qs = q.shape[:-1], [q[..., i] for i in range(self.n_q)]
        frames: list[E.Frame] = [E.Frame.identity()] * len(self.link_names)
        for spec in self.tree.joints:  # in topological order
            value = _joint_value(spec, qs) if spec.moves else None
            frames[spec.child] = frames[spec.parent] @ _joint_frame(spec, value)
        return jnp.stack([E.frame_to_matrix(F, shape, q.dtype) for F in frames], axis=-3)

    def fk(self, q) -> jax.Array:
        """Poses of every link, ``T_base_link`` (..., n_links, 4, 4), for ``q`` (..., n_q)."""
        return self._fk_all(_as_q(q, self.n_q, f"robot {self.name}"))

    def link_pose(self, q, link: str) -> jax.Array | np.ndarray:
        """Pose of ``link`` (..., 4, 4) for the robot's full ``q`` (..., n_q)."""
        q = _as_q(q, self.n_q, f"robot {self.name}")
        ch = self.chain(link)
        return ch.fk(q[..., ch.q_index])

    def link_jacobian(self, q, link: str) -> jax.Array:
        """Geometric Jacobian of ``link`` (..., 6, n_q) for the full ``q``; zero columns for joints
        that do not move it."""
        q = _as_q(q, self.n_q, f"robot {self.name}")
        ch = self.chain(link)
        Jc = ch.jacobian(q[..., ch.q_index])
        J = jnp.zeros((*q.shape[:-1], 6, self.n_q), dtype=Jc.dtype)
        return J.at[..., ch.q_index].set(Jc)

    @cached_property
    def home(self) -> np.ndarray:
        """(n_q,) zeros clipped into the limits (the PincherX 150's home pose is all zeros)."""
        return np.clip(np.zeros(self.n_q), self.lower, self.upper)


_cache: dict[str, Robot] = {}


def load_robot(urdf_path: str | Path | None = None) -> Robot:
    """Load (and cache) a robot from a URDF file; default: the PincherX 150 (``paths.PX150_URDF``).

    Raises RobotModelError if the file is missing, does not parse, or is not a supported tree.
    """
    path = Path(urdf_path) if urdf_path is not None else paths.PX150_URDF
    key = str(path.resolve()) if path.exists() else str(path)
    if key not in _cache:
        _cache[key] = Robot(load_tree(path), source=str(path))
    return _cache[key]


def robot_from_urdf_string(xml: str | bytes) -> Robot:
    """A robot from URDF XML text (not cached)."""
    data = xml.encode() if isinstance(xml, str) else xml
    return Robot(load_tree(data), source="<string>")
