"""Scaling figures, each beside its baseline measured in the same run.

1. ``vinejax batch pipeline`` (vinejax.scale on a local Ray instance): images/s on 1 and on 2
   workers over the same synthetic images, after an untimed pass that fills the XLA cache (actor
   start-up excluded, reported apart).
2. Sharded ``plan_winners`` (trusses/s) and ``solve_ik`` (solves/s) on 1, 2 and 4 forced CPU
   devices, each beside devices=1 in the same process. Forced host devices share this machine's
   cores, so this checks correctness and the overhead of sharding, not a speed-up.

    python3 benchmarks/bench_scale.py [--images 32] [--size 640x360] [--trusses 10000[,40000]] [--reps 9]
        [--skip-ray] [--skip-shard]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SHARD_CHILD = r"""
import os, sys, json, time
n = int(sys.argv[1]); B = int(sys.argv[2]); reps = int(sys.argv[3])
os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n}"
import numpy as np, jax
from vinejax.geometry import pack_features, plan_winners
from vinejax.geometry.toy import random_truss
from vinejax.kinematics import load_robot, solve_ik
batch = pack_features([random_truss(i) for i in range(B)])
chain = load_robot().chain("px150/ee_gripper_link")
rng = np.random.default_rng(0)
q = rng.uniform(chain.lower, chain.upper, (B, chain.n)) * 0.6
T = np.asarray(chain.fk(q, devices=1))
pitch = np.arcsin(np.clip(-T[:, 2, 0], -1, 1))
calls = {"plan": lambda d: plan_winners(batch, devices=d),
         "ik": lambda d: solve_ik(chain, T[:, :3, 3], pitch, 0.0, devices=d)}
ds = sorted({1, n})
out = {"devices": len(jax.local_devices())}
for name, f in calls.items():
    for d in ds:
        f(d)                                   # compile
    # Rounds alternate one device and n devices, so load swings hit both alike; medians.
    ts = {d: [] for d in ds}
    for _ in range(reps):
        for d in ds:
            t = time.perf_counter(); f(d); ts[d].append(time.perf_counter() - t)
    for d in ds:
        out[f"{name}_{d}"] = B / float(np.median(ts[d]))
    out[f"{name}_ratio"] = float(np.median(np.array(ts[1]) / np.array(ts[n])))
w1, wn = plan_winners(batch, devices=1), plan_winners(batch, devices=n)
out["same_winners"] = bool(np.array_equal(w1.index, wn.index) and np.array_equal(w1.reason, wn.reason))
r1, rn = calls["ik"](1), calls["ik"](n)
out["ik_same_success"] = bool(np.array_equal(r1.success, rn.success))
out["ik_max_pos_err_diff_m"] = float(np.abs(r1.pos_err_m - rn.pos_err_m).max())
print(json.dumps(out))
"""


def bench_ray(n_images: int, width: int, height: int) -> dict:
    import ray

    from vinejax.scale import DatasetRun, collect_items, connect
    from vinejax.synth.dataset import write_dataset

    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    write_dataset(tmp / "images", n_images, seed0=5000, progress=False, width=width, height=height)
    items = collect_items(tmp / "images", "image")
    connect(None, workers=2)
    res = {}
    try:
        # Untimed pass first: it compiles every planner shape these images need into the XLA
        # cache, so both timed runs start from the same warm cache.
        DatasetRun("pipeline", items, tmp / "warmup", workers=2, batch_size=8, progress=False).run()
        for workers in (1, 2):
            s = DatasetRun("pipeline", items, tmp / f"out{workers}", workers=workers, batch_size=8,
                           progress=False).run()
            res[workers] = s
            print(f"  {workers} worker(s): {s.line()}", flush=True)
    finally:
        ray.shutdown()
    return {w: {"images_per_s": s.items_per_s, "wall_s": s.wall_s, "startup_s": s.startup_s,
                "ms_per_image": {k: v / max(s.done, 1) for k, v in s.stage_ms.items()}} for w, s in res.items()}


def bench_shard(n_trusses: int, reps: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    out = {}
    for n in (1, 2, 4):
        p = subprocess.run([sys.executable, "-c", SHARD_CHILD, str(n), str(n_trusses), str(reps)], env=env,
                           capture_output=True, text=True, timeout=1200)
        if p.returncode:
            raise SystemExit(p.stderr[-2000:])
        out[n] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=32)
    ap.add_argument("--size", default="640x360", help="WIDTHxHEIGHT of the synthetic images")
    ap.add_argument("--trusses", type=lambda v: [int(x) for x in v.split(",")], default=[10000],
                    help="batch size(s) for the sharding figures, comma-separated")
    ap.add_argument("--reps", type=int, default=9, help="timed rounds per batch size and device count")
    ap.add_argument("--skip-ray", action="store_true")
    ap.add_argument("--skip-shard", action="store_true")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    report = {"load_start": os.getloadavg()[0]}
    if not args.skip_ray:
        print(f"batch pipeline, {args.images} synthetic {w}x{h} images:")
        r = bench_ray(args.images, w, h)
        report["ray"] = r
        print(f"  images/s: 1 worker {r[1]['images_per_s']:.2f}, 2 workers {r[2]['images_per_s']:.2f} "
              f"({r[2]['images_per_s'] / r[1]['images_per_s']:.2f}x; target >= 1.7x)")
    if not args.skip_shard:
        for B in args.trusses:
            print(f"sharded plan_winners / solve_ik, B = {B}, forced CPU devices, {args.reps} alternating "
                  f"rounds (median; ratio = median over rounds of t(1 device) / t(n devices)):")
            s = bench_shard(B, args.reps)
            report[f"shard_{B}"] = s
            for n, d in s.items():
                print(f"  {n} device(s): plan_winners {d[f'plan_{n}']:.0f} trusses/s (devices=1 same run: "
                      f"{d['plan_1']:.0f}, {d['plan_ratio']:.2f}x), solve_ik {d[f'ik_{n}']:.0f} "
                      f"solves/s (devices=1: {d['ik_1']:.0f}, {d['ik_ratio']:.2f}x); "
                      f"same winners: {d['same_winners']}, same IK success: {d['ik_same_success']}, "
                      f"IK error differs by <= {d['ik_max_pos_err_diff_m']:.1e} m")
    report["load_end"] = os.getloadavg()[0]
    print(f"load average {report['load_end']:.1f} at the end")
    print(json.dumps(report, default=str))


if __name__ == "__main__":
    main()
