"""Grasp planning throughput: JAX (jit + vmap) against the plain NumPy reference, same run.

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

from vinejax.geometry import GripperParams, pack_features
from vinejax.geometry.candidates import gripper_vector, plan_batch_jit
from vinejax.geometry.reference import reference_plan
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

    print(f"{'B':>8} | {'compile s':>9} | {'JAX s/call':>10} | {'CPU s/call':>10} | {'JAX trusses/s':>13} | "
          f"{'NumPy trusses/s':>15} | {'speed-up':>8}")
    print("-" * 93)
    for b in sizes:
        batch = tile(base, b)
        t0 = time.perf_counter()
        compiled = plan_batch_jit.lower(batch, gv).compile()
        compile_s = time.perf_counter() - t0
        compiled(batch, gv).found.block_until_ready()
        runs, cpu = [], []
        for _ in range(repeats if b < 100_000 else max(3, repeats // 2)):
            t0, c0 = time.perf_counter(), time.process_time()
            compiled(batch, gv).found.block_until_ready()
            runs.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        run = statistics.median(runs)
        jax_rate, ref_rate = b / run, 1.0 / ref_s
        print(f"{b:>8} | {compile_s:>9.2f} | {run:>10.4f} | {statistics.median(cpu):>10.4f} | {jax_rate:>13.0f} | {ref_rate:>15.1f} | "
              f"{jax_rate / ref_rate:>7.0f}x")
        del batch

    # Recompilation: different tomato counts in one padding bucket must reuse the compiled code.
    plan_batch_jit(tile(base, 100), gv).found.block_until_ready()
    before = plan_batch_jit._cache_size()
    for n in (3, 5, 8, 10):
        other = pack_features([random_truss(10_000 + k, n_tomatoes=n) for k in range(100)],
                              min_sizes={k: sh[k] for k in ("N", "J", "S")},
                              n_candidates=base.n_candidates)
        plan_batch_jit(other, gv).found.block_until_ready()
    print(f"\ncompilations for 4 further batches with 3, 5, 8, 10 tomatoes: "
          f"{plan_batch_jit._cache_size() - before} (jit cache size {before} -> {plan_batch_jit._cache_size()})")
    print(f"devices: {jax.devices()}; CPU s/call = process CPU time (all threads), for noisy machines")


if __name__ == "__main__":
    main()
