"""Grasp planning throughput: JAX (jit + vmap) against the plain NumPy reference, same run.

Two JAX figures per batch size: the full scorer (every candidate scored, the whole candidate set
returned: `plan_batch`) and the winners-only planner (`plan_winners`: the same winners, checked
here, from the candidates nearest the centre of mass, the unresolved few re-scored in full).
Trusses are random truss *features* (vinejax.geometry.toy: 3-10 tomatoes, pedicels, curved stem);
1000 distinct trusses are packed once (natural padding buckets) and tiled to the batch size B. The JAX time is the median
of several calls after compilation (compile time reported separately); the NumPy reference is
timed per truss on a subset and extrapolated linearly to B (it is a per-truss loop).

    python benchmarks/bench_grasp.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.geometry import GripperParams, pack_features, plan_winners
from vinejax.geometry.candidates import gripper_vector, plan_batch_jit
from vinejax.geometry.reference import reference_plan
from vinejax.geometry.winners import score_winners_jit
from vinejax.geometry.toy import random_truss


def tile(batch, b):
    reps = -(-b // batch.size)
    return jax.tree.map(lambda a: jnp.concatenate([a] * reps, axis=0)[:b], batch)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller batches, fewer repeats")
    args = ap.parse_args()
    sizes = [1, 100, 10_000] if args.quick else [1, 100, 10_000, 100_000]
    repeats = 3 if args.quick else 7
    n_unique = 200 if args.quick else 1000
    g = GripperParams.default()
    gv = gripper_vector(g)

    t0 = time.perf_counter()
    feats = [random_truss(i) for i in range(n_unique)]
    base = pack_features(feats)
    pack_us = (time.perf_counter() - t0) / n_unique * 1e6
    sh = base.shapes
    print(f"padded sizes per truss: N={sh['N']} tomatoes, K={sh['K']} stem samples, J={sh['J']} "
          f"junctions, S={sh['S']} stem segments, C={sh['C']} candidates (1 mm apart)")
    print(f"features generation + packing (NumPy, not timed below): {pack_us:.0f} us/truss")

    # NumPy reference: per-truss loop, timed on a subset.
    n_ref = 3 if args.quick else 10
    ts = []
    for i in range(n_ref):
        t = base.truss(i)
        t0 = time.perf_counter()
        reference_plan(t, g)
        ts.append(time.perf_counter() - t0)
    ref_s = statistics.median(ts)
    print(f"NumPy reference: {ref_s * 1e3:.1f} ms/truss (median of {n_ref} trusses)\n")

    print(f"{'B':>8} | {'compile s':>9} | {'full set /s':>11} | {'winners /s':>10} | {'resolved':>8} | "
          f"{'CPU s/call':>10} | {'NumPy /s':>8} | {'speed-up':>8}")
    print("-" * 96)
    for b in sizes:
        batch = tile(base, b)
        reps = repeats if b < 100_000 else max(3, repeats // 2)
        t0 = time.perf_counter()
        compiled = plan_batch_jit.lower(batch, gv).compile()
        compile_s = time.perf_counter() - t0
        full = compiled(batch, gv)
        full.found.block_until_ready()
        full_runs = []
        for _ in range(reps):
            t0 = time.perf_counter()
            compiled(batch, gv).found.block_until_ready()
            full_runs.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        won = plan_winners(batch, g)        # first call: compiles (and the re-scoring bucket)
        compile_w = time.perf_counter() - t0
        same = all(np.array_equal(np.asarray(getattr(full, f)), getattr(won, f))
                   for f in ("found", "index", "reason", "winner_clear", "opening", "offset"))
        if not same:
            raise SystemExit("winners-only planner disagrees with the full scorer")
        runs, cpu = [], []
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            plan_winners(batch, g)
            runs.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        full_rate, win_rate, ref_rate = b / statistics.median(full_runs), b / statistics.median(runs), 1.0 / ref_s
        print(f"{b:>8} | {compile_s:>4.1f}/{compile_w:<4.1f} | {full_rate:>11.0f} | {win_rate:>10.0f} | "
              f"{100 * won.resolved.mean():>7.1f}% | {statistics.median(cpu):>10.4f} | {ref_rate:>8.1f} | "
              f"{win_rate / ref_rate:>7.0f}x")
        del batch, full, won

    # Recompilation: different tomato counts in one padding bucket must reuse the compiled code.
    plan_batch_jit(tile(base, 100), gv).found.block_until_ready()
    plan_winners(tile(base, 100), g)
    others = [pack_features([random_truss(10_000 + k, n_tomatoes=n) for k in range(100)],
                            min_sizes={k: sh[k] for k in ("N", "J", "S")}, n_candidates=base.n_candidates)
              for n in (3, 5, 8, 10)]
    before = plan_batch_jit._cache_size()
    for other in others:
        plan_batch_jit(other, gv).found.block_until_ready()
    full_new = plan_batch_jit._cache_size() - before
    before = plan_batch_jit._cache_size(), score_winners_jit._cache_size()
    for other in others:
        plan_winners(other, g)
    print(f"\ncompilations for 4 further batches with 3, 5, 8, 10 tomatoes: full scorer {full_new}, "
          f"winners-only {score_winners_jit._cache_size() - before[1]} "
          f"(+ {plan_batch_jit._cache_size() - before[0]} new re-scoring bucket shapes)")
    print("compile s = full scorer / winners-only planner (first call, its re-scoring bucket included); "
          "resolved = trusses settled by the nearest-first pass; winners identical to the full scorer's; "
          "speed-up = winners-only / NumPy reference")
    print(f"devices: {jax.devices()}; CPU s/call = process CPU time of a winners-only call (all threads)")


if __name__ == "__main__":
    main()
