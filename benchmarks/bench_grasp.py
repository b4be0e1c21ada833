"""Grasp planning throughput: JAX (jit + vmap) against the plain NumPy reference, same run.

Two JAX figures per batch size: the full scorer (every candidate scored, the whole candidate set
returned: `plan_batch`) and the winners-only planner (`plan_winners`: the same winners, checked
here, from the candidates nearest the centre of mass, the unresolved rest re-scored). Two sets
of trusses, each packed once (natural padding buckets) and tiled to the batch size B:

- "toy": 1000 random truss *features* (vinejax.geometry.toy: 3-10 tomatoes, pedicels, curved stem);
- "synth": 200 rendered synthetic trusses' true features (vinejax.synth: pedicels reach the
  peduncle near the centre of mass, so more nearest candidates are blocked; slower to make).

The JAX time is the median of several calls after compilation (compile time reported
separately); the NumPy reference is timed per truss on a subset and extrapolated linearly to B
(it is a per-truss loop).

    python benchmarks/bench_grasp.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from vinejax.geometry import GripperParams, pack_features, plan_winners
from vinejax.geometry.candidates import plan_batch_jit
from vinejax.geometry.toy import random_truss
from vinejax.geometry.winners import SCHEDULE, score_winners_jit
from vinejax.synth import generate_truss

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference_grasp import reference_plan  # noqa: E402  (the NumPy test oracle lives with the tests)


def tile(batch, b):
    reps = -(-b // batch.size)
    return jax.tree.map(lambda a: jnp.concatenate([a] * reps, axis=0)[:b], batch)


def reference_rate(base, g, n: int) -> float:
    """NumPy reference trusses/s: median time over the first n trusses."""
    ts = []
    for i in range(n):
        t = base.truss(i)
        t0 = time.perf_counter()
        reference_plan(t, g)
        ts.append(time.perf_counter() - t0)
    return 1.0 / statistics.median(ts)


def timed(fn, reps: int) -> tuple[float, float]:
    """Median wall and process-CPU seconds of ``fn()`` over reps calls."""
    wall, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def run_set(name: str, base, sizes, repeats: int, ref_rate: float, g) -> None:
    gv = g
    sh = base.shapes
    print(f"\n{name}: {base.size} distinct trusses; padded N={sh['N']} tomatoes, K={sh['K']} stem samples, "
          f"J={sh['J']} junctions, S={sh['S']} stem segments, C={sh['C']} candidates (1 mm apart); "
          f"NumPy reference {ref_rate:.1f} trusses/s")
    print(f"{'B':>8} | {'compile s':>9} | {'full set /s':>11} | {'winners /s':>10} | {'resolved':>8} | "
          f"{'CPU s/call':>10} | {'speed-up':>8}")
    print("-" * 84)
    for b in sizes:
        batch = tile(base, b)
        reps = repeats if b < 100_000 else max(3, repeats // 2)
        t0 = time.perf_counter()
        compiled = plan_batch_jit.lower(batch, gv).compile()
        compile_s = time.perf_counter() - t0
        full = compiled(batch, gv)
        full.found.block_until_ready()
        full_s, _ = timed(lambda b=batch: compiled(b, gv).found.block_until_ready(), reps)
        t0 = time.perf_counter()
        won = plan_winners(batch, g)        # first call: compiles (the later passes included)
        compile_w = time.perf_counter() - t0
        same = all(np.array_equal(np.asarray(getattr(full, f)), getattr(won, f))
                   for f in ("found", "index", "reason", "winner_clear", "opening", "offset"))
        if not same:
            raise SystemExit("winners-only planner disagrees with the full scorer")
        win_s, cpu_s = timed(lambda b=batch: plan_winners(b, g), reps)
        full_rate, win_rate = b / full_s, b / win_s
        print(f"{b:>8} | {compile_s:>4.1f}/{compile_w:<4.1f} | {full_rate:>11.0f} | {win_rate:>10.0f} | "
              f"{100 * won.resolved.mean():>7.1f}% | {cpu_s:>10.4f} | {win_rate / ref_rate:>7.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller batches, fewer repeats and trusses")
    args = ap.parse_args()
    sizes = [1, 100, 10_000] if args.quick else [1, 100, 10_000, 100_000]
    repeats = 3 if args.quick else 7
    g = GripperParams.default()

    t0 = time.perf_counter()
    toy = pack_features([random_truss(i) for i in range(200 if args.quick else 1000)])
    print(f"toy features generation + packing (NumPy, not timed below): "
          f"{(time.perf_counter() - t0) / toy.size * 1e6:.0f} us/truss")
    rendered = [generate_truss(s).truth for s in tqdm(range(40 if args.quick else 200),
                                                       desc="rendering synthetic trusses", unit="truss")]
    synth = pack_features(rendered)
    n_ref = 3 if args.quick else 10
    run_set("toy", toy, sizes, repeats, reference_rate(toy, g, n_ref), g)
    run_set("synth", synth, sizes, repeats, reference_rate(synth, g, n_ref), g)

    # Recompilation: different tomato counts in one padding bucket must reuse the compiled code.
    sh, gv = toy.shapes, g
    plan_batch_jit(tile(toy, 100), gv).found.block_until_ready()
    score_winners_jit(tile(toy, 100), gv, n_nearest=SCHEDULE[0]).found.block_until_ready()
    others = [pack_features([random_truss(10_000 + k, n_tomatoes=n) for k in range(100)],
                            min_sizes={k: sh[k] for k in ("N", "J", "S")}, n_candidates=toy.n_candidates)
              for n in (3, 5, 8, 10)]
    compiles: list[str] = []

    def listener(event: str, duration: float, **kw: object) -> None:   # public compile events
        if event.endswith("backend_compile_duration"):
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    for other in others:
        plan_batch_jit(other, gv).found.block_until_ready()
        score_winners_jit(other, gv, n_nearest=SCHEDULE[0]).found.block_until_ready()
    jax.monitoring.unregister_event_duration_listener(listener)
    print(f"\ncompilations for 4 further batches with 3, 5, 8, 10 tomatoes (full scorer and winners-only "
          f"first pass): {len(compiles)} (the later passes run in row buckets: one compile per new bucket)")
    print("compile s = full scorer / winners-only planner (first call, later passes included); "
          f"resolved = trusses settled by a nearest-first pass (schedule {SCHEDULE}: nearest candidates "
          "scored after each pass); "
          "winners identical to the full scorer's; speed-up = winners-only / NumPy reference")
    print(f"devices: {jax.devices()}; CPU s/call = process CPU time of a winners-only call (all threads)")


if __name__ == "__main__":
    main()
