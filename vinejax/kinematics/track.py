"""Warm-started IK tracking of a target sequence with a first-order optimiser (optax).

For control loops and soft costs: each target starts from the previous solution, and the cost is
smooth (no log map): ‖p − p_t‖² + w²·(3 − tr(R_tᵀR)) + smoothness·‖q − q_prev‖², minimised by
Adam with a learning rate that decays within each target, every step projected onto the joint
limits. The whole sequence is one ``lax.scan`` (jitted once per sequence length).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vinejax.checks import float_array
from vinejax.errors import InputError
from vinejax.kinematics import _entries as E
from vinejax.kinematics import _lm
from vinejax.kinematics.ik import IKResult, _check_chain, _finite, tool_rotation
from vinejax.kinematics.robot import Chain


def _soft_cost(chain: Chain, q, p_t, R_t, rot_weight: float):
    T, _ = chain.frames([q[i] for i in range(chain.n)])
    pos = sum(E.sub(p_t[i], T.t[i]) ** 2 for i in range(3))
    tr = 0.0
    for k in range(3):
        tr = E.add(tr, E.dot(T.column(k), [R_t[0][k], R_t[1][k], R_t[2][k]]))
    return pos + rot_weight ** 2 * (3.0 - tr)  # 3 − tr = 2(1 − cos θ) ≈ θ²


def _track(chain, rot_weight, steps, method, lr, smoothness, p, R, q0):
    lower, upper, wrap = chain.lower, chain.upper, _lm.full_turn(chain)
    if method == "lbfgs":
        opt = optax.lbfgs(memory_size=5, linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=8))
    else:
        opt = optax.adam(optax.exponential_decay(lr, 1, 0.88))

    def per_target(q_prev, target):
        p_t, R_t = target
        pt = [p_t[i] for i in range(3)]
        Rt = [[R_t[i, j] for j in range(3)] for i in range(3)]

        def loss(q):
            return _soft_cost(chain, q, pt, Rt, rot_weight) + smoothness * jnp.sum((q - q_prev) ** 2)

        value_and_grad = optax.value_and_grad_from_state(loss)

        def step(_, carry):
            q, state = carry
            if method == "lbfgs":
                v, g = value_and_grad(q, state=state)
                upd, state = opt.update(g, state, q, value=v, grad=g, value_fn=loss)
            else:
                upd, state = opt.update(jax.grad(loss)(q), state, q)
            q = jnp.stack(_lm.project(list(q + upd), lower, upper, wrap))
            return q, state

        q, _ = jax.lax.fori_loop(0, steps, step, (q_prev, opt.init(q_prev)))
        qs = [q[i] for i in range(chain.n)]
        T, _ = chain.frames(qs)
        pos_err = jnp.sqrt(sum(E.sub(pt[i], T.t[i]) ** 2 for i in range(3)))
        _, angle = _lm.rotation_error(T, Rt)
        return q, (q, pos_err, angle)

    _, (qs, pe, re) = jax.lax.scan(per_target, q0, (p, R))
    return qs, pe, re


def track_ik(chain: Chain, position, pitch, roll, q0, *, yaw=None, steps_per_target: int = 12,
             method: str = "lbfgs", learning_rate: float = 0.05, smoothness: float = 1e-6,
             rot_weight: float = 0.1, pos_tol: float = 1e-3, rot_tol: float = 1e-2) -> IKResult:
    """Follow targets ``position`` (T, 3) m, ``pitch``/``roll`` (T,) rad from joints ``q0`` (n,).

    Same orientation convention as :func:`solve_ik` (yaw = atan2(y, x) unless ``yaw`` (T,) is
    given). Each target gets ``steps_per_target`` Adam steps starting at ``learning_rate`` (rad per
    step) and decaying by ``decay`` per step; ``smoothness`` (m²/rad²) pulls toward the previous
    solution. Returns :class:`IKResult` over the T targets; success uses the looser ``pos_tol`` /
    ``rot_tol`` of a tracking controller (use :func:`solve_ik` for exact solutions).
    """
    _check_chain(chain)
    p = float_array(position, "position")
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise InputError(f"position must have shape (T, 3), got {p.shape}")
    n_t = len(p)
    ang = {}
    for name, a in (("pitch", pitch), ("roll", roll), ("yaw", yaw)):
        if a is None:
            continue
        a = float_array(a, name)
        if a.ndim > 1 or (a.ndim == 1 and len(a) != n_t):
            raise InputError(f"{name} must be a scalar or have shape ({n_t},), got {a.shape}")
        ang[name] = np.broadcast_to(a, (n_t,))
        _finite(name, ang[name])
    _finite("position", p)
    q0 = float_array(q0, "q0")
    if q0.shape != (chain.n,):
        raise InputError(f"q0 must have shape ({chain.n},), got {q0.shape}")
    _finite("q0", q0)
    R = tool_rotation(ang.get("yaw", np.arctan2(p[:, 1], p[:, 0])), ang["pitch"], ang["roll"])
    if method not in ("lbfgs", "adam"):
        raise InputError(f"method must be 'lbfgs' or 'adam', got {method!r}")
    key = ("track", float(rot_weight), int(steps_per_target), method, float(learning_rate), float(smoothness))
    cache = chain.__dict__.setdefault("_ik_solvers", {})
    if key not in cache:
        cache[key] = jax.jit(partial(_track, chain, *key[1:]))
    q, pe, re = (np.asarray(a) for a in cache[key](
        p.astype(np.float32), R.astype(np.float32), np.clip(q0, chain.lower, chain.upper).astype(np.float32)))
    q = np.clip(q.astype(np.float64), chain.lower, chain.upper)
    return IKResult(q=q, success=(pe <= pos_tol) & (re <= rot_tol), pos_err_m=pe.astype(np.float64),
                    rot_err_rad=re.astype(np.float64), joint_names=chain.joint_names)
