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
    candidates_needed,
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
from vinejax.geometry.gripper import GripperParams, effective_tomato_radius

#: Candidates scored for clearance per truss in each pass of :func:`plan_winners`, nearest the
#: centre of mass first: every truss in the first pass, the unresolved ones in the next. The
#: passes decide clear or not only (no graded penetration: 2-3x cheaper), so a truss with no
#: clear candidate at all goes on to the full scorer for its least-obstructed fallback.
SCHEDULE = (4, 12, 32)
#: Obstacles a culled pass keeps per truss, those within reach of its candidates
#: (:func:`near_obstacles`): at most NEAR_TOMATOES tomatoes and :func:`near_segments` stem segments.
#: A truss with more is scored again against all of its obstacles (the same winner either way).
NEAR_TOMATOES = 8


def near_segments(n: int) -> int:
    """Stem segments a culled pass over ``n`` candidates per truss keeps: ``16 + 2 n`` rounded
    up to a multiple of 8 (on the rendered synthetic trusses, whose pedicels meet the peduncle
    near the centre of mass, more than that are in reach of under 1 % of the trusses)."""
    return -(-(16 + 2 * n) // 8) * 8


#: At most this fraction of a batch's trusses is left to a first pass of their own with more
#: candidate slots than the others' (:func:`first_pass_slots`).
WIDE_FRACTION = 0.05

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
        ruled_out: ``(B,)`` int32, how many of the nearest candidates are known to be blocked
            where not resolved (a later pass may start there); -1 when none is known (a
            candidate failing (a)/(b) by rounding: the full scorer decides).
    """

    winner_clear: jax.Array
    penetration: jax.Array
    opening: jax.Array
    offset: jax.Array
    needed: jax.Array
    resolved: jax.Array
    ruled_out: jax.Array


jax.tree_util.register_dataclass(
    GraspWinners, data_fields=list(GraspWinners.__dataclass_fields__), meta_fields=[])

#: The fields a :class:`GraspWinners` shares with :class:`GraspBatch`.
WINNER_FIELDS = tuple(f for f in GraspWinners.__dataclass_fields__ if f not in ("resolved", "ruled_out"))


def nearest_first(key: jax.Array, n: int) -> jax.Array:
    """Indices ``(B, n)`` of the ``n`` smallest entries of ``key (B, C)`` in increasing order,
    ties by lower index (the same tie-break as the full scorer's ``argmin``; ``lax.top_k`` keeps
    equal entries in index order, and is several times faster on CPU than ``n`` rounds of
    ``argmin``). Entries past the finite ones are indices whose key is ``inf``."""
    return jax.lax.top_k(-key, n)[1].astype(jnp.int32)


def _first_k(relevant: jax.Array, k: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The first ``k`` True slots of ``relevant (B, M)`` per row: indices ``(B, k)`` int32 (M - 1
    where not real), which of them are real ``(B, k)`` bool, and ``(B,)`` bool whether more
    than ``k`` were True. The j-th True slot of a row is written to output slot j (its running
    count minus one) by one scatter; the others go to a spare slot dropped after it (3x faster
    on XLA's CPU backend than ``lax.top_k`` on a key)."""
    b, m = relevant.shape
    count = jnp.cumsum(relevant.astype(jnp.int32), axis=1)                    # (B, M)
    slot = jnp.where(relevant & (count <= k), count - 1, k) + (k + 1) * jnp.arange(b, dtype=jnp.int32)[:, None]
    idx = jnp.full((b * (k + 1),), m, jnp.int32).at[slot.reshape(-1)].set(
        jnp.broadcast_to(jnp.arange(m, dtype=jnp.int32), (b, m)).reshape(-1)).reshape(b, k + 1)[:, :k]
    return jnp.minimum(idx, m - 1), idx < m, count[:, -1] > k


def _rows_take(a: jax.Array, idx: jax.Array) -> jax.Array:
    """``a[b, idx[b, j]]`` for ``a (B, M, ...)``, ``idx (B, k)``: one gather of rows of the
    flattened array (fast on XLA's CPU backend)."""
    b, m = a.shape[0], a.shape[1]
    return a.reshape((b * m,) + a.shape[2:])[jnp.arange(b, dtype=jnp.int32)[:, None] * m + idx]


def near_obstacles(batch: TrussBatch, gripper: GripperParams, xy: jax.Array, max_tomatoes: int,
                   max_segments: int) -> tuple[TrussBatch, jax.Array]:
    """The batch with only the obstacles that can touch a gripper at the points ``xy (B, X, 2)``
    px, at most ``max_tomatoes`` tomatoes and ``max_segments`` stem segments per truss (the first
    ones in slot order; static sizes, no culling where they hold the padded count).

    Every finger box of every variant lies within ``hypot(w / 2, opening / 2 + thickness)`` of its
    grasp point (the widest opening; rotating the box does not move it further), and the swept
    region grown by the stem margin within ``hypot(w / 2 + m, opening / 2 + thickness + m)``; a
    tomato whose effective disc, or a stem segment that, stays farther than that (plus a pixel
    for float32 rounding) from every point blocks no variant there and contributes no
    penetration (its depth is negative, and penetrations are clipped at 0). So
    :func:`~vinejax.geometry.candidates.clearance` on the returned batch gives the same result at
    those points as on the whole batch, for every truss whose ``overflow`` ``(B,)`` is False
    (more obstacles in reach than kept: the result there is not to be trusted).
    """
    g = gripper
    ppm = batch.px_per_mm[:, None]                                    # (B, 1)
    half_w = 0.5 * g.finger_width_mm
    outer = 0.5 * g.opening_mm + g.finger_thickness_mm
    slack = 1.0                                                       # px
    box = jnp.hypot(half_w, outer) * ppm + slack
    swept = jnp.hypot(half_w + g.stem_margin_mm, outer + g.stem_margin_mm) * ppm + slack
    reach = (effective_tomato_radius(batch.radii, g.finger_depth_mm * ppm, jnp)
             + g.tomato_margin_mm * ppm + box)                        # (B, N)
    px, py = xy[..., 0], xy[..., 1]                                   # (B, X)
    n_tom, n_seg = batch.radii.shape[1], batch.segment_mask.shape[1]
    overflow = jnp.zeros(px.shape[0], bool)
    out: dict[str, jax.Array] = {}
    if max_tomatoes < n_tom:
        cx, cy = batch.centers[..., 0], batch.centers[..., 1]
        near = jnp.zeros(cx.shape, bool)
        for i in range(px.shape[1]):
            dx, dy = cx - px[:, i:i + 1], cy - py[:, i:i + 1]
            near = near | (dx * dx + dy * dy < reach * reach)
        idx, keep, over = _first_k(near & batch.tomato_mask, max_tomatoes)
        out.update(centers=_rows_take(batch.centers, idx), radii=_rows_take(batch.radii, idx),
                   tomato_mask=keep)
        overflow = overflow | over
    if max_segments < n_seg:
        seg = batch.segments
        x0, y0, x1, y1 = seg[:, :, 0, 0], seg[:, :, 0, 1], seg[:, :, 1, 0], seg[:, :, 1, 1]
        dx, dy = x1 - x0, y1 - y0
        inv = 1.0 / jnp.where(dx * dx + dy * dy > 0, dx * dx + dy * dy, 1.0)
        near = jnp.zeros(x0.shape, bool)
        for i in range(px.shape[1]):
            ex, ey = px[:, i:i + 1] - x0, py[:, i:i + 1] - y0
            t = jnp.clip((ex * dx + ey * dy) * inv, 0.0, 1.0)
            qx, qy = ex - t * dx, ey - t * dy
            near = near | (qx * qx + qy * qy < swept * swept)
        idx, keep, over = _first_k(near & batch.segment_mask, max_segments)
        out.update(segments=_rows_take(seg, idx), segment_mask=keep)
        overflow = overflow | over
    # Computed once: XLA would otherwise copy the gathers into every obstacle step.
    out = dict(zip(out, materialize(*out.values()))) if out else out
    return (dataclasses.replace(batch, **out) if out else batch), overflow


def score_winners(batch: TrussBatch, gripper: GripperParams, n_nearest: int = SCHEDULE[0],
                  with_penetration: bool = False, skip: int = 0, cull: bool = True) -> GraspWinners:
    """Winners by nearest-first clearance (pure; jit it or use :data:`score_winners_jit`).
    Unresolved trusses (``resolved`` False) carry no winner yet: :func:`plan_winners` scores
    them again, with more candidates or in full.

    Args:
        batch: B trusses, px.
        gripper: the gripper (mm, deg; a pytree: new values do not recompile).
        n_nearest: static, usable candidates scored for clearance per truss: those of ranks
            ``skip .. skip + n_nearest - 1`` in order of distance to the centre of mass.
        with_penetration: static; also grade blocked candidates (a pass per gripper variant), so
            that a truss with no clear candidate and at most ``n_nearest`` candidates gets its
            least-obstructed fallback here rather than from the full scorer (``skip`` 0 only).
        skip: static; the nearest ``skip`` candidates are taken as known to be blocked (a
            previous pass ruled them out: ``ruled_out`` >= ``skip``); only then are the
            results for ``skip > 0`` right.
        cull: static; score clearance against the obstacles near the scored candidates only
            (:func:`near_obstacles`, :data:`NEAR_TOMATOES` / :func:`near_segments`): the same
            result, except that a truss with more obstacles in reach stays unresolved with
            ``ruled_out = skip`` (score it again with ``cull`` False).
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
    n = max(min(n_nearest, s.shape[1] - skip), 0)
    if n == 0:
        raise InputError(f"no candidates to score past the nearest {skip} of {s.shape[1]}")
    # (sliced after a barrier: XLA turns a sliced top_k into a full sort, 15x slower)
    order = jax.lax.optimization_barrier(
        nearest_first(jnp.where(valid & has_tomatoes[:, None], dist, jnp.inf), skip + n))[:, skip:]   # (B, n)
    take = lambda a: jnp.take_along_axis(a, order, axis=1)                   # noqa: E731
    s_n, dist_n = take(s), take(dist)
    caged, spaced = caging_and_space(batch, g, s_n)
    real = take(valid) & caged & spaced & has_tomatoes[:, None]
    xy = jnp.take_along_axis(p, order[..., None], axis=1)                     # (B, n, 2)
    near, overflow = (near_obstacles(batch, g, xy, NEAR_TOMATOES, near_segments(n)) if cull
                      else (batch, jnp.zeros(s.shape[0], bool)))
    c = clearance(near, g, xy, *stem_tangent(batch, g, s_n), with_penetration=with_penetration)
    clear = c["clear"] & real
    pen = c["penetration"]
    found_clear = jnp.any(clear, axis=1)
    n_usable = jnp.sum(valid & has_tomatoes[:, None], axis=1)
    # Every candidate was scored (or none can win); a window candidate failing (a)/(b) by float
    # rounding at a window end also sends the truss to the full scorer, which decides exactly.
    complete = jnp.sum(valid, axis=1) <= skip + n
    odd = jnp.any(take(valid) & has_tomatoes[:, None] & ~(caged & spaced), axis=1)
    # Fallback (no clear candidate at all): the least-obstructed within the cap, nearest among
    # equals; exact only when complete. The order is by distance, so argmax takes the nearest.
    graded = with_penetration and skip == 0
    obstructed, tie = least_obstructed(real, clear, pen, cap)
    j = jnp.where(found_clear, jnp.argmax(clear, axis=1), jnp.argmax(tie, axis=1))[:, None]
    found = found_clear | (complete & jnp.any(obstructed, axis=1) & graded)
    fallback_known = graded | (cap <= 0) | (n_usable == 0)
    resolved = (found_clear | (complete & fallback_known)) & ~odd & ~overflow
    ruled_out = jnp.where(odd, -1, jnp.where(overflow, skip, skip + n)).astype(jnp.int32)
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
        offset=pick(c["offset"]), needed=needed, resolved=resolved, ruled_out=ruled_out)


#: Compiled :func:`score_winners` (``n_nearest`` static).
score_winners_jit = jax.jit(score_winners, static_argnames=("n_nearest", "with_penetration", "skip", "cull"))


def _take_rows(batch: TrussBatch, rows: np.ndarray, n_candidates: int | None = None) -> TrussBatch:
    """Trusses ``rows`` of a batch (NumPy gathers: one copy, not a dispatch per field), with
    ``n_candidates`` candidate slots if given (candidate indices do not depend on it)."""
    sub = jax.tree.map(lambda a: np.asarray(a)[rows], batch)
    return sub if n_candidates is None else dataclasses.replace(sub, n_candidates=n_candidates)


def _padded_chunks(n: int, sizes: tuple[int, ...]) -> list[tuple[int, int, int]]:
    """``(start, stop, padded size)`` of the chunks of ``n`` rows, each a size in ``sizes`` (at
    most CHUNK): the largest size that fits while padding the rest up to the next size would
    waste more than a quarter of it (and more than 8 rows), then the rest padded (3000 rows:
    2048 + 1024, not one 4096)."""
    out, lo = [], 0
    while lo < n:
        rest = n - lo
        up = bucket(rest, sizes)
        fits = [s for s in sizes if s <= min(rest, CHUNK)]
        if up <= CHUNK and up - rest <= max(0.25 * rest, 8) or not fits:
            size = min(up, CHUNK)
            out.append((lo, min(lo + size, n), size))
            lo += size
        else:
            out.append((lo, lo + fits[-1], fits[-1]))
            lo += fits[-1]
    return out


#: Chunk sizes are rounded up to a multiple of this (few compiled shapes, little padding).
CHUNK_QUANTUM = 512


def _chunks(batch: TrussBatch) -> list[tuple[int, int, TrussBatch]]:
    """``(lo, hi, sub)``: rows ``lo:hi`` of a batch larger than CHUNK in equal chunks of at most
    CHUNK rows (a multiple of CHUNK_QUANTUM, the last one padded by repeating a truss)."""
    b = batch.size
    n_chunks = -(-b // CHUNK)
    size = -(-b // n_chunks)
    size = min(CHUNK, -(-size // CHUNK_QUANTUM) * CHUNK_QUANTUM)
    out = []
    for lo in range(0, b, size):
        hi = min(lo + size, b)
        if hi - lo == size:   # a view, no gather
            sub = jax.tree.map(lambda a: np.asarray(a)[lo:hi], batch)
        else:
            sub = _take_rows(batch, np.concatenate([np.arange(lo, hi), np.full(size - (hi - lo), lo)]))
        out.append((lo, hi, sub))
    return out


def _score_chunked(batch: TrussBatch, gv: GripperParams, n_nearest: int, mesh=None) -> GraspWinners:
    """:data:`score_winners_jit` over :func:`_chunks` (one call up to CHUNK rows), dispatched
    asynchronously, then gathered as NumPy."""
    if batch.size <= CHUNK:
        return jax.device_get(devs.on_rows(score_winners_jit, (batch,), mesh, gv, n_nearest=n_nearest,
                                           sizes=RESCORE_BUCKETS))
    chunks = _chunks(batch)
    parts = jax.device_get([devs.on_rows(score_winners_jit, (sub,), mesh, gv, n_nearest=n_nearest)
                            for _, _, sub in chunks])
    return GraspWinners(**{f: np.concatenate([getattr(p, f)[:hi - lo] for p, (lo, hi, _) in zip(parts, chunks)])
                           for f in GraspWinners.__dataclass_fields__})


def _needed_chunked(batch: TrussBatch, gv: GripperParams, mesh=None) -> np.ndarray:
    """``(B,)`` :func:`~vinejax.geometry.candidates.candidates_needed` in the shapes of
    :func:`_score_chunked` (a new batch size compiles no more than the first pass does)."""
    if batch.size <= CHUNK:
        return np.asarray(devs.on_rows(candidates_needed, (batch,), mesh, gv, sizes=RESCORE_BUCKETS))
    chunks = _chunks(batch)
    parts = jax.device_get([devs.on_rows(candidates_needed, (sub,), mesh, gv) for _, _, sub in chunks])
    return np.concatenate([np.asarray(p)[:hi - lo] for p, (lo, hi, _) in zip(parts, chunks)])


def _on_rows(batch: TrussBatch, rows: np.ndarray, n_candidates: int, score, gv: GripperParams,
             mesh=None) -> list[tuple[np.ndarray, object]]:
    """``fn(sub_batch, gv, **kw)`` for ``score = (fn, kw)`` (see :func:`_scorer`) on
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
    The first pass runs with the candidate slots most trusses need (:func:`first_pass_slots`),
    the few needing more run it again with theirs.

    Args:
        batch: B trusses (px), from :func:`~vinejax.geometry.batch.pack_features`.
        gripper: mm; default :meth:`GripperParams.default`.
        schedule: how many of the nearest candidates are scored per truss after each pass,
            increasing: the first pass scores ``schedule[0]`` on every truss, each later one the
            next ``schedule[i] - schedule[i - 1]`` on the trusses still unresolved (any schedule
            gives the same winners; it trades the passes' cost against the full scorer's).
        rescore_full_size: run every pass and the full scorer with the batch's own
            candidate count, not the fewest that do: for a control loop, where a one-truss
            batch then runs in the shapes :func:`warm_winners` compiles, and nothing compiles
            later.
        devices: every pass splits its trusses over these local JAX devices (see
            :func:`vinejax.devices.local_devices`; default all of them); the same winners.

    Returns:
        :class:`GraspWinners` of NumPy arrays; ``resolved`` tells which trusses a nearest-first
        pass settled (the others' winners come from the full scorer).

    Raises:
        InputError: a schedule that is empty, not positive or not increasing.
    """
    if not schedule or any(int(n) < 1 for n in schedule) or any(b <= a for a, b in zip(schedule, schedule[1:])):
        raise InputError(f"schedule must be increasing positive candidate counts, got {schedule}")
    gv = gripper if gripper is not None else GripperParams.default()
    mesh = devs.batch_mesh(devices)
    first_c = batch.n_candidates
    if batch.size and not rescore_full_size:
        need = _needed_chunked(batch, gv, mesh)
        if need.max() > batch.n_candidates:   # packed for a larger L: sample every window, not a prefix
            batch = dataclasses.replace(batch, n_candidates=bucket(int(need.max()), CANDIDATE_BUCKETS))
        first_c = first_pass_slots(need, batch.n_candidates)
    host = _score_chunked(dataclasses.replace(batch, n_candidates=first_c), gv, int(schedule[0]), mesh)
    if rescore_full_size and batch.size and host.needed.max() > batch.n_candidates:
        # The first pass counts the candidates too (one dispatch less for a control loop's
        # truss): packed for a larger L, it runs again with every window sampled.
        batch = dataclasses.replace(batch, n_candidates=bucket(int(host.needed.max()), CANDIDATE_BUCKETS))
        first_c = batch.n_candidates
        host = _score_chunked(batch, gv, int(schedule[0]), mesh)
    merged = {f: np.array(getattr(host, f)) for f in WINNER_FIELDS}
    resolved = np.array(host.resolved)
    ruled_out = np.array(host.ruled_out)
    wide = np.flatnonzero(host.needed > first_c)   # their first pass saw a prefix of their candidates
    resolved[wide] = False

    def slots(rows: np.ndarray) -> int:   # candidate slots the neediest of these trusses needs
        if rescore_full_size:
            return batch.n_candidates
        return min(bucket(max(int(merged["needed"][rows].max()), 1), CANDIDATE_BUCKETS), batch.n_candidates)

    def settle(rows: np.ndarray, window: tuple[int, int, bool] | None = None) -> None:
        """Score trusses ``rows`` by the pass ``(skip, n, cull)``, or in full (None)."""
        c = slots(rows) if rows.size else 0
        if rows.size == 0 or (window is not None and window[0] >= c):
            return        # nothing left (or no candidate slots past `skip`: in full, below)
        score = _scorer(window, c)
        for part, res in _on_rows(batch, rows, c, score, gv, mesh):
            settled = np.ones(part.size, bool) if window is None else res.resolved[:part.size]
            for f in WINNER_FIELDS:
                merged[f][part[settled]] = getattr(res, f)[:part.size][settled]
            if window is not None:
                resolved[part[settled]] = True
                ruled_out[part] = res.ruled_out[:part.size]

    settle(wide, (0, int(schedule[0]), True))           # their first pass, with all their slots
    for i, (skip, n) in enumerate(_windows(schedule)):   # on the trusses whose nearest `skip` are blocked
        if i > 0:
            settle(np.flatnonzero(~resolved & (ruled_out == skip)), (skip, n, True))
        # too many obstacles in reach to cull: the same candidates against all of them
        settle(np.flatnonzero(~resolved & (ruled_out == skip)), (skip, n, False))
    settle(np.flatnonzero(~resolved))   # the rest, and every fallback, in full
    return GraspWinners(**merged, resolved=resolved, ruled_out=ruled_out)


def first_pass_slots(needed: np.ndarray, n_candidates: int) -> int:
    """Candidate slots of the first pass of :func:`plan_winners`: the fewest of
    :data:`~vinejax.geometry.batch.CANDIDATE_BUCKETS` (at most ``n_candidates``) that hold the
    candidates of all but :data:`WIDE_FRACTION` of the trusses, ``needed (B,)`` each. Its cost
    grows with the slots (placing, distances and ordering of every slot), and a few trusses
    need many more than most (the rest run their first pass again with all of theirs)."""
    for c in CANDIDATE_BUCKETS:
        if c >= n_candidates:
            break
        if np.mean(needed > c) <= WIDE_FRACTION:
            return int(c)
    return int(n_candidates)


def _windows(schedule: tuple[int, ...]) -> list[tuple[int, int]]:
    """``(skip, n)`` of each pass of a schedule: the candidates of ranks ``skip .. skip + n - 1``."""
    bounds = [0, *(int(n) for n in schedule)]
    return [(a, b - a) for a, b in zip(bounds, bounds[1:])]


def _scorer(window: tuple[int, int, bool] | None, n_candidates: int) -> tuple[Callable[..., Any], dict[str, Any]]:
    """What one pass runs, as ``(fn, static keyword arguments)``, called ``fn(sub_batch, gripper,
    **kw)``: the nearest-first pass ``window = (skip, n, cull)`` (``n`` cut to the
    ``n_candidates`` slots), or the full scorer (None). The same compiled functions every call
    (no closures), so :func:`vinejax.devices.on_rows` reuses its per-device programs."""
    if window is None:
        return plan_batch_jit, {}
    skip, n, cull = window
    return score_winners_jit, {"n_nearest": min(n, n_candidates - skip), "skip": skip, "cull": cull}


def warm_winners(batch: TrussBatch, gripper: GripperParams | None = None,
                 schedule: tuple[int, ...] = SCHEDULE) -> None:
    """Compile every shape :func:`plan_winners` ``(batch, rescore_full_size=True)`` can run for
    a batch of this size and padding (each pass, culled and not, and the full scorer), so that a
    control loop compiles nothing later."""
    gv = gripper if gripper is not None else GripperParams.default()
    score_winners_jit(batch, gv, n_nearest=int(schedule[0])).found.block_until_ready()
    c = batch.n_candidates
    windows = [(skip, n, cull) for i, (skip, n) in enumerate(_windows(schedule)) if skip < c
               for cull in ((True, False) if i else (False,))]
    for window in [*windows, None]:
        _on_rows(batch, np.arange(batch.size), c, _scorer(window, c), gv)
