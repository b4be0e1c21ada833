"""Pick-and-place judged by MuJoCo: our grasp rule vs the paper's on the same synthetic trusses.

For seeds a..b: each synthetic truss is put in the arm's reach, built as MuJoCo bodies, seen by
the camera (rendered RGB, ray-cast depth), planned by the Planner with each rule and executed in
the simulated cell with the real routine's joint targets and timing. Prints the outcome table
side by side (the paper's hardware success rates beside it for reference), how often the truss
was carried even after a fruit contact, the grasp rule's own verdict, and the simulation speed
(real-time factor of the physics on one core).

    python benchmarks/eval_pick_physics.py [--seeds 0:100] [--jobs 2] [--full] [--log out.jsonl]

By default an attempt ends after the close once a collision or fruit contact has decided it
(``--full`` runs every step, so that "carried anyway" counts trusses lifted despite a contact).
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter

os.environ.setdefault("OMP_NUM_THREADS", "1")

from vinejax.camera_model import CameraSetup  # noqa: E402
from vinejax.control.log import PickLog  # noqa: E402
from vinejax.geometry import GripperParams  # noqa: E402
from vinejax.physics.pick import Timing  # noqa: E402
from vinejax.physics.run import PAPER_HARDWARE, RULES, make_planner, outcome_table, run_physics  # noqa: E402


def chunk(job: tuple[int, int, bool, float | None]) -> list[dict]:
    """All attempts of seeds a..b (one worker process)."""
    a, b, full, depth = job
    out: list[dict] = []
    setup = CameraSetup.load()
    planners = {r: (r, make_planner(r, setup)) for r in RULES}
    if depth is not None:
        g = GripperParams.default().with_(finger_depth_mm=depth)
        planners[variant_name(depth)] = ("ours", make_planner("ours", setup, gripper=g))

    def keep(rec: dict) -> None:
        out.append(rec)
        print(f"  seed {rec['trial']:4d} {rec['rule']:5s} {rec['outcome']:13s} {rec.get('reason', '')}", flush=True)

    run_physics(b - a, seed=a, setup=setup, timing=Timing(stop_when_decided=not full), on_attempt=keep,
                planners=planners)
    return out


def variant_name(depth: float) -> str:
    return f"ours@{depth:g}mm"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:100", help="seed range a:b (default 0:100)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes, one core each (default 1)")
    ap.add_argument("--full", action="store_true", help="run every step even after a decided attempt")
    ap.add_argument("--log", default=None, help="also write every attempt to this JSON-lines log")
    ap.add_argument("--finger-depth", type=float, default=None, metavar="MM",
                    help="also run ours with the clearance test's finger_depth_mm set to MM (same tool height)")
    args = ap.parse_args()
    names = list(RULES) + ([variant_name(args.finger_depth)] if args.finger_depth is not None else [])
    a, b = (int(v) for v in args.seeds.split(":"))
    n = b - a
    t0 = time.perf_counter()
    edges = [a + round(k * n / args.jobs) for k in range(args.jobs + 1)]
    jobs = [(lo, hi, args.full, args.finger_depth) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo]
    if len(jobs) == 1:
        records = chunk(jobs[0])
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(len(jobs)) as pool:
            records = [r for part in pool.map(chunk, jobs) for r in part]
    total = time.perf_counter() - t0
    if args.log:
        with PickLog(args.log) as log:
            for rec in records:
                log.write(rec)
    counts: dict[str, Counter] = {r: Counter() for r in names}
    carried: dict[str, Counter] = {r: Counter() for r in names}
    clear: dict[str, Counter] = {r: Counter() for r in names}
    fruit_n: dict[str, list[float]] = {r: [] for r in names}
    masses: list[float] = []
    sim_s = wall_s = 0.0
    for rec in records:
        rule = rec["rule"]
        counts[rule][rec["outcome"]] += 1
        if rule == names[0] and (rec.get("truss") or {}).get("mass_kg") is not None:
            masses.append(float(rec["truss"]["mass_kg"]))   # the same trusses for every rule: count once
        phys = rec.get("physics") or {}
        if phys:
            sim_s += phys["sim_s"]
            wall_s += phys["wall_s"]
            carried[rule][phys["carried"] or "decided"] += 1
            hits = [c["finger-tomato"]["max_n"] for c in phys["contacts"].values() if "finger-tomato" in c]
            if hits:
                fruit_n[rule].append(max(hits))
        grasp = (rec.get("plan") or {}).get("grasp") or {}
        if grasp.get("found"):
            clear[rule]["clear" if grasp.get("clear", True) else "flagged"] += 1
    print(f"\n{n} synthetic trusses (seeds {a}-{b - 1}), the same trusses for every rule")
    print(outcome_table(counts, n))
    if args.full:
        row = "".join(f"{carried[r].get('success', 0):>9d} ({100 * carried[r].get('success', 0) / n:4.0f} %)"
                      for r in names)
        print(f"{'carried anyway':16s}" + row + "   (truss lifted and held, whatever it touched)")
    print(f"{'rule: clear':16s}" + "".join(f"{clear[r].get('clear', 0):>18d}" for r in names)
          + "   (grasps the rule itself judged clear of fruit and pedicels)")
    print(f"{'fruit force N':16s}" + "".join(
        f"{(sorted(fruit_n[r])[len(fruit_n[r]) // 2] if fruit_n[r] else float('nan')):>18.1f}" for r in names)
        + "   (median of the largest finger-tomato force, attempts with a fruit contact)")
    if masses:
        print(f"truss mass: median {1e3 * sorted(masses)[len(masses) // 2]:.0f} g over {len(masses)} trusses "
              "(the PincherX 150 is rated for 50 g)")
    print(f"paper, hardware: {100 * PAPER_HARDWARE['simple']:.0f} % success on simple trusses, "
          f"{100 * PAPER_HARDWARE['realistic']:.0f} % on realistic ones")
    print(f"physics: {sim_s:.0f} s simulated in {wall_s:.0f} s of worker time: real-time factor "
          f"{sim_s / max(wall_s, 1e-9):.2f} per core; whole run {total:.0f} s with {len(jobs)} worker(s), "
          f"incl. vision and planning")


if __name__ == "__main__":
    main()
