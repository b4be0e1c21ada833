"""Kinematics on the host for one configuration or a few: float64 Python, no JAX dispatch.

A control loop solves one target at a time, where a JAX call's fixed cost (dispatch, transfers)
is most of the time. Here the chain's FK is generated once as straight-line Python source from
the same folded entry grids the JAX kernels use (``_entries``: constants multiplied out, zeros
dropped), so one FK is a few dozen float operations. On it:

- :func:`fk_rows`: ``T_base_tip`` (B, 4, 4) for ``q`` (B, n), float64.
- :func:`solve_closed_form`: IK of PincherX-type arms (``seeds.PlanarArm``) from the closed-form
  seeds, accepted only when one of them, projected onto the joint limits, already meets the
  target (weighted cost below :data:`RANK_TIE`, errors within the tolerances). The batched
  solver picks the same seed (its ranking treats costs below ``RANK_TIE`` as ties, first seed
  first), so both return the same joints; targets no seed meets exactly go to the batched solver.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from vinejax.kinematics import _entries as E
from vinejax.kinematics._lm import full_turn

if TYPE_CHECKING:
    from vinejax.kinematics.seeds import PlanarArm

#: Seeds whose weighted squared pose error (m², see ``_lm.pose_cost``) is below this count as
#: exact; among them the first in seed order wins, here and in the batched solver's ranking.
#: 1e-12 is 1 µm, or 10 µrad at the default rotation weight of 0.1 m/rad.
RANK_TIE = 1e-12
#: IK calls with at most this many targets take the host path, FK calls with at most
#: FK_HOST_MAX_ROWS configurations (chosen with ``benchmarks/bench_kinematics.py``'s small-batch
#: table: up to there the host path beats the JAX call's fixed cost).
HOST_MAX_ROWS = 16
FK_HOST_MAX_ROWS = 16


class _Program:
    """Straight-line code being generated: one assignment per operation on non-constant values."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, tuple[str, ...]]] = []   # (name, expression, inputs)

    def emit(self, template: str, *args: object) -> "_Sym":
        names = tuple(a.name for a in args if isinstance(a, _Sym))
        name = f"v{len(self.lines)}"
        self.lines.append((name, template.format(*(_text(a) for a in args)), names))
        return _Sym(name, self)

    def source(self, fn_name: str, inputs: list[str], outputs: list[object]) -> str:
        """Python source of ``def fn_name(*inputs): return outputs`` without unused lines."""
        live = {o.name for o in outputs if isinstance(o, _Sym)}
        kept = []
        for name, expr, deps in reversed(self.lines):
            if name in live:
                kept.append(f"    {name} = {expr}")
                live.update(deps)
        body = "\n".join(reversed(kept))
        return (f"def {fn_name}({', '.join(inputs)}):\n{body}\n"
                f"    return ({', '.join(_text(o) for o in outputs)},)\n")


def _text(a: object) -> str:
    return a.name if isinstance(a, _Sym) else repr(float(a))  # type: ignore[arg-type]  # a float   # repr round-trips a float exactly


class _Sym:
    """A generated variable; arithmetic with it emits code (``_entries`` folds the constants)."""

    __slots__ = ("name", "prog")

    def __init__(self, name: str, prog: _Program) -> None:
        self.name, self.prog = name, prog

    def __mul__(self, o): return self.prog.emit("{} * {}", self, o)
    def __rmul__(self, o): return self.prog.emit("{} * {}", o, self)
    def __add__(self, o): return self.prog.emit("{} + {}", self, o)
    def __radd__(self, o): return self.prog.emit("{} + {}", o, self)
    def __sub__(self, o): return self.prog.emit("{} - {}", self, o)
    def __rsub__(self, o): return self.prog.emit("{} - {}", o, self)
    def __neg__(self): return self.prog.emit("-{}", self)


def _generate_fk(chain) -> Callable[..., tuple[float, ...]]:
    """``fk(q_0, ..., q_{n-1}) -> (R00, R01, R02, t0, R10, ..., t2)``: the tip pose, row-major 3×4."""
    prog = _Program()
    inputs = [f"q{i}" for i in range(chain.n)]
    qs = [_Sym(name, prog) for name in inputs]
    T, fixed = E.Frame.identity(), np.eye(4)   # runs of constant transforms multiplied first
    for spec in chain._specs:
        fixed = fixed @ spec.origin
        if not spec.moves:
            continue
        T, fixed = T @ E.Frame.constant(fixed), np.eye(4)
        v = E.add(E.mul(qs[spec.variable], spec.multiplier), spec.offset)
        if spec.is_prismatic:
            T = T @ E.translation_along(spec.axis, v)  # type: ignore[arg-type]  # symbols duck-type arrays
        else:
            T = T @ E.rotation_cos_sin(spec.axis, prog.emit("_cos({})", v), prog.emit("_sin({})", v))
    T = T @ E.Frame.constant(fixed)
    outputs: list[object] = [x for i in range(3) for x in (*T.R[i], T.t[i])]
    namespace = {"_cos": math.cos, "_sin": math.sin}
    source = prog.source("fk", inputs, list(outputs))
    exec(compile(source, f"<fk of {chain.tip}>", "exec"), namespace)
    fk: Callable[..., tuple[float, ...]] = namespace["fk"]  # type: ignore[assignment]
    return fk


def fk_function(chain) -> Callable[..., tuple[float, ...]]:
    """The generated scalar FK of ``chain`` (cached on it); see :func:`_generate_fk`."""
    fn = chain.__dict__.get("_host_fk")
    if fn is None:
        fn = chain.__dict__["_host_fk"] = _generate_fk(chain)
    return fn


_LAST_ROW = (0.0, 0.0, 0.0, 1.0)


def fk_rows(chain, q: np.ndarray) -> np.ndarray:
    """``T_base_tip`` (B, 4, 4) float64 for ``q`` (B, n) rad / m."""
    fk = fk_function(chain)
    return np.array([fk(*row) + _LAST_ROW for row in q.tolist()]).reshape(len(q), 4, 4)


# --- closed-form IK ---------------------------------------------------------------------------------

def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@functools.lru_cache(maxsize=16)
def _arm_constants(arm: PlanarArm) -> tuple[float, ...]:
    """Link angles and lengths of the planar 2-link part (rad, m), and the upper arm's (x, z)."""
    a_arg, b_arg = math.atan2(-arm.upper[1], arm.upper[0]), math.atan2(-arm.fore[1], arm.fore[0])
    la, lb = math.hypot(*arm.upper), math.hypot(*arm.fore)
    return a_arg, b_arg, la, lb, la * math.cos(a_arg), la * math.sin(a_arg)


def planar_seeds(arm: PlanarArm, p, x_axis, y_axis):
    """The four closed-form configurations of ``seeds.planar_arm_seeds`` for one target, in the
    same order, made one at a time (a generator): ``p``, the tool's ``x_axis`` and ``y_axis`` (3
    floats each, base frame) → lists of 5 angles (rad): (waist toward the target, elbow up /
    down), (waist turned by π, up / down)."""
    a_arg, b_arg, la, lb, ca, sa = _arm_constants(arm)
    tx, tz = arm.tool
    psi0 = math.atan2(p[1], p[0])
    for psi in (psi0, _wrap(psi0 + math.pi)):
        c, s = math.cos(psi), math.sin(psi)
        r = c * p[0] + s * p[1]
        pitch = math.atan2(-x_axis[2], c * x_axis[0] + s * x_axis[1])
        sp, cp = math.sin(pitch), math.cos(pitch)
        roll = math.atan2(sp * (c * y_axis[0] + s * y_axis[1]) + cp * y_axis[2], -s * y_axis[0] + c * y_axis[1])
        dx = r - (tx * cp + tz * sp) - arm.shoulder[0]
        dz = p[2] - (-tx * sp + tz * cp) - arm.shoulder[1]
        cos_g = min(max((dx * dx + dz * dz - la * la - lb * lb) / (2 * la * lb), -1.0), 1.0)
        for branch in (1.0, -1.0):
            phi2 = branch * math.acos(cos_g) + a_arg - b_arg
            cx = ca + lb * math.cos(b_arg + phi2)
            cy = sa + lb * math.sin(b_arg + phi2)
            phi1 = math.atan2(-dz, dx) - math.atan2(cy, cx)
            q = (psi, _wrap(phi1), _wrap(phi2), _wrap(pitch - phi1 - phi2), roll)
            yield [v * sg for v, sg in zip(q, arm.sign)]


def _projector(chain) -> Callable[[list[float]], list[float]]:
    """``project(q)`` of ``_lm.project`` on a list of floats: full-turn joints wrapped into
    ``[lower, lower + 2π)``, then every finite bound clipped."""
    lower, upper = chain.lower.tolist(), chain.upper.tolist()
    wrap = full_turn(chain).tolist()
    base = [lo if math.isfinite(lo) else -math.pi for lo in lower]
    two_pi = 2 * math.pi

    def project(q: list[float]) -> list[float]:
        out = []
        for i, v in enumerate(q):
            if wrap[i]:
                v = base[i] + (v - base[i]) % two_pi
            out.append(min(max(v, lower[i]), upper[i]))
        return out

    return project


def pose_errors(T: tuple[float, ...], p, R) -> tuple[list[float], float]:
    """Base-frame residual ``(dx, dy, dz, ωx, ωy, ωz)`` (m, rad) of the generated FK output ``T``
    toward ``p`` (3,) and ``R`` (3×3 nested), with R = exp([ω]) R_T as in ``_lm.rotation_error``,
    and the rotation angle (rad)."""
    r00, r01, r02, t0, r10, r11, r12, t1, r20, r21, r22, t2 = T
    cols = ((r00, r10, r20), (r01, r11, r21), (r02, r12, r22))
    v0 = v1 = v2 = tr = 0.0
    for k in range(3):
        a, b = cols[k], (R[0][k], R[1][k], R[2][k])
        v0 += a[1] * b[2] - a[2] * b[1]
        v1 += a[2] * b[0] - a[0] * b[2]
        v2 += a[0] * b[1] - a[1] * b[0]
        tr += a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    v0, v1, v2 = 0.5 * v0, 0.5 * v1, 0.5 * v2
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    angle = math.atan2(s, 0.5 * (tr - 1.0))
    scale = angle / s if s > 1e-12 else 1.0
    return [p[0] - t0, p[1] - t1, p[2] - t2, v0 * scale, v1 * scale, v2 * scale], angle


def solve_closed_form(chain, arm: PlanarArm, weights, p, R, q_seed, pos_tol: float, rot_tol: float):
    """IK of targets ``p`` (B, 3) m and ``R`` (B, 3, 3) (nested lists of floats) by the
    closed-form seeds, then ``q_seed`` (B, n) rows (or None): the first candidate whose
    projection onto the limits has a weighted cost (``weights`` (6,), base frame) below
    :data:`RANK_TIE` and errors within ``pos_tol`` m / ``rot_tol`` rad.

    Returns per target ``(q (n,) list, position error m, rotation angle rad)`` or None when no
    candidate meets the target exactly (the batched solver then decides).
    """
    fk = fk_function(chain)
    project = chain.__dict__.get("_host_project") or chain.__dict__.setdefault("_host_project", _projector(chain))
    w0, w1, w2, w3, w4, w5 = (float(w) ** 2 for w in weights)
    out = []
    for b in range(len(p)):
        pb, Rb = p[b], R[b]
        cands = planar_seeds(arm, pb, (Rb[0][0], Rb[1][0], Rb[2][0]), (Rb[0][1], Rb[1][1], Rb[2][1]))
        if q_seed is not None:
            cands = itertools.chain(cands, [q_seed[b]])
        found = None
        for q in cands:
            q = project(q)
            (e0, e1, e2, e3, e4, e5), angle = pose_errors(fk(*q), pb, Rb)
            if (w0 * e0 * e0 + w1 * e1 * e1 + w2 * e2 * e2 + w3 * e3 * e3 + w4 * e4 * e4
                    + w5 * e5 * e5) < RANK_TIE:
                pos = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                if pos <= pos_tol and angle <= rot_tol:
                    found = (q, pos, angle)
                break   # the batched ranking takes this seed too: its polish decides
        out.append(found)
    return out
