"""``vinejax pick``: run the pick-and-place routine on the real arm, in simulation, or replay its log.

    vinejax pick --port /dev/ttyUSB0 --camera [SERIAL] --trials 10 --log run.jsonl
    vinejax pick --port /dev/ttyUSB0 --recording scene.db3 --trials 3
    vinejax pick --sim --trials 50 --log sim.jsonl [--seed 0] [--faults [P]]
    vinejax pick --replay sim.jsonl
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from vinejax.camera_model import CameraSetup
from vinejax.control.log import PickLog, Summary, attempts, format_attempt, new_log_path, read_log, replay
from vinejax.control.pick_place import ActParams, PickPlace, RunAborted
from vinejax.control.planner import Planner
from vinejax.drivers.arm import PincherArm
from vinejax.drivers.realsense import RealSenseCamera
from vinejax.errors import DriverError, InputError
from vinejax.sim.run import run_sim


def register(sub: Any) -> None:
    p = sub.add_parser(
        "pick", help="pick-and-place trusses: real arm + camera, --sim, or --replay a log",
        description="Sense-plan-act pick and place: detect the truss, plan the grasp, solve IK, "
                    "move pre-grasp -> grasp -> close -> lift -> place -> release -> home; one JSON "
                    "line per attempt in the log; prints a summary table (attempts, failures by mode).")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--port", help="serial port of the arm's U2D2 (e.g. /dev/ttyUSB0)")
    mode.add_argument("--sim", action="store_true", help="emulated servos and synthetic trusses")
    mode.add_argument("--replay", metavar="FILE.jsonl", help="re-check and summarise a pick log")
    mode.add_argument("--physics", action="store_true", help="synthetic trusses, the plan judged by MuJoCo physics")
    p.add_argument("--rule", choices=("ours", "paper", "both"), default=None,
                   help="--physics: grasp rule (default ours)")
    p.add_argument("--view", metavar="DIR", help="--physics: write a strip of frames per attempt here")
    p.add_argument("--camera", nargs="?", const="", default=None, metavar="SERIAL",
                   help="use a live RealSense (optionally the one with this serial)")
    p.add_argument("--recording", metavar="FILE", help="use a RealSense recording (.db3/.bag) as the camera")
    p.add_argument("--trials", type=int, default=1, help="number of attempts (default 1)")
    p.add_argument("--log", metavar="FILE.jsonl",
                   help="attempt log (default: a new pick-<time>.jsonl in the current folder)")
    p.add_argument("--force", action="store_true", help="replace an existing --log file")
    p.add_argument("--setup", metavar="CALIB.json", help="camera set-up (default calib/default.json)")
    p.add_argument("--seed", type=int, default=0, help="--sim: first truss seed (default 0)")
    p.add_argument("--faults", nargs="?", type=float, const=0.1, default=0.0, metavar="P",
                   help="--sim: inject a servo fault in a trial with probability P (default 0.1 when given)")
    p.add_argument("--move-time", type=float, default=None, metavar="S",
                   help="seconds per arm move (default 1.5; --sim: 1.0, run 5x faster than real time)")
    p.add_argument("--branches", choices=("all", "attached"), default="attached",
                   help="stem branches the grasp must keep clear of: only those attached to the "
                        "peduncle, i.e. pedicels (default), or every detected branch (sepals too)")
    p.add_argument("--quiet", action="store_true", help="no line per attempt")
    p.set_defaults(func=run_pick)




def run_pick(args: argparse.Namespace) -> int:
    if not args.physics and (args.rule is not None or args.view is not None):
        raise InputError("--rule and --view go with --physics")
    if args.physics and args.rule is None:
        args.rule = "ours"
    if args.replay:
        report = replay(args.replay)
        if not args.quiet:
            for rec in attempts(read_log(args.replay, [])):
                print(format_attempt(rec))
        print(report.summary.table())
        if report.problems:
            print(f"replay: {len(report.problems)} problem(s) in {report.checked} attempts:", file=sys.stderr)
            for line in report.problems:
                print(f"  {line}", file=sys.stderr)
            if report.logged_version and report.logged_version != report.version:
                print(f"replay: the log was written by {report.logged_version}, this is {report.version}",
                      file=sys.stderr)
            return 1
        print(f"replay: {report.checked} attempts re-checked, all consistent")
        return 0

    if args.physics:
        from vinejax.physics.cli import run_pick_physics  # optional: mujoco

        return run_pick_physics(args)
    if args.trials < 1:
        raise InputError(f"--trials must be at least 1, got {args.trials}")
    if not 0.0 <= args.faults <= 1.0:
        raise InputError(f"--faults is a probability in [0, 1], got {args.faults}")
    if args.move_time is not None and not args.move_time > 0:
        raise InputError(f"--move-time must be positive, got {args.move_time}")
    if not args.sim and args.camera is None and args.recording is None:
        raise InputError("--port needs a camera: --camera [SERIAL] or --recording FILE")
    if args.sim and (args.camera is not None or args.recording):
        raise InputError("--sim uses its own simulated camera; drop --camera/--recording")

    setup = CameraSetup.load(args.setup)
    log_path = Path(args.log) if args.log else new_log_path("pick")
    log = PickLog(log_path, force=args.force)
    on_attempt = None if args.quiet else (lambda rec: print(format_attempt(rec), flush=True))
    try:
        planner = Planner(setup=setup, branch_filter=args.branches)
        if args.sim:
            _warm(planner)
            act = ActParams(move_s=args.move_time or 1.0)
            summary = run_sim(planner, args.trials, log=log, act=act, seed=args.seed,
                              fault_rate=args.faults, on_attempt=on_attempt)
        else:
            summary = _run_real(args, planner, log, ActParams(move_s=args.move_time or 1.5), on_attempt)
    except RunAborted as e:
        log.close()
        print(f"vinejax: error: {e} (log: {log_path})", file=sys.stderr)
        _print_partial(log)
        return 2
    finally:
        log.close()
    print(summary.table())
    print(f"log: {log_path}")
    return 0


def _warm(planner: Any) -> None:
    print("warming up the planner (JIT compilation, once) ...", flush=True)
    planner.warmup()


def _print_partial(log: Any) -> None:
    if attempts(log.records):
        print(Summary.of(log.records).table())


def _run_real(args: argparse.Namespace, planner: Any, log: Any, act: Any, on_attempt: Any) -> Any:
    try:
        if args.recording:
            camera = RealSenseCamera(recording=args.recording)
        else:
            camera = RealSenseCamera(args.camera or None)
    except DriverError as e:
        log.event("error", message=f"camera: {e}")
        raise
    try:
        try:
            arm = PincherArm.connect(args.port, table_z=planner.setup.table_height_m)
        except DriverError as e:
            log.event("error", message=f"arm: {e}")
            raise
        try:
            _warm(planner)  # after the hardware answered: a wrong port fails at once
            routine = PickPlace(arm, camera, planner, log=log, act=act)
            summary = routine.run(args.trials, on_attempt=on_attempt)
            arm.sleep()
            return summary
        finally:
            arm.close()  # torque stays on: the arm keeps its pose
    finally:
        camera.close()
