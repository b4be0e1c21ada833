"""Winners only: the same grasp as :func:`~vinejax.geometry.candidates.score_candidates`, found by
scoring the clearance of the few candidates nearest the centre of mass instead of all of them.

The choice rule is lexicographic: among candidates satisfying caging (a) and space (b), the clear
one (c) closest to the centre of mass wins. So the winner is the *first clear candidate in order
of distance* (ties broken by candidate index, as ``argmin`` does in the full scorer). Clearance
over all gripper variants is where the time goes (20 variants x tomatoes x stem segments), and
the winner is usually one of the first few in that order. So:

1. conditions (a), (b) and the distance for every candidate (cheap: junctions only);
2. the ``n`` candidates closest to the centre of mass, in order;
3. clearance for those alone; the first clear one is the winner, exactly.

A truss is *resolved* when one of them is clear, or when it has no more candidates than were
scored (then the least-obstructed fallback among them is exact too, when graded). How many
nearest candidates it takes depends on the trusses: on the benchmark's feature-level trusses
(``vinejax.geometry.toy``) the first 4 settle 99 % of them; on the rendered synthetic trusses
(``vinejax.synth``, pedicels reaching the peduncle near the centre of mass) 4 settle about 65 %
and 32 nearly all. So :func:`plan_winners` runs a *schedule*: 4 nearest on every truss, then 32
on the ones left, then the full scorer on any still left (and on the few with no clear
candidate, whose least-obstructed fallback needs every candidate graded). Its
winners equal the full scorer's on every truss; only the per-candidate arrays of
:class:`~.candidates.GraspBatch` are not produced (use :func:`~vinejax.geometry.plan_batch` for
those, e.g. to draw them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vinejax import devices as devs
from vinejax.errors import InputError
from vinejax.geometry.batch import CANDIDATE_BUCKETS, TrussBatch, bucket
from vinejax.geometry.candidates import (
    WinnerFields,
    caging_and_space,
    candidate_positions,
    clearance,
    distance_to,
    interp_polyline,
    least_obstructed,
    materialize,
    penetration_cap,
    plan_batch_jit,
    reason_code,
    stem_tangent,
)
from vinejax.geometry.com import center_of_mass
from vinejax.geometry.gripper import GripperParams

#: Candidates scored for clearance per truss in each pass of :func:`plan_winners`, nearest the
#: centre of mass first: every truss in the first pass, the unresolved ones in the next. The
#: passes decide clear or not only (no graded penetration: 2-3x cheaper), so a truss with no
#: clear candidate at all goes on to the full scorer for its least-obstructed fallback.
SCHEDULE = (4, 32)
#: Larger batches are planned in equal chunks of at most CHUNK trusses (a multiple of
#: CHUNK_QUANTUM): the working set of a chunk stays in cache (1.5x the throughput of one
#: 100 000-truss call on the 2-core benchmark machine) and large batches share few shapes.
CHUNK = 4096
#: The later passes and the full scorer run on the unresolved trusses in batches padded to one
#: of these sizes, so that their count does not recompile them every call.
RESCORE_BUCKETS = (1, 8, 32, 128, 512, 1024, 2048, CHUNK)


@dataclass(frozen=True)
class GraspWinners(WinnerFields):
    """The winners of a :class:`TrussBatch` (pixels, radians, mm): the winner fields of
    :class:`~vinejax.geometry.candidates.GraspBatch` with the same meaning.

    Attributes:
        found, reason, xy, angle, s, index, com, distance, winner_clear, penetration, opening,
            offset, needed: as in :class:`~vinejax.geometry.candidates.GraspBatch`, ``(B, ...)``.
        resolved: ``(B,)`` bool, settled by nearest-first scoring (False: these trusses need
            more candidates or the full scorer; :func:`plan_winners` has already done that).
    """

    winner_clear: jax.Array
    penetration: jax.Array
    opening: jax.Array
    offset: jax.Array
    needed: jax.Array
    resolved: jax.Array


jax.tree_util.register_dataclass(
    GraspWinners, data_fields=list(GraspWinners.__dataclass_fields__), meta_fields=[])

#: The fields a :class:`GraspWinners` shares with :class:`GraspBatch`.
WINNER_FIELDS = tuple(f for f in GraspWinners.__dataclass_fields__ if f != "resolved")


def nearest_first(key: jax.Array, n: int) -> jax.Array:
    """Indices ``(B, n)`` of the ``n`` smallest entries of ``key (B, C)`` in increasing order,
    ties by lower index (the same tie-break as the full scorer's ``argmin``; ``lax.top_k`` keeps
    equal entries in index order, and is several times faster on CPU than ``n`` rounds of
    ``argmin``). Entries past the finite ones are indices whose key is ``inf``."""
    return jax.lax.top_k(-key, n)[1].astype(jnp.int32)


def score_winners(batch: TrussBatch, gripper: GripperParams, n_nearest: int = SCHEDULE[0],
                  with_penetration: bool = False) -> GraspWinners:
    """Winners by nearest-first clearance (pure; jit it or use :data:`score_winners_jit`).
    Unresolved trusses (``resolved`` False) carry no winner yet: :func:`plan_winners` scores
    them again, with more candidates or in full.

    Args:
        batch: B trusses, px.
        gripper: the gripper (mm, deg; a pytree: new values do not recompile).
        n_nearest: static, usable candidates scored for clearance per truss.
        with_penetration: static; also grade blocked candidates (a pass per gripper variant), so
            that a truss with no clear candidate and at most ``n_nearest`` candidates gets its
            least-obstructed fallback here rather than from the full scorer.
    """
    s, valid, has_pair, needed = candidate_positions(batch, gripper)
    g = gripper
    cap = penetration_cap(g)
    p = interp_polyline(batch.peduncle, batch.peduncle_step, s)                 # (B, C, 2)
    com, has_tomatoes = center_of_mass(batch.centers, batch.radii, batch.tomato_mask)
    p, dist = materialize(p, distance_to(p, com[:, None, :]))
    # Order the candidates in the space windows (valid) by distance; (a) and (b) hold there by
    # construction and are checked on the chosen ones only: the first clear *usable* one in this
    # order is the winner as long as every valid candidate before it was scored.
    n = min(n_nearest, s.shape[1])
    order, = materialize(nearest_first(jnp.where(valid & has_tomatoes[:, None], dist, jnp.inf), n))  # (B, n)
    take = lambda a: jnp.take_along_axis(a, order, axis=1)                   # noqa: E731
    s_n, dist_n = take(s), take(dist)
    caged, spaced = caging_and_space(batch, g, s_n)
    real = take(valid) & caged & spaced & has_tomatoes[:, None]
    xy = jnp.take_along_axis(p, order[..., None], axis=1)                     # (B, n, 2)
    c = clearance(batch, g, xy, *stem_tangent(batch, g, s_n), with_penetration=with_penetration)
    clear = c["clear"] & real
    pen = c["penetration"]
    found_clear = jnp.any(clear, axis=1)
    # Every candidate was scored (or none can win); a window candidate failing (a)/(b) by float
    # rounding at a window end also sends the truss to the full scorer, which decides exactly.
    complete = (jnp.sum(valid, axis=1) <= n) | ~has_tomatoes
    odd = jnp.any(take(valid) & has_tomatoes[:, None] & ~(caged & spaced), axis=1)
    # Fallback (no clear candidate at all): the least-obstructed within the cap, nearest among
    # equals; exact only when complete. The order is by distance, so argmax takes the nearest.
    obstructed, tie = least_obstructed(real, clear, pen, cap)
    j = jnp.where(found_clear, jnp.argmax(clear, axis=1), jnp.argmax(tie, axis=1))[:, None]
    found = found_clear | (complete & jnp.any(obstructed, axis=1))
    fallback_known = with_penetration | (cap <= 0) | ~jnp.any(real, axis=1)
    resolved = (found_clear | (complete & fallback_known)) & ~odd
    pick = lambda a: jnp.where(found, jnp.take_along_axis(a, j, axis=1)[:, 0], 0.0)  # noqa: E731
    # no_space: no candidate in any window (a window holds one as soon as it is >= 0 long).
    reason = reason_code(batch, has_tomatoes, has_pair, jnp.any(valid, axis=1), found)
    index = jnp.take_along_axis(order, j, axis=1)[:, 0]
    return GraspWinners(
        found=found, reason=reason,
        xy=jnp.where(found[:, None], jnp.take_along_axis(xy, j[..., None], axis=1)[:, 0], 0.0),
        angle=pick(c["angle"]), s=pick(s_n), index=jnp.where(found, index, 0).astype(jnp.int32),
        com=com, distance=jnp.where(found, jnp.take_along_axis(dist_n, j, axis=1)[:, 0], jnp.inf),
        winner_clear=found_clear, penetration=pick(pen), opening=pick(c["opening"]),
        offset=pick(c["offset"]), needed=needed, resolved=resolved)


#: Compiled :func:`score_winners` (``n_nearest`` static).
score_winners_jit = jax.jit(score_winners, static_argnames=("n_nearest", "with_penetration"))


def _take_rows(batch: TrussBatch, rows: np.ndarray, n_candidates: int | None = None) -> TrussBatch:
    """Trusses ``rows`` of a batch (NumPy gathers: one copy, not a dispatch per field), with
    ``n_candidates`` candidate slots if given (candidate indices do not depend on it)."""
    sub = jax.tree.map(lambda a: np.asarray(a)[rows], batch)
    return sub if n_candidates is None else dataclasses.replace(sub, n_candidates=n_candidates)


def _padded_chunks(n: int, sizes: tuple[int, ...]) -> list[tuple[int, int, int]]:
    """``(start, stop, padded size)`` of the chunks of ``n`` rows: at most CHUNK each, padded up
    to a size in ``sizes``."""
    return [(i, min(i + CHUNK, n), bucket(min(i + CHUNK, n) - i, sizes)) for i in range(0, n, CHUNK)]


#: Chunk sizes are rounded up to a multiple of this (few compiled shapes, little padding).
CHUNK_QUANTUM = 512


def _score_chunked(batch: TrussBatch, gv: GripperParams, n_nearest: int, mesh=None) -> GraspWinners:
    """:data:`score_winners_jit` over equal chunks of at most CHUNK rows (a multiple of
    CHUNK_QUANTUM, the last one padded by repeating a truss), dispatched asynchronously, then
    gathered as NumPy."""
    b = batch.size
    if b <= CHUNK:
        return jax.device_get(devs.on_rows(score_winners_jit, (batch,), mesh, gv, n_nearest=n_nearest,
                                           sizes=RESCORE_BUCKETS))
    n_chunks = -(-b // CHUNK)
    size = -(-b // n_chunks)
    size = min(CHUNK, -(-size // CHUNK_QUANTUM) * CHUNK_QUANTUM)
    bounds = [(lo, min(lo + size, b)) for lo in range(0, b, size)]
    parts = []
    for lo, hi in bounds:
        if hi - lo == size:   # a view, no gather
            sub = jax.tree.map(lambda a: np.asarray(a)[lo:hi], batch)
        else:
            sub = _take_rows(batch, np.concatenate([np.arange(lo, hi), np.full(size - (hi - lo), lo)]))
        parts.append(devs.on_rows(score_winners_jit, (sub,), mesh, gv, n_nearest=n_nearest))
    parts = jax.device_get(parts)
    return GraspWinners(**{f: np.concatenate([getattr(p, f)[:hi - lo] for p, (lo, hi) in zip(parts, bounds)])
                           for f in GraspWinners.__dataclass_fields__})


def _on_rows(batch: TrussBatch, rows: np.ndarray, n_candidates: int, score, gv: GripperParams,
             mesh=None) -> list[tuple[np.ndarray, object]]:
    """``fn(sub_batch, gv, **kw)`` for ``score = (fn, kw)`` (see :func:`_later_scorers`) on
    trusses ``rows`` in chunks padded to a bucket of :data:`RESCORE_BUCKETS` rows (repeating a
    real truss), with ``n_candidates`` slots; returns ``(rows of the chunk, its result as NumPy,
    padded rows included)`` per chunk."""
    fn, kw = score
    out = []
    for lo, hi, size in _padded_chunks(rows.size, RESCORE_BUCKETS):
        part = rows[lo:hi]
        padded = np.concatenate([part, np.full(size - part.size, part[0])])
        out.append((part, devs.on_rows(fn, (_take_rows(batch, padded, n_candidates),), mesh, gv, **kw)))
    return [(part, jax.device_get(res)) for part, res in out]


def plan_winners(batch: TrussBatch, gripper: GripperParams | None = None,
                 schedule: tuple[int, ...] = SCHEDULE, rescore_full_size: bool = False,
                 devices: devs.Devices = None) -> GraspWinners:
    """The winning grasp of every truss: the winners of :func:`~vinejax.geometry.plan_batch`
    (same rule, same numbers) without scoring the clearance of every candidate. Use it to plan
    many trusses; use ``plan_batch`` when the scored candidate set is wanted (plots).

    Compiled; no recompile for new tomato counts within a padding bucket or a new gripper.
    Batches larger than :data:`CHUNK` run in chunks of that size. The later passes and the full
    scorer run on the unresolved trusses only, in batches padded to one of
    :data:`RESCORE_BUCKETS` rows, so a new count of them compiles at most once per bucket.

    Args:
        batch: B trusses (px), from :func:`~vinejax.geometry.batch.pack_features`.
        gripper: mm; default :meth:`GripperParams.default`.
        schedule: candidates scored per truss in each nearest-first pass (any schedule gives
            the same winners; it trades the passes' cost against the full scorer's).
        rescore_full_size: run the later passes and the full scorer with the batch's own
            candidate count, not the fewest that do: for a control loop, where a one-truss
            batch then runs in the shapes :func:`warm_winners` compiles, and nothing compiles
            later.
        devices: every pass splits its trusses over these local JAX devices (see
            :func:`vinejax.devices.local_devices`; default all of them); the same winners.

    Returns:
        :class:`GraspWinners` of NumPy arrays; ``resolved`` tells which trusses a nearest-first
        pass settled (the others' winners come from the full scorer).
    """
    if not schedule or any(int(n) < 1 for n in schedule):
        raise InputError(f"schedule must be one or more positive candidate counts, got {schedule}")
    gv = gripper if gripper is not None else GripperParams.default()
    mesh = devs.batch_mesh(devices)
    host = _score_chunked(batch, gv, int(schedule[0]), mesh)
    need = int(np.max(host.needed)) if batch.size else 0
    if need > batch.n_candidates:   # packed for a larger L: sample every window, not a prefix
        batch = dataclasses.replace(batch, n_candidates=bucket(need, CANDIDATE_BUCKETS))
        host = _score_chunked(batch, gv, int(schedule[0]), mesh)
    merged = {f: np.array(getattr(host, f)) for f in WINNER_FIELDS}
    resolved = np.array(host.resolved)

    def slots(rows: np.ndarray) -> int:   # candidate slots the neediest of these trusses needs
        if rescore_full_size:
            return batch.n_candidates
        return min(bucket(max(int(merged["needed"][rows].max()), 1), CANDIDATE_BUCKETS), batch.n_candidates)

    *passes, full = _later_scorers(schedule)
    for score in passes + [full]:   # on what is left, until the full scorer settles the rest
        rows = np.flatnonzero(~resolved)
        if rows.size == 0:
            break
        for part, res in _on_rows(batch, rows, slots(rows), score, gv, mesh):
            settled = res.resolved[:part.size] if score is not full else np.ones(part.size, bool)
            for f in WINNER_FIELDS:
                merged[f][part[settled]] = getattr(res, f)[:part.size][settled]
            if score is not full:
                resolved[part[settled]] = True
    return GraspWinners(**merged, resolved=resolved)


def _later_scorers(schedule: tuple[int, ...]) -> list[tuple[Callable[..., Any], dict[str, Any]]]:
    """What :func:`plan_winners` runs, in order, on the trusses the first pass leaves: the later
    nearest-first passes, then the full scorer, each as ``(fn, static keyword arguments)``, called
    ``fn(sub_batch, gripper, **kw)``. The same compiled functions every call (no closures), so
    :func:`vinejax.devices.on_rows` reuses its per-device programs."""
    passes: list[tuple[Callable[..., Any], dict[str, Any]]] = [
        (score_winners_jit, {"n_nearest": int(n), "with_penetration": False}) for n in schedule[1:]]
    return passes + [(plan_batch_jit, {})]


def warm_winners(batch: TrussBatch, gripper: GripperParams | None = None,
                 schedule: tuple[int, ...] = SCHEDULE) -> None:
    """Compile every shape :func:`plan_winners` ``(batch, rescore_full_size=True)`` can run for
    a batch of this size and padding (each pass, the full scorer), so that a control loop
    compiles nothing later."""
    gv = gripper if gripper is not None else GripperParams.default()
    score_winners_jit(batch, gv, n_nearest=int(schedule[0])).found.block_until_ready()
    for score in _later_scorers(schedule):
        _on_rows(batch, np.arange(batch.size), batch.n_candidates, score, gv)
