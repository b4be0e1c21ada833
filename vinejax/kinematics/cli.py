"""``vinejax ik`` and ``vinejax fk``: inverse and forward kinematics from the command line."""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np

from vinejax.errors import InputError
from vinejax.jsonio import atomic_write
from vinejax.kinematics import load_robot, solve_ik
from vinejax.paths import enable_compile_cache

DEFAULT_LINK = "px150/ee_gripper_link"
TARGET_COLUMNS = ("x", "y", "z", "pitch", "roll")


def register(sub) -> None:
    p = sub.add_parser(
        "ik", help="inverse kinematics of the arm's tool (position + pitch + roll)",
        description="Solve IK for one target (X Y Z in metres, base frame) or a CSV of targets "
                    "(columns x,y,z,pitch,roll). Yaw = atan2(y, x) (Interbotix's 5-DoF convention). "
                    "Exit status 1 when a target is not reached.")
    p.add_argument("xyz", nargs="*", type=float, metavar="X Y Z", help="target position, m")
    p.add_argument("--pitch", type=float, default=0.0, help="tool pitch, rad (pi/2 = pointing down; default 0)")
    p.add_argument("--roll", type=float, default=0.0, help="tool roll, rad (default 0)")
    p.add_argument("--targets", type=Path, help="CSV with columns x,y,z,pitch,roll (m, rad)")
    p.add_argument("--out", type=Path, help="output CSV for --targets")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    _common(p)
    p.set_defaults(func=run_ik)

    f = sub.add_parser("fk", help="forward kinematics: pose of a link for given joint angles",
                       description="Print the base-frame pose of a link for the joint angles (rad) of "
                                   "the chain from the base to that link.")
    f.add_argument("joints", nargs="+", type=float, metavar="J", help="joint angles, rad (m for prismatic)")
    _common(f)
    f.set_defaults(func=run_fk)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=Path, default=None, help="URDF file (default: the PincherX 150)")
    p.add_argument("--link", default=DEFAULT_LINK, help=f"tool link (default {DEFAULT_LINK})")




def _chain(args):
    return load_robot(args.robot).chain(args.link)


def run_ik(args) -> int:
    if args.targets is None:
        if len(args.xyz) != 3:
            raise InputError(f"vinejax ik needs X Y Z (3 numbers) or --targets FILE.csv, got {len(args.xyz)} numbers")
        if args.out is not None:
            raise InputError("--out goes with --targets")
    elif args.xyz:
        raise InputError("give either X Y Z or --targets, not both")
    elif args.out is None:
        raise InputError("--targets needs --out FILE.csv")
    enable_compile_cache()

    chain = _chain(args)
    if args.targets is None:
        res = solve_ik(chain, np.array(args.xyz), args.pitch, args.roll)
        width = max(len(n) for n in chain.joint_names)
        for name, v in zip(chain.joint_names, res.q):
            print(f"{name:<{width}}  {v: .6f} rad  ({math.degrees(v): 8.3f} deg)")
        state = "reached" if res.success else "NOT reached (nearest configuration within the limits)"
        print(f"{state}: position error {res.pos_err_m * 1e3:.4f} mm, rotation error {res.rot_err_rad * 1e3:.4f} mrad")
        return 0 if res.success else 1

    header, rows, targets = _read_targets(args.targets)
    out = args.out
    if out is None:  # refused above already; keeps the type checker informed
        raise InputError("--targets needs --out FILE.csv")
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; give a CSV file name")
    if out.exists() and out.resolve() == args.targets.resolve():
        raise InputError(f"--out {out} is the targets file; write the results to another file")
    if out.exists() and not args.force:
        raise InputError(f"{out} exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    res = solve_ik(chain, targets[:, :3], targets[:, 3], targets[:, 4])
    names = list(chain.joint_names)
    clash = [n for n in names + ["success", "pos_err_m", "rot_err_rad"] if n in header]
    if clash:
        raise InputError(f"{args.targets} already has output column(s) {', '.join(clash)}")
    with atomic_write(out, newline="") as fh:  # a unique temporary name beside --out
        w = csv.writer(fh)
        w.writerow(header + names + ["success", "pos_err_m", "rot_err_rad"])
        for row, q, ok, pe, re in zip(rows, res.q, res.success, res.pos_err_m, res.rot_err_rad):
            w.writerow(row + [f"{v:.9f}" for v in q] + [int(bool(ok)), f"{pe:.3e}", f"{re:.3e}"])
    n_ok = int(res.success.sum())
    print(f"{n_ok} of {len(res.q)} targets reached; wrote {out}")
    return 0 if n_ok == len(res.q) else 1


def _read_targets(path: Path):
    if not path.is_file():
        raise InputError(f"targets file not found: {path}")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:  # -sig: spreadsheets write a BOM
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, [])]
            rows = [r for r in reader if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"cannot read {path}: {e}") from None
    missing = [c for c in TARGET_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path} lacks column(s) {', '.join(missing)} (need x,y,z,pitch,roll)")
    if not rows:
        raise InputError(f"{path} has no targets")
    cols = [header.index(c) for c in TARGET_COLUMNS]
    targets = np.empty((len(rows), 5))
    for i, r in enumerate(rows):
        if len(r) != len(header):
            raise InputError(f"{path} line {i + 2}: {len(r)} fields, the header has {len(header)}")
        for j, c in enumerate(cols):
            try:
                v = float(r[c])
            except ValueError:
                raise InputError(f"{path} line {i + 2}: {TARGET_COLUMNS[j]} = {r[c]!r} is not a number") from None
            if not math.isfinite(v):
                raise InputError(f"{path} line {i + 2}: {TARGET_COLUMNS[j]} = {r[c]!r} is not finite")
            targets[i, j] = v
    return header, rows, targets


def run_fk(args) -> int:
    chain = _chain(args)
    if len(args.joints) != chain.n:
        raise InputError(f"the chain to {args.link} has {chain.n} joints ({', '.join(chain.joint_names)}), "
                         f"got {len(args.joints)} values")
    q = np.array(args.joints)
    if not np.all(np.isfinite(q)):
        raise InputError(f"joint angles must be finite numbers, got {' '.join(str(v) for v in args.joints)}")
    if not chain.within_limits(q):
        bad = [n for n, v, lo, hi in zip(chain.joint_names, q, chain.lower, chain.upper) if not lo <= v <= hi]
        print(f"warning: outside the joint limits: {', '.join(bad)}")
    T = np.asarray(chain.fk(q), dtype=np.float64)
    R = T[:3, :3]
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    yaw, roll = math.atan2(R[1, 0], R[0, 0]), math.atan2(R[2, 1], R[2, 2])
    print(f"{args.link} in the base frame:")
    print(f"position  x {T[0, 3]: .6f}  y {T[1, 3]: .6f}  z {T[2, 3]: .6f} m")
    print(f"rotation  yaw {yaw: .6f}  pitch {pitch: .6f}  roll {roll: .6f} rad  (R = Rz(yaw) Ry(pitch) Rx(roll))")
    print("T_base_link =")
    for row in T:
        print("  " + "  ".join(f"{v: .6f}" for v in row))
    return 0
