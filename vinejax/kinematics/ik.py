"""Inverse kinematics by optimisation: batched, jitted, projected Levenberg–Marquardt from several seeds.

Two entry points:

- :func:`solve_ik` — a 5-DoF arm's targets: position + tool pitch and roll, with the yaw set by the
  waist. Convention (Interbotix's): R_tool = Rz(yaw)·Ry(pitch)·Rx(roll), yaw = atan2(y, x), so
  pitch = π/2 points the tool straight down. On the base z axis (x = y = 0) atan2 gives yaw = 0,
  i.e. the solution has the waist at 0 (or π, reaching over); pass ``yaw=`` to choose another.
- :func:`solve_ik_pose` — full 4×4 target poses with per-axis weights (any chain); a zero weight
  frees that axis (e.g. the rotation about the tool's approach axis with ``frame="tool"``).

How: the targets are solved in two passes. Pass 1 runs a few LM iterations from the best of the
closed-form seeds of a PincherX-type arm (see ``seeds.py``) and the caller's ``q_seed``. Targets
that fail go to pass 2: more iterations from every seed (geometric, the caller's, fixed random
ones; for other chains the limits' mid-point instead of geometric seeds, and pass 2 only). Work
is done in row chunks of 16, 256 or 2048, so every batch size reuses the same few executables.
Joint limits are hard bounds (every step is projected onto them), unreachable targets come back
as ``success = False`` with the best (nearest, in the weighted pose error) configuration found,
and nothing is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from vinejax import devices as devs
from vinejax.checks import float_array
from vinejax.errors import InputError
from vinejax.kinematics import _lm, host
from vinejax.kinematics.robot import Chain
from vinejax.kinematics.seeds import detect_planar_arm, planar_arm_seeds

#: Default residual weights: metres for position, and 0.1 m per rad for orientation (1 mrad ≈ 0.1 mm).
DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)


@dataclass(frozen=True)
class IKResult:
    """Solutions of B targets (NumPy arrays).

    ``q`` (B, n) rad/m in ``joint_names`` order, always within the limits; ``success`` (B,) bool:
    within ``pos_tol`` and ``rot_tol``; ``pos_err_m`` (B,) position error, m; ``rot_err_rad`` (B,)
    rotation error (geodesic angle, or the norm over the weighted axes for a partial pose), rad.
    """

    q: np.ndarray
    success: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    joint_names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.q)


def _rzyx(cy, sy, cp, sp, cr, sr) -> tuple:
    """The 9 entries (row-major) of Rz·Ry·Rx from the angles' cosines and sines (floats or arrays)."""
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


def tool_rotation(yaw, pitch, roll) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), (..., 3, 3), from angles (...,) in rad (float64 NumPy)."""
    yaw, pitch, roll = np.broadcast_arrays(
        *(float_array(a, n) for a, n in ((yaw, "yaw"), (pitch, "pitch"), (roll, "roll"))))
    c, s = np.cos, np.sin
    return np.stack(_rzyx(c(yaw), s(yaw), c(pitch), s(pitch), c(roll), s(roll)), axis=-1).reshape(yaw.shape + (3, 3))


# --- the jitted core ---------------------------------------------------------------------------------
#
# Three small compiled functions, each applied in chunks of a few fixed sizes (16, 256, 2048 rows),
# so any batch size reuses the same executables: ``_seeds`` (candidate start configurations),
# ``_rank`` (the best candidate per target by FK cost) and ``_lm_rows`` (LM from one start per row,
# with the iteration count a run-time argument, shared by both passes).

def _seeds(chain: Chain, arm, random_seeds: np.ndarray, p, R, q_seed):
    """Candidate starts (B, S, n): [4 geometric (PincherX-type arms) | limits' mid-point], the
    caller's seed, then ``random_seeds`` (K, n)."""
    dtype, B = p.dtype, p.shape[0]
    out = []
    if arm is not None:
        out.append(planar_arm_seeds(arm, p, R[..., :, 0], R[..., :, 1]).astype(dtype))
    else:
        mid = np.where(np.isfinite(chain.lower) & np.isfinite(chain.upper), 0.5 * (chain.lower + chain.upper), 0.0)
        out.append(jnp.broadcast_to(jnp.asarray(mid, dtype), (B, 1, chain.n)))
    out.append(q_seed[:, None, :])
    if len(random_seeds):
        out.append(jnp.broadcast_to(jnp.asarray(random_seeds, dtype), (B, len(random_seeds), chain.n)))
    return jnp.concatenate(out, axis=1)


def _targets(p, R, lead):
    idx = (slice(None),) + (None,) * lead
    return [p[(*idx, i)] for i in range(3)], [[R[(*idx, i, j)] for j in range(3)] for i in range(3)]


def _rank(chain: Chain, weights, p, R, Q):
    """The candidate (B, S, n) → (B, n) with the lowest weighted pose cost once projected on the
    limits; costs below ``host.RANK_TIE`` tie, and the first of them wins (as on the host path)."""
    p_t, R_t = _targets(p, R, 1)
    qs = _lm.project([Q[..., i] for i in range(chain.n)], chain.lower, chain.upper, _lm.full_turn(chain))
    cost = _lm.pose_cost(chain, qs, p_t, R_t, np.asarray(weights))
    best = jnp.argmin(jnp.where(cost < host.RANK_TIE, 0.0, cost), axis=1)
    return jnp.take_along_axis(jnp.stack(qs, axis=-1), best[:, None, None], axis=1)[:, 0, :]


def _lm_rows(chain: Chain, weights, tool_frame: bool, p, R, q0, iterations):
    """LM from q0 (M, n) toward (p, R) per row → q (M, n), cost, position and rotation errors (M,)."""
    w = float_array(weights, "weights")
    p_t, R_t = _targets(p, R, 0)
    qs, lin = _lm.levenberg_marquardt(chain, [q0[:, i] for i in range(chain.n)], p_t, R_t, weights=w,
                                      iterations=iterations, tool_frame=tool_frame)
    e, dtype = lin.e, p.dtype
    zero = jnp.zeros(p.shape[:1], dtype)
    pos_err = jnp.sqrt(sum((e[i] * e[i] for i in range(3) if w[i] > 0), zero))
    if np.all(w[3:] > 0):
        rot_err = lin.angle
    else:
        rot_err = jnp.sqrt(sum((e[3 + i] * e[3 + i] for i in range(3) if w[3 + i] > 0), zero))
    return jnp.stack(qs, axis=-1), lin.cost, pos_err, rot_err


def _pass1(chain: Chain, arm, weights, tool_frame: bool, p, R, q_seed, has_seed, iterations):
    """Geometric seeds and the caller's → the best one → LM: one dispatch for the common case."""
    Q = _seeds(chain, arm, np.zeros((0, chain.n)), p, R, q_seed)  # (B, 5, n)
    Q = Q.at[:, 4].set(jnp.where(has_seed, Q[:, 4], Q[:, 0]))  # no caller's seed: repeat seed 0
    return _lm_rows(chain, weights, tool_frame, p, R, _rank(chain, weights, p, R, Q), iterations)


def _chunk_size(M: int) -> int:
    return 16 if M <= 16 else 256 if M <= 256 else 2048


def _chunked(fn, arrays, *extra, mesh=None):
    """Apply ``fn`` to row chunks of fixed sizes (the last one padded by repeating row 0), each
    chunk split over ``mesh``'s devices when given; NumPy out."""
    M = len(arrays[0])
    C = _chunk_size(M)
    outs = []
    for start in range(0, M, C):
        part = [a[start:start + C] for a in arrays]
        n = len(part[0])
        if n < C:
            pad = np.zeros(C - n, dtype=np.int64)
            part = [np.concatenate([a, a[pad]]) for a in part]
        res = devs.on_rows(fn, tuple(part), mesh, *extra)
        res = res if isinstance(res, tuple) else (res,)
        outs.append([np.asarray(r)[:n] for r in res])
    cat = tuple(np.concatenate(col) for col in zip(*outs))
    return cat if len(cat) > 1 else cat[0]


class _Solver:
    """Compiled pieces for one chain and one configuration (cached on the chain).

    PincherX-type arms: pass 1 polishes the best geometric seed (or the caller's) with
    ``iterations[0]`` LM steps; targets still failing go to pass 2, which runs ``iterations[1]``
    steps from every seed (4 geometric, the caller's, ``n_random`` random) and keeps the best.
    Other chains: pass 2 directly (mid-point, caller's, random seeds).
    """

    def __init__(self, chain: Chain, weights, tool_frame: bool, iterations: tuple[int, int],
                 n_random: int, geometric: bool = True, rng_seed: int = 0):
        self.chain = chain
        self.arm = detect_planar_arm(chain) if geometric else None
        self.iterations = iterations
        rng = np.random.default_rng(rng_seed)
        lo = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
        hi = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
        random_seeds = rng.uniform(lo, hi, size=(n_random, chain.n))
        self.seeds = jax.jit(partial(_seeds, chain, self.arm, random_seeds))
        self.lm = jax.jit(partial(_lm_rows, chain, tuple(weights), tool_frame))
        if self.arm is not None:
            self.pass1 = jax.jit(partial(_pass1, chain, self.arm, tuple(weights), tool_frame))

    def __call__(self, p, R, q_seed, has_seed, pos_tol, rot_tol, mesh=None):
        n, B = self.chain.n, len(p)
        if self.arm is not None:
            q, cost, pe, re = _chunked(self.pass1, [p, R, q_seed], np.bool_(has_seed), np.int32(self.iterations[0]),
                                      mesh=mesh)
            todo = np.flatnonzero(~((pe <= pos_tol) & (re <= rot_tol)))
        else:
            q = np.zeros((B, n), p.dtype)
            cost = np.full(B, np.inf, p.dtype)
            pe, re = cost.copy(), cost.copy()
            todo = np.arange(B)
        if len(todo):
            Q = _chunked(self.seeds, [p[todo], R[todo], q_seed[todo]], mesh=mesh)  # (T, S, n)
            if not has_seed:  # drop the caller's (zero) slot
                k = 4 if self.arm is not None else 1
                Q = np.concatenate([Q[:, :k], Q[:, k + 1:]], axis=1)
            S = Q.shape[1]
            rows = np.repeat(todo, S)
            q2, c2, pe2, re2 = _chunked(self.lm, [p[rows], R[rows], Q.reshape(-1, n)],
                                        np.int32(self.iterations[1]), mesh=mesh)
            best = np.argmin(c2.reshape(-1, S), axis=1)
            pick = np.arange(len(todo)) * S + best
            better = c2[pick] < cost[todo]
            sel = todo[better]
            q[sel], cost[sel], pe[sel], re[sel] = (a[pick][better] for a in (q2, c2, pe2, re2))
        return q, (pe <= pos_tol) & (re <= rot_tol), pe, re


def _solver(chain: Chain, weights, tool_frame, iterations, n_random, geometric=True) -> _Solver:
    cache = chain.__dict__.setdefault("_ik_solvers", {})
    key = (tuple(np.asarray(weights, np.float64).tolist()), bool(tool_frame), tuple(iterations),
           int(n_random), bool(geometric))
    solver = cache.get(key)
    if solver is None:
        solver = cache[key] = _Solver(chain, *key)
    return solver


# --- input checks ------------------------------------------------------------------------------------

def _finite(name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = f"[{idx[0]}]" if a.ndim else ""
        raise InputError(f"{name}{where} is not finite ({a[tuple(idx)]}); IK targets must be finite numbers")


def _check_chain(chain) -> None:
    if not isinstance(chain, Chain):
        raise InputError(f"solve_ik needs a Chain (robot.chain(link)), got {type(chain).__name__}")


def _seed_array(chain: Chain, q_seed, B: int, dtype):
    if q_seed is None:
        return np.zeros((B, chain.n), dtype), False
    q = float_array(q_seed, "q_seed")
    if q.shape == (chain.n,):
        q = np.broadcast_to(q, (B, chain.n))
    if q.shape != (B, chain.n):
        raise InputError(f"q_seed must have shape ({chain.n},) or ({B}, {chain.n}), got {q.shape}")
    _finite("q_seed", q)
    return np.ascontiguousarray(q, dtype=dtype), True


def _dtype(dtype):
    dt = np.dtype(dtype)
    if dt == np.float64 and not jax.config.jax_enable_x64:
        raise InputError("dtype float64 needs jax_enable_x64 (use `with jax.enable_x64(True):`)")
    if dt not in (np.float32, np.float64):
        raise InputError(f"dtype must be float32 or float64, got {dt}")
    return dt


def solve_ik_pose(chain: Chain, T_target, *, weights=DEFAULT_WEIGHTS, frame: str = "base",
                  q_seed=None, pos_tol: float = 1e-4, rot_tol: float = 1e-3,
                  iterations: tuple[int, int] = (3, 40), n_random: int = 8,
                  geometric_seeds: bool = True, dtype=np.float32, devices: devs.Devices = None) -> IKResult:
    """Full-pose IK: ``T_target`` (B, 4, 4) or (4, 4) base-frame poses of ``chain.tip``.

    ``weights`` (6,): x, y, z (per m) and rotation about x, y, z (per rad) in ``frame`` ("base" or
    "tool"); a zero weight leaves that axis free and out of the errors. ``q_seed`` (n,) or (B, n)
    adds a seed (e.g. the current joint angles). ``iterations`` = (pass 1, pass 2) LM iterations;
    ``n_random`` fixed random seeds in pass 2; ``geometric_seeds=False`` turns the closed-form seeds
    of PincherX-type arms off (the plain multi-start LM, for comparison). ``devices``: the targets
    are split over these local JAX devices (:func:`vinejax.devices.local_devices`; default all).
    Returns an :class:`IKResult` (a (4, 4) input gives unbatched arrays).
    """
    _check_chain(chain)
    T = float_array(T_target, "T_target")
    single = T.shape == (4, 4)
    T = T[None] if single else T
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise InputError(f"T_target must have shape (B, 4, 4) or (4, 4), got {np.shape(T_target)}")
    _finite("T_target", T)
    ortho = np.abs(np.einsum("bji,bjk->bik", T[:, :3, :3], T[:, :3, :3]) - np.eye(3)).max(axis=(1, 2))
    if np.any(ortho > 1e-5) or np.any(np.linalg.det(T[:, :3, :3]) < 0):
        raise InputError(f"T_target[{int(np.argmax(ortho > 1e-5))}] has no rotation matrix in its top-left 3×3")
    w = float_array(weights, "weights")
    if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise InputError(f"weights must be 6 finite non-negative numbers, not all zero; got {weights}")
    if frame not in ("base", "tool"):
        raise InputError(f"frame must be 'base' or 'tool', got {frame!r}")
    res = _solve(chain, T[:, :3, 3], T[:, :3, :3], w, frame == "tool", q_seed, pos_tol, rot_tol,
                 iterations, n_random, geometric_seeds, dtype, devs.batch_mesh(devices))
    return _unbatch(res) if single else res


def solve_ik(chain: Chain, position, pitch, roll, *, yaw=None, q_seed=None, pos_tol: float = 1e-4,
             rot_tol: float = 1e-3, rot_weight: float = 0.1, iterations: tuple[int, int] = (3, 40),
             n_random: int = 8, geometric_seeds: bool = True, dtype=np.float32,
             devices: devs.Devices = None) -> IKResult:
    """IK of a 5-DoF arm's tool: ``position`` (B, 3) m in the base frame, ``pitch``, ``roll`` (B,) rad.

    The target orientation is R = Rz(yaw)·Ry(pitch)·Rx(roll) with yaw = atan2(y, x) of the target
    position (Interbotix's convention for 5-DoF arms; on the z axis yaw = 0) unless ``yaw`` (B,) is
    given. Scalars broadcast; a (3,) position gives unbatched results. ``q_seed`` (n,) or (B, n)
    adds a seed. ``rot_weight`` (m/rad) trades orientation against position for unreachable
    targets. Success: position error ≤ ``pos_tol`` m and rotation error ≤ ``rot_tol`` rad, with
    every joint inside its limits (always). ``iterations``, ``n_random``, ``geometric_seeds``: as
    in :func:`solve_ik_pose`. ``devices``: the targets are split over these local JAX devices
    (:func:`vinejax.devices.local_devices`; default all). Returns :class:`IKResult` (NumPy arrays).
    """
    _check_chain(chain)
    p = float_array(position, "position")
    single = p.shape == (3,)
    p = p[None] if single else p
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"position must have shape (B, 3) or (3,), got {np.shape(position)}")
    B = len(p)
    angles = {}
    for name, a in (("pitch", pitch), ("roll", roll), ("yaw", yaw)):
        if a is None:
            continue
        a = float_array(a, name)
        if a.ndim > 1 or (a.ndim == 1 and len(a) != B):
            raise InputError(f"{name} must be a scalar or have shape ({B},), got {a.shape}")
        angles[name] = a
    if not math.isfinite(float(p.sum()) + sum(float(a.sum()) for a in angles.values())):
        _finite("position", p)   # one sum checks everything; these name the culprit
        for name, a in angles.items():
            _finite(name, np.broadcast_to(a, (B,)))
    if B <= host.HOST_MAX_ROWS:   # a few targets: scalar maths beats a dozen ufunc calls
        R = _few_rotations(p, angles, B)
    else:
        yaw_v = angles["yaw"] if "yaw" in angles else np.arctan2(p[:, 1], p[:, 0])
        R = tool_rotation(yaw_v, np.broadcast_to(angles["pitch"], (B,)), angles["roll"])
    if not (math.isfinite(rot_weight) and rot_weight > 0):
        raise InputError(f"rot_weight must be a positive number, got {rot_weight}")
    w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
    res = _solve(chain, p, R, w, False, q_seed, pos_tol, rot_tol, iterations, n_random, geometric_seeds, dtype,
                 devs.batch_mesh(devices))
    return _unbatch(res) if single else res


def _few_rotations(p: np.ndarray, angles: dict, B: int) -> np.ndarray:
    """:func:`tool_rotation` (B, 3, 3) of B targets ``p`` (B, 3) with ``angles`` (each () or
    (B,)), the yaw atan2(y, x) unless given, in scalar maths."""
    cols = [a.tolist() if a.ndim else [float(a)] * B for a in (angles.get("yaw"), angles["pitch"], angles["roll"])
            if a is not None]
    if "yaw" not in angles:
        cols.insert(0, [math.atan2(y, x) for x, y, _ in p.tolist()])
    rows = [_rzyx(math.cos(y), math.sin(y), math.cos(pt), math.sin(pt), math.cos(r), math.sin(r))
            for y, pt, r in zip(*cols)]
    return np.array(rows).reshape(B, 3, 3)


def _solve(chain, p, R, w, tool_frame, q_seed, pos_tol, rot_tol, iterations, n_random, geometric,
           dtype, mesh=None) -> IKResult:
    dt = _dtype(dtype)
    B = len(p)
    qs, has_seed = _seed_array(chain, q_seed, B, dt)
    solver = _solver(chain, w, tool_frame, iterations, n_random, geometric)
    if B <= host.HOST_MAX_ROWS and solver.arm is not None and not tool_frame and min(w.tolist()) > 0:
        return _solve_on_host(solver, p, R, w, q_seed if has_seed else None, qs, pos_tol, rot_tol, dt)
    q, ok, pe, re = solver(np.ascontiguousarray(p, dt), np.ascontiguousarray(R, dt), qs,
                           np.bool_(has_seed), pos_tol, rot_tol, mesh)
    q = np.clip(q, chain.lower, chain.upper)  # already inside; guards float rounding at the bounds
    return IKResult(q=q, success=ok, pos_err_m=pe, rot_err_rad=re, joint_names=chain.joint_names)


def _solve_on_host(solver: _Solver, p, R, w, q_seed, qs, pos_tol, rot_tol, dt) -> IKResult:
    """A few targets: the closed-form seeds checked in float64 on the host
    (:func:`host.solve_closed_form`); the targets no seed meets exactly go to the batched solver
    (``qs`` the seeds in ``dt``). Same result fields and dtypes as the batched path."""
    chain = solver.chain
    assert solver.arm is not None   # the caller takes this path only for a waist + planar-arm chain
    seeds = None if q_seed is None else np.broadcast_to(np.asarray(q_seed, np.float64), qs.shape).tolist()
    found = host.solve_closed_form(chain, solver.arm, w, p.tolist(), R.tolist(), seeds, pos_tol, rot_tol)
    rest = [i for i, f in enumerate(found) if f is None]
    if not rest:
        q = np.array([f[0] for f in found])
        pe = np.array([f[1] for f in found], dt)
        re = np.array([f[2] for f in found], dt)
        return IKResult(q=q, success=np.array([True] * len(q)), pos_err_m=pe, rot_err_rad=re,
                        joint_names=chain.joint_names)
    q2, ok2, pe2, re2 = solver(np.ascontiguousarray(p[rest], dt), np.ascontiguousarray(R[rest], dt),
                               np.ascontiguousarray(qs[rest]), np.bool_(q_seed is not None), pos_tol, rot_tol)
    B = len(p)
    q, ok = np.zeros((B, chain.n)), np.ones(B, bool)
    pe, re = np.zeros(B, dt), np.zeros(B, dt)
    for i, f in enumerate(found):
        if f is not None:
            q[i], pe[i], re[i] = f
    q[rest], ok[rest], pe[rest], re[rest] = np.clip(q2, chain.lower, chain.upper), ok2, pe2, re2
    return IKResult(q=q, success=ok, pos_err_m=pe, rot_err_rad=re, joint_names=chain.joint_names)


def _unbatch(r: IKResult) -> IKResult:
    return IKResult(r.q[0], r.success[0], r.pos_err_m[0], r.rot_err_rad[0], r.joint_names)
