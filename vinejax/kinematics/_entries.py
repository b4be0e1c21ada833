"""Rigid transforms as 3×3 + 3 grids of *entries*, each a Python float (known when tracing) or an array.

Why: a URDF chain is mostly constants (origins, axes, fixed joints). Keeping those as Python floats
while tracing lets zeros and ones drop out of the arithmetic (``0 * x`` is never emitted) and folds
chains of fixed joints into one constant, so the traced FK/Jacobian of a 5-joint arm is a few dozen
element-wise operations on arrays of shape ``(...)`` — which XLA fuses into one loop over the batch.
Every array entry has the batch shape of the joint values; constants are in float64 Python floats
and take the arrays' dtype where they meet (JAX weak typing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

Entry = float | jax.Array

#: Constants this close to 0 or ±1 are snapped to them (rpy round-off like 6e-17); far below 1e-9 m.
_SNAP = 1e-15


def snap(c: float) -> float:
    c = float(c)
    for v in (0.0, 1.0, -1.0):
        if abs(c - v) < _SNAP:
            return v
    return c


def is_const(a: Entry) -> bool:
    return isinstance(a, float)


def mul(a: Entry, b: Entry) -> Entry:
    if is_const(a) and is_const(b):
        return snap(a * b)
    if is_const(a):
        a, b = b, a  # now b may be the constant
    if is_const(b):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0:
            return -a
    return a * b


def add(a: Entry, b: Entry) -> Entry:
    if is_const(a) and is_const(b):
        return snap(a + b)
    if is_const(a) and a == 0.0:
        return b
    if is_const(b) and b == 0.0:
        return a
    return a + b


def neg(a: Entry) -> Entry:
    return -a if not is_const(a) else snap(-a)


def sub(a: Entry, b: Entry) -> Entry:
    return add(a, neg(b))


def dot(xs: Sequence[Entry], ys: Sequence[Entry]) -> Entry:
    acc: Entry = 0.0
    for x, y in zip(xs, ys):
        acc = add(acc, mul(x, y))
    return acc


def cross(a: Sequence[Entry], b: Sequence[Entry]) -> tuple[Entry, Entry, Entry]:
    return (
        sub(mul(a[1], b[2]), mul(a[2], b[1])),
        sub(mul(a[2], b[0]), mul(a[0], b[2])),
        sub(mul(a[0], b[1]), mul(a[1], b[0])),
    )


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class Frame:
    """A rigid transform ``T = [[R, t], [0, 1]]``; ``R[i][j]`` and ``t[i]`` are entries."""

    R: tuple[tuple[Entry, Entry, Entry], ...]
    t: tuple[Entry, Entry, Entry]

    def tree_flatten(self):
        return (self.R, self.t), None

    @classmethod
    def tree_unflatten(cls, _, children):
        R, t = children
        return cls(tuple(tuple(r) for r in R), tuple(t))

    @staticmethod
    def identity() -> Frame:
        return Frame(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 0.0))

    @staticmethod
    def constant(T: np.ndarray) -> Frame:
        T = np.asarray(T, dtype=np.float64)
        R = tuple(tuple(snap(T[i, j]) for j in range(3)) for i in range(3))
        return Frame(R, tuple(snap(T[i, 3]) for i in range(3)))  # type: ignore[arg-type]

    def column(self, j: int) -> tuple[Entry, Entry, Entry]:
        return (self.R[0][j], self.R[1][j], self.R[2][j])

    def rotate(self, v: Sequence[Entry]) -> tuple[Entry, Entry, Entry]:
        return tuple(dot(self.R[i], v) for i in range(3))  # type: ignore[return-value]

    def __matmul__(self, other: Frame) -> Frame:
        cols = [other.column(j) for j in range(3)]
        R = tuple(tuple(dot(self.R[i], cols[j]) for j in range(3)) for i in range(3))
        t = tuple(add(dot(self.R[i], other.t), self.t[i]) for i in range(3))
        return Frame(R, t)  # type: ignore[arg-type]

    @property
    def is_constant(self) -> bool:
        return all(is_const(e) for row in self.R for e in row) and all(is_const(e) for e in self.t)


def barrier(x):
    """Materialise the array entries of a pytree (Frame, list, ...) once, before they are used.

    XLA's CPU fusion otherwise copies the shared FK sub-expressions (sin, cos, products) into every
    consumer fusion and recomputes them there (~20× for a linearised LM step); an optimization
    barrier does not stop that on CPU, but a ``lax.cond`` is a fusion boundary. Both branches return
    the same values (the predicate only has to be unknown at compile time), so the result is exact;
    under ``vmap`` the cond becomes a select of two equal values.
    """
    leaves, tree = jax.tree_util.tree_flatten(x)
    idx = [i for i, a in enumerate(leaves) if not isinstance(a, float)]
    arrays = [leaves[i] for i in idx]
    if not arrays or any(jnp.size(a) == 0 for a in arrays):
        return x
    first = jnp.ravel(arrays[0])[0]
    out = jax.lax.cond(first == first, lambda a: list(a), lambda a: [v * 1 for v in a], arrays)
    for i, a in zip(idx, out):
        leaves[i] = a
    return jax.tree_util.tree_unflatten(tree, leaves)


def rotation_about(axis: np.ndarray, angle: jax.Array, boundary: bool = True) -> Frame:
    """Rotation by ``angle`` (rad, array) about a constant unit ``axis`` (3,)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    if boundary:
        c, s = barrier((c, s))
    return rotation_cos_sin(axis, c, s)


def rotation_cos_sin(axis: np.ndarray, c, s) -> Frame:
    """Rotation about a constant unit ``axis`` (3,) given the cosine ``c`` and sine ``s`` of the
    angle (entries of any kind that support ``*``, ``+``, ``-``)."""
    axis = np.asarray(axis, dtype=np.float64)
    k = int(np.argmax(np.abs(axis)))
    if abs(abs(axis[k]) - 1.0) < 1e-12:  # a principal axis (the common case): no Rodrigues terms
        sgn = float(np.sign(axis[k]))
        s = s if sgn > 0 else -s
        i, j = (k + 1) % 3, (k + 2) % 3
        R: list[list[Entry]] = [[0.0] * 3 for _ in range(3)]
        R[k][k] = 1.0
        R[i][i], R[j][j] = c, c
        R[j][i], R[i][j] = s, -s
        return Frame(tuple(tuple(r) for r in R), (0.0, 0.0, 0.0))  # type: ignore[arg-type]
    # Rodrigues: R = c I + s [a]x + (1 - c) a a^T
    omc = 1.0 - c
    ax = [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            e: Entry = mul(omc, snap(axis[i] * axis[j]))
            e = add(e, mul(s, snap(ax[i][j])))
            if i == j:
                e = add(e, c)
            row.append(e)
        rows.append(tuple(row))
    return Frame(tuple(rows), (0.0, 0.0, 0.0))  # type: ignore[arg-type]


def translation_along(axis: np.ndarray, distance: jax.Array) -> Frame:
    """Translation by ``distance`` (m, array) along a constant unit ``axis`` (3,)."""
    t = tuple(mul(distance, snap(a)) for a in np.asarray(axis, dtype=np.float64))
    return Frame(Frame.identity().R, t)  # type: ignore[arg-type]


def materialize(e: Entry, shape: tuple[int, ...], dtype) -> jax.Array:
    """An entry as an array of ``shape`` and ``dtype``."""
    return jnp.broadcast_to(jnp.asarray(e, dtype=dtype), shape)


def frame_to_matrix(F: Frame, shape: tuple[int, ...], dtype) -> jax.Array:
    """``F`` as ``(*shape, 4, 4)``."""
    rows = [[materialize(F.R[i][j], shape, dtype) for j in range(3)] + [materialize(F.t[i], shape, dtype)]
            for i in range(3)]
    rows.append([materialize(v, shape, dtype) for v in (0.0, 0.0, 0.0, 1.0)])
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
