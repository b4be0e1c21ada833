"""Pick-and-place judged by MuJoCo: our grasp rule vs the paper's on the same synthetic trusses.

For seeds a..b: each synthetic truss is put in the arm's reach, built as MuJoCo bodies, seen by
the camera (rendered RGB, ray-cast depth), planned by the Planner with each rule and executed in
the simulated cell with the real routine's joint targets and timing. Prints the outcome table
side by side (the paper's hardware success rates beside it for reference), how often the truss
was carried even after a fruit contact, the grasp rule's own verdict, and the simulation speed
(real-time factor of the physics on one core).

    python benchmarks/eval_pick_physics.py [--seeds 0:100] [--log out.jsonl]
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter

os.environ.setdefault("OMP_NUM_THREADS", "1")

from vinejax.control.log import PickLog  # noqa: E402
from vinejax.physics.run import PAPER_HARDWARE, RULES, outcome_table, run_physics  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:100", help="seed range a:b (default 0:100)")
    ap.add_argument("--log", default=None, help="also write every attempt to this JSON-lines log")
    args = ap.parse_args()
    a, b = (int(v) for v in args.seeds.split(":"))
    n = b - a
    carried = {r: Counter() for r in RULES}
    clear = {r: Counter() for r in RULES}
    sim_s = wall_s = 0.0

    def on_attempt(rec: dict) -> None:
        nonlocal sim_s, wall_s
        phys = rec.get("physics") or {}
        if phys:
            sim_s += phys["sim_s"]
            wall_s += phys["wall_s"]
            carried[rec["rule"]][phys["carried"]] += 1
        grasp = (rec.get("plan") or {}).get("grasp") or {}
        if grasp.get("found"):
            clear[rec["rule"]]["clear" if grasp.get("clear", True) else "flagged"] += 1
        print(f"  seed {rec['trial']:4d} {rec['rule']:5s} {rec['outcome']:13s} {rec.get('reason', '')}", flush=True)

    t0 = time.perf_counter()
    log = PickLog(args.log) if args.log else None
    counts = run_physics(n, rules=RULES, seed=a, log=log, on_attempt=on_attempt)
    if log is not None:
        log.close()
    total = time.perf_counter() - t0
    print(f"\n{n} synthetic trusses (seeds {a}-{b - 1}), the same trusses for both rules")
    print(outcome_table(counts, n))
    print(f"{'carried anyway':16s}" + "".join(f"{carried[r].get('success', 0):>9d} ({100 * carried[r].get('success', 0) / n:4.0f} %)"
                                               for r in RULES) + "   (truss lifted and held, whatever it touched)")
    print(f"{'rule: clear':16s}" + "".join(f"{clear[r].get('clear', 0):>18d}" for r in RULES)
          + "   (the rule's own clearance verdict on its grasp)")
    print(f"paper, hardware: {100 * PAPER_HARDWARE['simple']:.0f} % success on simple trusses, "
          f"{100 * PAPER_HARDWARE['realistic']:.0f} % on realistic ones")
    print(f"physics: {sim_s:.0f} s simulated in {wall_s:.0f} s: real-time factor {sim_s / max(wall_s, 1e-9):.2f} "
          f"(one core); whole run {total:.0f} s incl. vision and planning")


if __name__ == "__main__":
    main()
