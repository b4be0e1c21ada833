"""Inverse kinematics by optimisation: batched, jitted, projected Levenberg–Marquardt from several seeds.

Two entry points:

- :func:`solve_ik` — a 5-DoF arm's targets: position + tool pitch and roll, with the yaw set by the
  waist. Convention (Interbotix's): R_tool = Rz(yaw)·Ry(pitch)·Rx(roll), yaw = atan2(y, x), so
  pitch = π/2 points the tool straight down. On the base z axis (x = y = 0) atan2 gives yaw = 0,
  i.e. the solution has the waist at 0 (or π, reaching over); pass ``yaw=`` to choose another.
- :func:`solve_ik_pose` — full 4×4 target poses with per-axis weights (any chain); a zero weight
  frees that axis (e.g. the rotation about the tool's approach axis with ``frame="tool"``).

How: the targets are solved in two passes. Pass 1 runs a few LM iterations from the best of the
closed-form seeds of a PincherX-type arm (see ``seeds.py``) plus the caller's ``q_seed`` — or from
the caller's seed, the limits' mid-point and fixed random seeds for other chains. Targets that
fail go to pass 2 (more seeds, more iterations), in chunks of a size fixed by the batch size, so
the same batch size never recompiles. Joint limits are hard bounds (every step is projected onto
them), unreachable targets come back as ``success = False`` with the best (nearest, in the
weighted pose error) configuration found, and nothing is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.errors import InputError
from vinejax.kinematics import _lm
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


def tool_rotation(yaw, pitch, roll) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll), (..., 3, 3), from angles (...,) in rad (float64 NumPy)."""
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (yaw, pitch, roll)))
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R = np.empty(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sp, cp * sr, cp * cr
    return R


# --- the jitted core ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Config:
    weights: tuple[float, ...]
    tool_frame: bool
    iterations: int
    n_random: int
    use_geometric: bool


def _core(chain: Chain, arm, cfg: _Config, random_seeds: np.ndarray, p, R, q_seed, has_seed):
    """p (B, 3), R (B, 3, 3), q_seed (B, n), has_seed () bool → q (B, n), cost, pos_err, rot_err.

    Seeds (B, S, n): geometric (4, when ``arm``), the caller's, the limits' mid-point (no geometric
    seeds), ``random_seeds`` (K, n). With geometric seeds and ``n_random == 0`` only the best seed
    by its initial cost is polished (pass 1); otherwise every seed is and the best result is kept.
    """
    dtype = p.dtype
    B = p.shape[0]
    seeds = []
    if arm is not None and cfg.use_geometric:
        seeds.append(planar_arm_seeds(arm, p, R[..., :, 0], R[..., :, 1]).astype(dtype))
    seeds.append(q_seed[:, None, :])
    if arm is None:
        mid = np.where(np.isfinite(chain.lower) & np.isfinite(chain.upper),
                       0.5 * (chain.lower + chain.upper), 0.0)
        seeds.append(jnp.broadcast_to(jnp.asarray(mid, dtype), (B, 1, chain.n)))
    if cfg.n_random:
        seeds.append(jnp.broadcast_to(jnp.asarray(random_seeds, dtype), (B, cfg.n_random, chain.n)))
    Q = jnp.concatenate(seeds, axis=1)  # (B, S, n)
    w = np.asarray(cfg.weights, dtype=np.float64)
    p_t = [p[:, None, i] for i in range(3)]
    R_t = [[R[:, None, i, j] for j in range(3)] for i in range(3)]

    def run(Q, iterations):
        qs = [Q[..., i] for i in range(chain.n)]
        qs, lin = _lm.levenberg_marquardt(chain, qs, p_t, R_t, weights=w, iterations=iterations,
                                          tool_frame=cfg.tool_frame)
        return jnp.stack(qs, axis=-1), lin

    # Without a caller's seed its slot repeats the first seed (its result can only tie).
    if arm is not None and cfg.use_geometric:
        Q = Q.at[:, 4, :].set(jnp.where(has_seed, Q[:, 4, :], Q[:, 0, :]))
    if arm is not None and cfg.use_geometric and cfg.n_random == 0:
        # polish only the seed with the lowest initial cost (ranked by FK alone)
        Q = jnp.stack(_lm.project([Q[..., i] for i in range(chain.n)], chain.lower, chain.upper,
                                  _lm.full_turn(chain)), axis=-1)
        c0 = _lm.pose_cost(chain, [Q[..., i] for i in range(chain.n)], p_t, R_t, w)
        best = jnp.argmin(c0, axis=1)
        Q = jnp.take_along_axis(Q, best[:, None, None], axis=1)
    Qf, lin = run(Q, cfg.iterations)
    best = jnp.argmin(lin.cost, axis=1)  # (B,)
    pick = lambda a: jnp.take_along_axis(jnp.broadcast_to(a, lin.cost.shape), best[:, None], axis=1)[:, 0]  # noqa: E731
    q = jnp.take_along_axis(Qf, best[:, None, None], axis=1)[:, 0, :]
    e = [pick(jnp.asarray(x, dtype)) for x in lin.e]
    wpos, wrot = w[:3] > 0, w[3:] > 0
    pos_err = jnp.sqrt(sum((e[i] * e[i] for i in range(3) if wpos[i]), jnp.zeros((B,), dtype)))
    if wrot.all():
        rot_err = pick(lin.angle)
    else:
        rot_err = jnp.sqrt(sum((e[3 + i] * e[3 + i] for i in range(3) if wrot[i]), jnp.zeros((B,), dtype)))
    return q, pick(lin.cost), pos_err, rot_err


class _Solver:
    """Compiled passes for one chain and one configuration (cached on the chain)."""

    def __init__(self, chain: Chain, weights, tool_frame: bool, iterations: tuple[int, int],
                 n_random: int, rng_seed: int = 0):
        self.chain = chain
        self.arm = detect_planar_arm(chain)
        rng = np.random.default_rng(rng_seed)
        lo = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
        hi = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
        self.random_seeds = rng.uniform(lo, hi, size=(n_random, chain.n))
        geometric = self.arm is not None
        thorough = _Config(tuple(weights), tool_frame, iterations[1], n_random, geometric)
        # without a geometric seed there is no cheap first pass: pass 1 is the thorough one
        fast = _Config(tuple(weights), tool_frame, iterations[0], 0, True) if geometric else thorough
        self.pass1 = jax.jit(partial(_core, chain, self.arm, fast, self.random_seeds))
        self.pass2 = jax.jit(partial(_core, chain, self.arm, thorough, self.random_seeds))
        self.two_pass = geometric

    def __call__(self, p, R, q_seed, has_seed, pos_tol, rot_tol):
        B = len(p)
        padded = _bucket(B)  # compile once per bucket of batch sizes, not per size
        if padded != B:
            pad = np.zeros(padded - B, dtype=np.int64)
            p, R, q_seed = (np.concatenate([a, a[pad]]) for a in (p, R, q_seed))
        q, cost, pe, re = self._solve_padded(p, R, q_seed, has_seed, pos_tol, rot_tol)
        return q[:B], (pe[:B] <= pos_tol) & (re[:B] <= rot_tol), pe[:B], re[:B]

    def _solve_padded(self, p, R, q_seed, has_seed, pos_tol, rot_tol):
        q, cost, pe, re = (np.array(a) for a in self.pass1(p, R, q_seed, has_seed))
        ok = (pe <= pos_tol) & (re <= rot_tol)
        if self.two_pass and not ok.all():
            B = len(p)
            chunk = _retry_chunk(B)
            bad = np.flatnonzero(~ok)
            for start in range(0, len(bad), chunk):
                idx = bad[start:start + chunk]
                take = np.concatenate([idx, np.repeat(idx[:1], chunk - len(idx))])  # pad to the chunk
                q2, c2, pe2, re2 = (np.array(a) for a in self.pass2(p[take], R[take], q_seed[take], has_seed))
                n = len(idx)
                better = c2[:n] < cost[idx]
                sel = idx[better]
                q[sel], cost[sel], pe[sel], re[sel] = q2[:n][better], c2[:n][better], pe2[:n][better], re2[:n][better]
        return q, cost, pe, re


def _bucket(B: int) -> int:
    """Padded batch size: 16, then powers of two up to 1024, then multiples of 1024 (≤ 10 %
    padding), so a handful of compiled sizes serve every batch (16 targets cost no more than 1)."""
    if B <= 16:
        return 16
    return 1 << (B - 1).bit_length() if B <= 1024 else -(-B // 1024) * 1024


def _retry_chunk(B: int) -> int:
    """Size of the pass-2 batches (padded batch B): 16, or 256 for batches above 4096."""
    return 16 if B <= 4096 else 256


def _solver(chain: Chain, weights, tool_frame, iterations, n_random) -> _Solver:
    cache = chain.__dict__.setdefault("_ik_solvers", {})
    key = (tuple(float(w) for w in weights), bool(tool_frame), tuple(iterations), int(n_random))
    if key not in cache:
        cache[key] = _Solver(chain, *key)
    return cache[key]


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
    q = np.asarray(q_seed, dtype=np.float64)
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
                  dtype=np.float32) -> IKResult:
    """Full-pose IK: ``T_target`` (B, 4, 4) or (4, 4) base-frame poses of ``chain.tip``.

    ``weights`` (6,): x, y, z (per m) and rotation about x, y, z (per rad) in ``frame`` ("base" or
    "tool"); a zero weight leaves that axis free and out of the errors. ``q_seed`` (n,) or (B, n)
    adds a seed (e.g. the current joint angles). ``iterations`` = (pass 1, pass 2) LM iterations.
    Returns an :class:`IKResult` (a (4, 4) input gives unbatched arrays).
    """
    _check_chain(chain)
    T = np.asarray(T_target, dtype=np.float64)
    single = T.shape == (4, 4)
    T = T[None] if single else T
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise InputError(f"T_target must have shape (B, 4, 4) or (4, 4), got {np.shape(T_target)}")
    _finite("T_target", T)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise InputError(f"weights must be 6 finite non-negative numbers, not all zero; got {weights}")
    if frame not in ("base", "tool"):
        raise InputError(f"frame must be 'base' or 'tool', got {frame!r}")
    res = _solve(chain, T[:, :3, 3], T[:, :3, :3], w, frame == "tool", q_seed, pos_tol, rot_tol,
                 iterations, n_random, dtype)
    return _unbatch(res) if single else res


def solve_ik(chain: Chain, position, pitch, roll, *, yaw=None, q_seed=None, pos_tol: float = 1e-4,
             rot_tol: float = 1e-3, rot_weight: float = 0.1, iterations: tuple[int, int] = (3, 40),
             n_random: int = 8, dtype=np.float32) -> IKResult:
    """IK of a 5-DoF arm's tool: ``position`` (B, 3) m in the base frame, ``pitch``, ``roll`` (B,) rad.

    The target orientation is R = Rz(yaw)·Ry(pitch)·Rx(roll) with yaw = atan2(y, x) of the target
    position (Interbotix's convention for 5-DoF arms; on the z axis yaw = 0) unless ``yaw`` (B,) is
    given. Scalars broadcast; a (3,) position gives unbatched results. ``q_seed`` (n,) or (B, n)
    adds a seed. ``rot_weight`` (m/rad) trades orientation against position for unreachable
    targets. Success: position error ≤ ``pos_tol`` m and rotation error ≤ ``rot_tol`` rad, with
    every joint inside its limits (always). Returns :class:`IKResult` (NumPy arrays).
    """
    _check_chain(chain)
    p = np.asarray(position, dtype=np.float64)
    single = p.shape == (3,)
    p = p[None] if single else p
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"position must have shape (B, 3) or (3,), got {np.shape(position)}")
    B = len(p)
    angles = {}
    for name, a in (("pitch", pitch), ("roll", roll), ("yaw", yaw)):
        if a is None:
            continue
        a = np.asarray(a, dtype=np.float64)
        if a.ndim > 1 or (a.ndim == 1 and len(a) != B):
            raise InputError(f"{name} must be a scalar or have shape ({B},), got {a.shape}")
        angles[name] = np.broadcast_to(a, (B,))
    _finite("position", p)
    for name, a in angles.items():
        _finite(name, a)
    yaw_v = angles.get("yaw", np.arctan2(p[:, 1], p[:, 0]))
    R = tool_rotation(yaw_v, angles["pitch"], angles["roll"])
    w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
    if not (np.isfinite(rot_weight) and rot_weight > 0):
        raise InputError(f"rot_weight must be a positive number, got {rot_weight}")
    res = _solve(chain, p, R, w, False, q_seed, pos_tol, rot_tol, iterations, n_random, dtype)
    return _unbatch(res) if single else res


def _solve(chain, p, R, w, tool_frame, q_seed, pos_tol, rot_tol, iterations, n_random, dtype) -> IKResult:
    dt = _dtype(dtype)
    B = len(p)
    qs, has_seed = _seed_array(chain, q_seed, B, dt)
    solver = _solver(chain, w, tool_frame, iterations, n_random)
    q, ok, pe, re = solver(np.ascontiguousarray(p, dt), np.ascontiguousarray(R, dt), qs,
                           np.bool_(has_seed), pos_tol, rot_tol)
    q = np.clip(q, chain.lower, chain.upper)  # already inside; guards float rounding at the bounds
    return IKResult(q=q, success=ok, pos_err_m=pe, rot_err_rad=re, joint_names=chain.joint_names)


def _unbatch(r: IKResult) -> IKResult:
    return IKResult(r.q[0], r.success[0], r.pos_err_m[0], r.rot_err_rad[0], r.joint_names)
