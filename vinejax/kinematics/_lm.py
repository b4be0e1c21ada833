"""Levenberg–Marquardt on entry grids: pose residuals, normal equations and an unrolled Cholesky.

Arrays here have the shape ``(B, S)`` (targets × seeds) or broadcast to it; the chain's constant
structure (zeros in axes, Jacobian columns, ...) stays folded (see ``_entries``). Each iteration is
one FK + Jacobian of the candidate step, accepted only if the weighted cost drops (else the damping
grows and the previous linearisation is kept), so a step never makes a solution worse.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.kinematics import _entries as E

_TINY = 1e-30


def rotation_error(R: E.Frame, R_t) -> tuple[list, jax.Array]:
    """Rotation vector ω (base frame) with R_t = exp([ω]) R, and its angle (rad).

    ``R`` is the current frame, ``R_t`` a 3×3 nested list of target entries.
    """
    cols = [R.column(k) for k in range(3)]
    tcols = [(R_t[0][k], R_t[1][k], R_t[2][k]) for k in range(3)]
    v = [0.0, 0.0, 0.0]
    tr: E.Entry = 0.0
    for c, t in zip(cols, tcols):
        x = E.cross(c, t)
        v = [E.add(v[i], x[i]) for i in range(3)]
        tr = E.add(tr, E.dot(c, t))
    v = [0.5 * vi for vi in v]  # sin(θ) · axis
    s = jnp.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    angle = jnp.arctan2(s, 0.5 * (tr - 1.0))
    # θ / sin θ, finite everywhere (→ 1 at θ = 0; at θ ≈ π the axis is ill-defined anyway)
    scale = jnp.where(s > 1e-12, angle / jnp.maximum(s, 1e-12), 1.0)
    return [vi * scale for vi in v], angle


@dataclass(frozen=True)
class Linearization:
    cost: jax.Array  # weighted squared residual
    A: dict  # (i, j) with i >= j -> entry, J^T W^2 J
    g: list  # J^T W^2 e
    e: list  # unweighted residual: 3 position (m) + 3 rotation (rad), in the error frame
    angle: jax.Array  # full rotation error (rad)


def linearize(chain, qs, p_t, R_t, weights: np.ndarray, tool_frame: bool) -> Linearization:
    T, cols = chain.tip_and_jacobian(qs)
    e_pos = [E.sub(p_t[i], T.t[i]) for i in range(3)]
    e_rot, angle = rotation_error(T, R_t)
    e = e_pos + e_rot
    if tool_frame:  # express residual and Jacobian rows in the current tool frame: R^T (.)
        Rt = [T.column(k) for k in range(3)]
        e = [E.dot(Rt[k], e[:3]) for k in range(3)] + [E.dot(Rt[k], e[3:]) for k in range(3)]
        cols = [[E.dot(Rt[k], c[:3]) for k in range(3)] + [E.dot(Rt[k], c[3:]) for k in range(3)]
                for c in cols]
    w = [float(x) for x in weights]
    we = [E.mul(e[r], w[r]) for r in range(6)]
    cost = 0.0
    for r in range(6):
        cost = E.add(cost, E.mul(we[r], we[r]))
    n = len(cols)
    Jw = [[E.mul(cols[i][r], w[r]) for r in range(6)] for i in range(n)]
    A = {(i, j): E.dot(Jw[i], Jw[j]) for i in range(n) for j in range(i + 1)}
    g = [E.dot(Jw[i], we) for i in range(n)]
    return Linearization(cost, A, g, e, angle)


def cholesky_solve(A: dict, g: list, damping: jax.Array) -> list:
    """Solve (A + damping·I) x = g for symmetric A given as its lower triangle."""
    n = len(g)
    L: dict = {}
    for j in range(n):
        s = E.add(A[(j, j)], damping)
        for k in range(j):
            s = E.sub(s, E.mul(L[(j, k)], L[(j, k)]))
        d = jnp.sqrt(jnp.maximum(s, _TINY))
        L[(j, j)] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            s = A[(i, j)]
            for k in range(j):
                s = E.sub(s, E.mul(L[(i, k)], L[(j, k)]))
            L[(i, j)] = E.mul(s, inv)
    y = [0.0] * n
    for i in range(n):
        s = g[i]
        for k in range(i):
            s = E.sub(s, E.mul(L[(i, k)], y[k]))
        y[i] = s / L[(i, i)]
    x = [0.0] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = E.sub(s, E.mul(L[(k, i)], x[k]))
        x[i] = s / L[(i, i)]
    return x


def _select(mask, a, b):
    if E.is_const(a) and E.is_const(b) and a == b:
        return a
    return jnp.where(mask, a, b)


def full_turn(chain) -> np.ndarray:
    """(n,) bool: revolute joints whose range covers a full turn (wrapped instead of clipped)."""
    return np.array([(not chain._is_prismatic[i]) and (chain.upper[i] - chain.lower[i] >= 2 * np.pi - 1e-9)
                     for i in range(chain.n)])


def project(qs, lower: np.ndarray, upper: np.ndarray, wrap: np.ndarray) -> list:
    """Joint limits as hard bounds: full-turn joints wrapped into [lower, lower + 2π), others clipped."""
    out = []
    for i, q in enumerate(qs):
        if wrap[i]:
            lo = float(lower[i]) if np.isfinite(lower[i]) else -np.pi
            q = lo + jnp.mod(q - lo, 2 * np.pi)
        if np.isfinite(lower[i]) or np.isfinite(upper[i]):
            q = jnp.clip(q, float(lower[i]), float(upper[i]))
        out.append(q)
    return out


def _materialize(lin: Linearization, shape, dtype) -> tuple:
    m = lambda x: E.materialize(x, shape, dtype)  # noqa: E731
    keys = sorted(lin.A)
    return (m(lin.cost), tuple(m(lin.A[k]) for k in keys), tuple(m(x) for x in lin.g),
            tuple(m(x) for x in lin.e), m(lin.angle)), keys


def levenberg_marquardt(chain, qs, p_t, R_t, *, weights, iterations: int, tool_frame: bool = False,
                        mu0: float = 1.0, floor: float = 1e-9):
    """Run ``iterations`` projected LM steps from joint arrays ``qs`` (n arrays, same shape).

    Damping λ = μ·cost + floor (Yamashita–Fukushima style: large while far away, vanishing near a
    solution so the last steps are Gauss–Newton); μ shrinks ×1/3 on an accepted step and grows ×4
    on a rejected one. The loop is a ``lax.fori_loop`` whose body is one FK + Jacobian (of the
    candidate, accepted only if the cost drops) and one Cholesky solve, so the compiled program
    stays small; the first trip evaluates the start. Returns the final joint arrays and the
    :class:`Linearization` there (entries materialised as arrays).
    """
    lower, upper, wrap = chain.lower, chain.upper, full_turn(chain)
    shape = jnp.broadcast_shapes(*(jnp.shape(q) for q in qs), *(jnp.shape(x) for x in p_t))
    dtype = qs[0].dtype
    cand0 = tuple(jnp.broadcast_to(q, shape) for q in project(qs, lower, upper, wrap))
    keys = sorted((i, j) for i in range(chain.n) for j in range(i + 1))
    z = jnp.zeros(shape, dtype)
    state0 = (jnp.full(shape, jnp.inf, dtype), tuple(z for _ in keys), tuple(z for _ in range(chain.n)),
              tuple(z for _ in range(6)), z)

    def body(_, carry):
        qs, cand, state, mu = carry
        new, _ = _materialize(linearize(chain, cand, p_t, R_t, weights, tool_frame), shape, dtype)
        ok = new[0] < state[0]
        qs = tuple(jnp.where(ok, c, q) for c, q in zip(cand, qs))
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state)
        mu = jnp.clip(jnp.where(ok, mu * (1.0 / 3.0), mu * 4.0), 1e-6, 1e6)
        cost, A, g, _, _ = state
        dq = cholesky_solve(dict(zip(keys, A)), list(g), mu * cost + floor)
        cand = tuple(project([q + jnp.where(jnp.isfinite(d), d, 0.0) for q, d in zip(qs, dq)],
                             lower, upper, wrap))
        return qs, cand, state, mu

    mu = jnp.full(shape, mu0 * 3.0, dtype)  # the first (always accepted) trip divides by 3
    # ``iterations`` may be a traced integer: one executable serves every iteration count
    qs, _, state, _ = jax.lax.fori_loop(0, iterations + 1, body, (cand0, cand0, state0, mu))
    cost, A, g, e, angle = state
    return list(qs), Linearization(cost, dict(zip(keys, A)), list(g), list(e), angle)


def pose_cost(chain, qs, p_t, R_t, weights: np.ndarray) -> jax.Array:
    """Weighted squared pose error from FK only (base-frame residual), for ranking seeds."""
    T, _ = chain.frames(qs, boundaries=False)
    e = [E.sub(p_t[i], T.t[i]) for i in range(3)] + rotation_error(T, R_t)[0]
    cost = 0.0
    for r in range(6):
        cost = E.add(cost, E.mul(E.mul(e[r], e[r]), float(weights[r]) ** 2))
    return cost
