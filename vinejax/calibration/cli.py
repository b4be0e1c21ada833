"""``vinejax calibrate``: eye-on-base calibration from a samples file, the real arm, or the simulator.

    vinejax calibrate --samples SAMPLES.json --out calib/NAME.json [--yaml F.yaml] [--force]
    vinejax calibrate --arm /dev/ttyUSB0 --camera [SERIAL] --out calib/NAME.json
    vinejax calibrate --sim --out calib/sim.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from vinejax.errors import CalibrationError, InputError


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="camera-to-base (eye-on-base) calibration with the marker on the arm",
                       description="Find T_base_cam (and the marker mount) by a robust reprojection "
                                   "refinement against the URDF. Give exactly one of --samples, --arm, --sim.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--samples", type=Path, help="recorded samples JSON (format in the README)")
    src.add_argument("--arm", metavar="PORT", help="serial port of the real arm: record samples, then solve")
    src.add_argument("--sim", action="store_true", help="emulated arm + rendered marker frames (known truth)")
    p.add_argument("--camera", nargs="?", const="", default=None, metavar="SERIAL",
                   help="RealSense serial (with --arm; default: the first camera found)")
    p.add_argument("--out", type=Path, required=True, help="result JSON to write (e.g. calib/lab.json)")
    p.add_argument("--yaml", type=Path, help="also write easy_handeye YAML (translation + quaternion)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--samples-out", type=Path,
                   help="where --arm/--sim save the samples (default: OUT with .samples.json)")
    p.add_argument("--setup", type=Path, help="nominal set-up for planning poses (default calib/default.json)")
    p.add_argument("--poses", type=int, default=15, help="number of poses to record (default 15)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pose plan (and of --sim's truth)")
    p.add_argument("--loss", choices=("cauchy", "huber", "l2"), default="cauchy")
    p.add_argument("--joint-offsets", action="store_true",
                   help="also estimate shoulder/elbow/wrist_angle encoder zero offsets")
    p.add_argument("--no-reject", action="store_true", help="keep every sample (no outlier rejection)")
    p.add_argument("--accept-mismatch", action="store_true",
                   help="save the result even when the mismatch tests name a set-up mistake (as a warning)")
    p.add_argument("--urdf", type=Path, help="URDF to use instead of robots/pincherx150/px150.urdf")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_calibrate)


def _summary(result) -> str:
    from scipy.spatial.transform import Rotation

    T = result.T_base_cam
    rpy = np.degrees(Rotation.from_matrix(T[:3, :3]).as_euler("xyz"))
    sd = result.std["T_base_cam"]
    lines = [
        f"T_base_cam: t = [{T[0, 3]:.4f}, {T[1, 3]:.4f}, {T[2, 3]:.4f}] m, "
        f"rpy = [{rpy[0]:.2f}, {rpy[1]:.2f}, {rpy[2]:.2f}] deg",
        f"  std: t = [{', '.join(f'{v:.2f}' for v in sd['translation_mm'])}] mm, "
        f"rot = [{', '.join(f'{v:.3f}' for v in sd['rotation_deg'])}] deg",
        f"reprojection RMS {result.rms_px:.3f} px over {int(result.inliers.sum())} samples, "
        f"χ²/dof {result.reduced_chi2:.2f} (start: {result.initial})",
    ]
    if result.rejected:
        lines.append(f"rejected as outliers: {', '.join(result.rejected)}")
    return "\n".join(lines)


def run_calibrate(args: argparse.Namespace) -> int:
    from vinejax.calibration.fk import marker_link_fk, marker_link_limits
    from vinejax.calibration.result import check_writable, save_result
    from vinejax.calibration.samples import CalibrationSamples
    from vinejax.calibration.solve import SolveOptions, calibrate

    if args.poses < 6:
        raise InputError("--poses must be at least 6 (15 recommended)")
    if args.camera is not None and not args.arm:
        raise InputError("--camera goes with --arm")
    # Refuse before any work (and before the arm moves) rather than after.
    check_writable(args.out, args.force)
    if args.yaml:
        check_writable(args.yaml, args.force)
    samples_out = args.samples_out or args.out.with_name(args.out.stem + ".samples.json")
    if not args.samples:
        check_writable(samples_out, args.force)
    _check_distinct(args, samples_out)

    fk, _ = marker_link_fk(args.urdf)
    limits = marker_link_limits(args.urdf)
    opts = SolveOptions(loss=args.loss, estimate_joint_offsets=args.joint_offsets, reject_outliers=not args.no_reject,
                        on_mismatch="warn" if args.accept_mismatch else "refuse")
    extra = {}
    if args.samples:
        samples = CalibrationSamples.load(args.samples)
        source = str(args.samples)
    else:
        from vinejax.camera_model import CameraSetup

        setup = CameraSetup.load(args.setup)
        if args.sim:
            samples, truth = _record_sim(fk, setup, samples_out, args)
            extra["sim_truth"] = truth.to_json()
        else:
            samples = _record_real(fk, setup, samples_out, args)
        print(f"samples saved to {samples_out}")
        source = str(samples_out)
    try:
        result = calibrate(samples, fk, opts, joint_limits=limits)
    except CalibrationError as e:
        if args.samples:
            raise
        raise CalibrationError(f"{e} (the samples are kept in {samples_out}; "
                               "after fixing, re-run with --samples)") from None
    save_result(args.out, result, samples, yaml_path=args.yaml, force=args.force, source=source, extra=extra)
    print(_summary(result))
    for w in result.warnings:
        print(f"vinejax: warning: {w}", file=sys.stderr)
    if args.sim:
        from vinejax.calibration.lie import transform_error

        dt, dr = transform_error(result.T_base_cam, truth.T_base_cam)
        print(f"error against the simulated truth: {dt * 1e3:.2f} mm, {np.degrees(dr):.3f} deg")
    print(f"wrote {args.out}" + (f" and {args.yaml}" if args.yaml else ""))
    return 0


def _check_distinct(args, samples_out: Path) -> None:
    """Even with --force, no output may replace an input (the recorded samples!) or another output."""
    outputs = [("--out", args.out)] + ([("--yaml", args.yaml)] if args.yaml else [])
    if not args.samples:
        outputs.append(("--samples-out", samples_out))
    inputs = [(flag, p) for flag, p in (("--samples", args.samples), ("--setup", args.setup)) if p]
    seen: dict[Path, str] = {}
    for flag, p in inputs + outputs:
        key = Path(p).resolve()
        if key in seen:
            raise InputError(f"{flag} {p} is the same file as {seen[key]}; give distinct file names")
        seen[key] = flag


def _record_real(fk, setup, samples_out: Path, args):
    from vinejax.calibration.routine import record_samples
    from vinejax.drivers.arm import PincherArm
    from vinejax.drivers.realsense import RealSenseCamera

    camera = RealSenseCamera(args.camera or None)
    try:
        arm = PincherArm.connect(args.arm, table_z=setup.table_height_m)  # the set-up's table plane
        try:
            samples = record_samples(arm, camera, fk, setup, samples_out, n_poses=args.poses, seed=args.seed,
                                     progress=not args.quiet)
            arm.home()
        finally:
            arm.close()
    finally:
        camera.close()
    return samples


def _record_sim(fk, setup, samples_out: Path, args):
    """Emulated arm (servo emulator over a pty) and frames rendered from a perturbed known truth."""
    import jax.numpy as jnp

    from vinejax.calibration.render import SimMarkerCamera
    from vinejax.calibration.routine import record_samples
    from vinejax.calibration.synthetic import TICK_RAD, random_truth
    from vinejax.sim.arm import start_sim_arm

    rng = np.random.default_rng(args.seed)
    truth = random_truth(rng, setup)
    with start_sim_arm(time_scale=5.0, table_z=setup.table_height_m) as (arm, _emu):
        def marker_link_pose():
            # the true angle differs from the reading by the encoder's resolution
            q = np.asarray(arm.read_state().position, float) + rng.normal(0, TICK_RAD, 5)
            return np.asarray(fk(jnp.asarray(q, jnp.float32)), float)

        camera = SimMarkerCamera(marker_link_pose, setup.intrinsics, truth.T_base_cam, truth.T_ee_marker,
                                 truth.marker, seed=args.seed)
        samples = record_samples(arm, camera, fk, setup, samples_out, marker=truth.marker, n_poses=args.poses,
                                 seed=args.seed, move_duration_s=0.5, progress=not args.quiet)
    return samples, truth
