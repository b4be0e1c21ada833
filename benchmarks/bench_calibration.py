"""Eye-on-base calibration: our JAX reprojection refinement vs OpenCV's closed forms, same data.

For each configuration (corner noise σ, number of poses, outlier share; encoder noise one tick =
0.088° throughout) and each trial seed, one synthetic data set (perturbed ``calib/default.json``
geometry, diverse visible poses, FK from the URDF) is solved by
``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff, Daniilidis; per-sample IPPE_SQUARE PnP,
eye-to-hand inversions), ``cv2.calibrateRobotWorldHandEye`` (Shah, Li) and
``vinejax.calibration.calibrate`` (also without its per-sample joint terms, as an ablation).
The table gives the median T_base_cam error (translation mm / rotation deg) over the trials, the
RMS of our errors in units of our reported standard deviations (≈ 1 when the uncertainty is
honest), how many correct set-ups the mismatch tests refused, and the median time of one
``calibrate`` with and without the mismatch tests.

    python benchmarks/bench_calibration.py [--quick] [--trials N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vinejax.calibration.fk import marker_link_fk
from vinejax.calibration.handeye import all_closed_form
from vinejax.calibration.lie import matrix_to_rotvec, transform_error
from vinejax.calibration.marker import marker_pose_pnp
from vinejax.calibration.solve import SolveOptions, calibrate
from vinejax.calibration.synthetic import synthetic_dataset
from vinejax.errors import CalibrationError

OPENCV = ("tsai", "park", "horaud", "andreff", "daniilidis", "rw_shah", "rw_li")
NO_TESTS = SolveOptions(diagnose=False)


def _z(res, truth) -> np.ndarray:
    """(6,) error of T_base_cam over its reported std: rotation (base frame), translation."""
    d_rot = np.degrees(matrix_to_rotvec(res.T_base_cam[:3, :3] @ truth.T_base_cam[:3, :3].T))
    d_t = (res.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3]) * 1e3
    return np.r_[d_rot / res.std["T_base_cam"]["rotation_deg"], d_t / res.std["T_base_cam"]["translation_mm"]]


def run_config(fk, fk_batch, noise_px: float, n_poses: int, outliers: float, trials: int) -> dict:
    errs: dict[str, list] = {m: [] for m in (*OPENCV, "ours_fk_exact", "ours")}
    solve_s, bare_s, z, refused = [], [], [], 0
    for seed in range(trials):
        samples, truth, _ = synthetic_dataset(1000 + seed, fk, n_poses=n_poses, pixel_noise_px=noise_px,
                                              outlier_fraction=outliers)
        T_be = np.asarray(fk_batch(np.asarray(samples.joints, np.float32)), float)
        T_cm = np.array([marker_pose_pnp(c, samples.intrinsics, samples.marker).T_cam_marker for c in samples.corners])
        closed = all_closed_form(T_be, T_cm)
        for m in OPENCV:
            e = transform_error(closed[m][0], truth.T_base_cam) if m in closed else (np.inf, np.inf)
            errs[m].append(e)
        t = time.perf_counter()
        try:
            calibrate(samples, fk)
        except CalibrationError:
            refused += 1  # a correct set-up refused by the mismatch tests: a false alarm
        solve_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        res = calibrate(samples, fk, NO_TESTS)
        bare_s.append(time.perf_counter() - t)
        errs["ours"].append(transform_error(res.T_base_cam, truth.T_base_cam))
        z.append(_z(res, truth))
        exact = calibrate(samples, fk, SolveOptions(joint_sigma_rad=0.0, diagnose=False))  # ablation: FK exact
        errs["ours_fk_exact"].append(transform_error(exact.T_base_cam, truth.T_base_cam))
    out: dict = {m: np.median(np.array(v), axis=0) * [1e3, np.degrees(1)] for m, v in errs.items()}
    out["solve_s"] = np.median(solve_s[1:] if len(solve_s) > 1 else solve_s)
    out["bare_s"] = np.median(bare_s[1:] if len(bare_s) > 1 else bare_s)
    out["z_rms"] = float(np.sqrt(np.mean(np.square(z))))
    out["refused"] = refused
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two configurations, 5 trials")
    ap.add_argument("--trials", type=int, default=None)
    args = ap.parse_args()
    trials = args.trials or (5 if args.quick else 20)
    configs = ([(0.5, 15, 0.0), (0.5, 15, 0.1)] if args.quick else
               [(0.25, 15, 0.0), (0.5, 15, 0.0), (1.0, 15, 0.0), (0.5, 8, 0.0), (0.5, 25, 0.0), (0.5, 15, 0.1)])
    fk, _ = marker_link_fk()
    import jax

    fk_batch = jax.jit(jax.vmap(fk))
    print(f"T_base_cam error, median over {trials} trials: translation mm / rotation deg "
          "(encoder noise 1 tick = 0.088 deg; PnP per sample for OpenCV)")
    cols = (*OPENCV, "ours_fk_exact", "ours")
    head = (f"{'noise px':>8} {'poses':>5} {'outl':>5} | " + " ".join(f"{m:>13}" for m in cols)
            + f" | {'best CV / ours':>15} {'err/σ':>5} {'refused':>7} {'solve s':>7} {'no tests s':>10}")
    print(head)
    print("-" * len(head))
    for noise, n, outl in configs:
        r = run_config(fk, fk_batch, noise, n, outl, trials)
        best_t = min(r[m][0] for m in OPENCV)
        best_r = min(r[m][1] for m in OPENCV)
        cells = " ".join(f"{r[m][0]:6.2f}/{r[m][1]:6.3f}" for m in cols)
        ratio = f"{best_t / r['ours'][0]:5.1f}x/{best_r / r['ours'][1]:5.1f}x"
        tail = f"{r['z_rms']:5.2f} {r['refused']:7d} {r['solve_s']:7.3f} {r['bare_s']:10.3f}"
        print(f"{noise:8.2f} {n:5d} {outl:5.0%} | {cells} | {ratio:>15} {tail}", flush=True)
    print("cells: translation mm / rotation deg; 'best CV / ours' = best OpenCV method's error over ours "
          "(> 1: ours is better); 'inf' = the method failed. ours_fk_exact = our refinement without the "
          "per-sample joint terms (ablation). err/σ: RMS of our errors over our reported std (6 components). "
          "refused: correct set-ups the mismatch tests refused. solve s: one calibrate with the mismatch "
          "tests; no tests s: without them (the refinement alone).")


if __name__ == "__main__":
    main()
