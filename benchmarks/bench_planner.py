"""Planner latency per stage for one 1280×720 image: detect + grasp + lift + IK, after warm-up.

    python benchmarks/bench_planner.py [--quick] [--calls N]

Baselines: the cold first call of the same planner in this run (JIT compilation included), and the
paper's published vision-only time (1.88 ± 0.83 s per image, not re-measured). Warm figures are
medians over N calls cycling through several synthetic trusses (different tomato and junction
counts), so they include no recompilation; the script checks that none happened.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

PAPER_VISION_S = 1.88  # "Geometry-Based Grasping of Vine Tomatoes", vision time per image
TARGET_MS = 200.0
STAGES = ("detect", "grasp", "lift", "ik", "total")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer calls (a smoke test)")
    ap.add_argument("--calls", type=int, default=None, help="warm calls (default 30, quick 6)")
    ap.add_argument("--trusses", type=int, default=5, help="distinct synthetic trusses cycled")
    args = ap.parse_args(argv)
    n_calls = args.calls or (6 if args.quick else 30)

    from vinejax.camera_model import CameraSetup
    from vinejax.control.planner import Planner
    from vinejax.sim.camera import SimTrussCamera
    from vinejax.sim.scenes import truss_in_reach

    setup = CameraSetup.load()
    frames = []
    for seed in range(args.trusses):
        truss = truss_in_reach(seed, setup)
        frames.append(SimTrussCamera(setup, source=lambda k, t=truss: t).get_frame())
    planner = Planner(setup=setup)

    jax.clear_caches()  # placing the trusses compiled the grasp core: make the first call truly cold
    t0 = time.perf_counter()
    cold = planner.plan(frames[0].rgb, frames[0].depth_m)
    cold_total = (time.perf_counter() - t0) * 1e3
    planner.warmup(frames[0].rgb, frames[0].depth_m)

    compiles: list[str] = []

    def listener(event: str, duration: float, **kw: object) -> None:
        if event.endswith("backend_compile_duration"):
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    per_stage: dict[str, list[float]] = {k: [] for k in STAGES}
    outcomes = []
    cpu_ms: list[float] = []
    for i in range(n_calls):
        f = frames[i % len(frames)]
        c0 = time.process_time()
        res = planner.plan(f.rgb, f.depth_m)
        cpu_ms.append((time.process_time() - c0) * 1e3)
        outcomes.append(res.ok)
        for k in STAGES:
            if k in res.timing_ms:
                per_stage[k].append(res.timing_ms[k])
    jax.monitoring.unregister_event_duration_listener(listener)

    print(f"Planner latency, one {setup.intrinsics.width}x{setup.intrinsics.height} image "
          f"({n_calls} warm calls over {len(frames)} trusses, {sum(outcomes)} planned; CPU: {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.default_backend()})")
    print(f"{'stage':<8} {'warm median ms':>15} {'warm p90 ms':>12} {'cold 1st call ms':>17} {'cold/warm':>10}")
    for k in STAGES:
        v = per_stage[k]
        if not v:
            continue
        med = statistics.median(v)
        p90 = float(np.percentile(v, 90))
        c = cold.timing_ms.get(k, float("nan")) if k != "total" else cold_total
        print(f"{k:<8} {med:>15.1f} {p90:>12.1f} {c:>17.1f} {c / med if med > 0 else float('nan'):>9.1f}x")
    total = statistics.median(per_stage["total"])
    print(f"detect + plan + IK, warm median: {total:.1f} ms (target <= {TARGET_MS:.0f} ms: "
          f"{'met' if total <= TARGET_MS else 'NOT met'}); paper's vision alone: {PAPER_VISION_S * 1e3:.0f} ms "
          f"-> {PAPER_VISION_S * 1e3 / total:.1f}x faster for the whole plan")
    print(f"CPU time per warm call (all threads, process_time): median {statistics.median(cpu_ms):.1f} ms "
          f"(close to the wall time on an idle machine; load average now {os.getloadavg()[0]:.1f})")
    print(f"recompilations during the warm calls: {len(compiles)}")
    return 0 if not compiles else 1


if __name__ == "__main__":
    sys.exit(main())
