"""``vinejax pick --physics``: the pick-and-place routine judged by MuJoCo (see :mod:`vinejax.physics.run`).

    vinejax pick --physics --trials 20 [--rule ours|paper|both] [--seed 0] [--log F.jsonl] [--view DIR]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vinejax.camera_model import CameraSetup
from vinejax.control.log import PickLog, new_log_path
from vinejax.errors import InputError
from vinejax.physics import require_mujoco
from vinejax.physics.pick import Timing
from vinejax.physics.run import RULES, format_record, outcome_table, prepare_view, run_physics


def run_pick_physics(args: argparse.Namespace) -> int:
    """Run the physics trials of ``vinejax pick --physics``; prints one line per attempt, the
    outcome table and the simulation speed; returns the exit status."""
    if args.trials < 1:
        raise InputError(f"--trials must be at least 1, got {args.trials}")
    rule = getattr(args, "rule", None) or "ours"
    rules = RULES if rule == "both" else (rule,)
    if any(r not in RULES for r in rules):
        raise InputError(f"--rule must be one of {', '.join(RULES)} or both, got {rule!r}")
    if args.move_time is not None and not args.move_time > 0:
        raise InputError(f"--move-time must be positive, got {args.move_time}")
    if getattr(args, "camera", None) is not None or getattr(args, "recording", None):
        raise InputError("--physics renders its own camera; drop --camera/--recording")
    view = prepare_view(getattr(args, "view", None))  # before MuJoCo is imported: picks the GL
    require_mujoco()
    setup = CameraSetup.load(args.setup)
    log_path = Path(args.log) if args.log else new_log_path("pick-physics")
    walls: list[float] = []
    sims: list[float] = []

    def on_attempt(rec: dict) -> None:
        phys = rec.get("physics") or {}
        if phys.get("wall_s"):
            walls.append(phys["wall_s"])
            sims.append(phys["sim_s"])
        if not args.quiet:
            print(format_record(rec), flush=True)

    timing = Timing(move_s=args.move_time) if args.move_time else Timing()
    print("warming up the planner (JIT compilation, once) ...", flush=True)
    with PickLog(log_path, force=args.force) as log:
        counts = run_physics(args.trials, rules=rules, seed=args.seed, setup=setup, log=log, view=view,
                             timing=timing, on_attempt=on_attempt)
    print(outcome_table(counts, args.trials))
    if walls:
        print(f"simulated {sum(sims):.1f} s in {sum(walls):.1f} s wall: real-time factor "
              f"{sum(sims) / sum(walls):.2f} (one core)")
    if view is not None:
        unavailable = counts.get("_view_unavailable")
        print(next(iter(unavailable)) if unavailable else f"frames: {view}/trial*.png")
    print(f"log: {log_path}")
    return 0




if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: vinejax pick --physics ...")
