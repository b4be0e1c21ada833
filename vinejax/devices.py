"""Spread the batch axis of a compiled function over several local JAX devices.

``batch_mesh(devices)`` gives a one-axis :class:`jax.sharding.Mesh` (axis ``"batch"``), or None
when there is one device and nothing to spread. ``on_rows(fn, rows, mesh, *args)`` pads the leading
axis of the ``rows`` arrays (by repeating row 0, a real row: no NaN from the padding) to a multiple
of the device count, places them with ``NamedSharding(mesh, P("batch"))`` so each device holds a
contiguous slice, calls ``fn`` (a ``jax.jit`` function: XLA partitions it along the batch axis) and
cuts the padding off its per-row outputs. With ``mesh=None`` it is a plain call. The functions
sharded this way (the grasp scorers, FK, IK) are row-independent, so every row's result is the
one-device result.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from vinejax.errors import InputError

#: Name of the mesh axis the batch is split over.
BATCH_AXIS = "batch"

#: What a ``devices=`` argument accepts: None (all local devices), a count of local devices,
#: explicit devices, or a one-axis mesh.
Devices = None | int | Sequence[Any] | Mesh


def local_devices(devices: Devices = None) -> tuple[Any, ...]:
    """The devices ``devices`` names: None → every local device of the default backend; ``n`` →
    the first ``n`` of them; a sequence of devices or a mesh → those devices."""
    if isinstance(devices, Mesh):
        return tuple(devices.devices.flat)
    local = jax.local_devices()
    if devices is None:
        return tuple(local)
    if isinstance(devices, bool):
        raise InputError(f"devices={devices}: give a device count, a list of devices or a mesh")
    if isinstance(devices, (int, np.integer)):
        if not 1 <= int(devices) <= len(local):
            raise InputError(f"devices={devices}: this process has {len(local)} local JAX device(s)")
        return tuple(local[:int(devices)])
    out = tuple(devices)   # type: ignore[arg-type]  # a sequence of devices here
    if not out:
        raise InputError("devices is an empty list")
    return out


def batch_mesh(devices: Devices = None) -> Mesh | None:
    """A one-axis mesh ``("batch",)`` over ``devices`` (see :func:`local_devices`), or None for one
    device (the plain, unsharded call)."""
    if isinstance(devices, Mesh):
        if devices.devices.ndim != 1:
            raise InputError(f"a mesh for the batch axis must be one-dimensional, got axes {devices.axis_names}")
        return devices if devices.size > 1 else None
    if devices is None:
        return _all_local_mesh()
    devs = local_devices(devices)
    return Mesh(np.array(devs), (BATCH_AXIS,)) if len(devs) > 1 else None


@functools.cache
def _all_local_mesh() -> Mesh | None:
    """:func:`batch_mesh` of the default (every local device), built once: the process's devices do
    not change, and ``solve_ik`` / ``Chain.fk`` ask for it on every call, the host path included."""
    devs = local_devices(None)
    return Mesh(np.array(devs), (BATCH_AXIS,)) if len(devs) > 1 else None


def padded_rows(n: int, mesh: Mesh | None, sizes: Sequence[int] = ()) -> int:
    """Rows ``n`` is padded to: the smallest of ``sizes`` holding it (next power of two beyond the
    last; ``n`` itself when ``sizes`` is empty), rounded up to a multiple of the device count."""
    m = n
    if sizes:
        m = next((int(s) for s in sizes if n <= s), 2 ** math.ceil(math.log2(max(n, 1))))
    k = 1 if mesh is None else mesh.size
    return max(k, -(-m // k) * k)


def put_rows(tree: Any, mesh: Mesh, rows: int) -> Any:
    """Every array leaf of ``tree`` (same leading size n ≤ ``rows``) padded to ``rows`` by
    repeating row 0 and placed on ``mesh`` split along its leading axis."""
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))

    def place(a):
        a = np.asarray(a)
        if len(a) < rows:
            a = np.concatenate([a, np.repeat(a[:1], rows - len(a), axis=0)])
        return jax.device_put(a, sharding)

    return jax.tree.map(place, tree)


#: Fewest rows per device worth splitting a call of cheap rows for (a grasp pass, an FK chunk):
#: below it every device's share costs less than the transfers and the per-device launch.
MIN_ROWS_PER_DEVICE = 256


def worth_splitting(n: int, n_devices: int, min_rows_per_device: int | None = None) -> bool:
    """Whether ``n`` rows are split over ``n_devices`` (at least ``min_rows_per_device`` each,
    default :data:`MIN_ROWS_PER_DEVICE`)."""
    least = MIN_ROWS_PER_DEVICE if min_rows_per_device is None else min_rows_per_device
    return n_devices > 1 and n >= max(1, least) * n_devices


def on_rows(fn: Callable[..., Any], rows: tuple, mesh: Mesh | None, *args: Any,
            sizes: Sequence[int] = (), min_rows_per_device: int | None = None, **kwargs: Any) -> Any:
    """``fn(*rows, *args, **kwargs)`` with the ``rows`` pytrees' leading axis (n rows) split over
    ``mesh``; ``args``/``kwargs`` are passed as they are (replicated). Rows are padded to
    :func:`padded_rows` ``(n, mesh, sizes)`` (a few bucketed sizes: a new n rarely compiles) and
    every output leaf is cut back to n rows (NumPy arrays). ``mesh=None``, or too few rows to be
    :func:`worth_splitting` (``min_rows_per_device``: 1 where one row is a whole solve): exactly
    ``fn(*rows, *args, **kwargs)``, on the default device."""
    n = len(jax.tree.leaves(rows)[0]) if mesh is not None else 0
    if mesh is None or not worth_splitting(n, mesh.size, min_rows_per_device):
        return fn(*rows, *args, **kwargs)
    m = padded_rows(n, mesh, sizes)
    per_shard = _per_shard(fn, mesh, len(rows), len(args), tuple(sorted(kwargs.items())))
    out = jax.device_get(per_shard(*put_rows(rows, mesh, m), *args))   # cut on the host: no
    cut = lambda a: a[:n] if getattr(a, "ndim", 0) and a.shape[0] == m else a  # noqa: E731  # compile per n
    return out if m == n else jax.tree.map(cut, out)


@functools.lru_cache(maxsize=256)
def _per_shard(fn: Callable[..., Any], mesh: Mesh, n_rows: int, n_args: int, static: tuple) -> Callable[..., Any]:
    """``fn`` run by every device on its own slice of the rows (``shard_map``): the one-device
    program on fewer rows, with nothing exchanged between devices. Left to XLA's partitioner
    instead, anything in ``fn`` that reads one row for the whole batch (``kinematics._entries.barrier``'s
    ``lax.cond`` predicate, a gather) becomes an all-reduce or all-gather, once per LM iteration
    in IK. ``static``: ``fn``'s keyword arguments, (name, value) pairs, closed over."""
    body = functools.partial(fn, **dict(static)) if static else fn
    specs = (PartitionSpec(BATCH_AXIS),) * n_rows + (PartitionSpec(),) * n_args
    return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(BATCH_AXIS),
                                 check_vma=False))
