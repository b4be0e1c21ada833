"""Kinematics benchmark: vinejax (JAX, CPU) beside pytorch-kinematics in the same run.

    python benchmarks/bench_kinematics.py [--quick]

FK and Jacobian throughput of the PincherX 150 tool chain for batch 1, 100 and 10 000; IK on targets
made by FK of random in-limit configurations (tool in front of the waist axis, so Interbotix's
yaw = atan2(y, x) convention can express them): vinejax's ``solve_ik`` against
pytorch-kinematics' ``PseudoInverseIK`` on the same targets and tolerances (0.1 mm, 1 mrad), with
success rates and error percentiles — errors of both recomputed the same way (float64 FK of the
returned joints, with joint limits checked). Medians of repeated runs after a warm-up; float32
for both libraries. ``--quick`` uses fewer repeats and at most 1 000 targets for
pytorch-kinematics' IK (its 10 000-target solve takes minutes).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytorch_kinematics as pk  # noqa: E402
import torch  # noqa: E402

from vinejax import paths  # noqa: E402
from vinejax.kinematics import load_robot, solve_ik, tool_rotation  # noqa: E402

TOOL = "px150/ee_gripper_link"
POS_TOL, ROT_TOL = 1e-4, 1e-3


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up (compiles)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def fk_targets(chain, n: int, seed: int):
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(3 * n, chain.n))
    with jax.enable_x64(True):
        T = np.asarray(chain.fk(q))
    p = T[:, :3, 3]
    front = np.cos(np.arctan2(p[:, 1], p[:, 0]) - q[:, 0]) > 0.999
    q, p = q[front][:n], p[front][:n]
    pitch, roll = q[:, 1] + q[:, 2] + q[:, 3], q[:, 4]
    R = tool_rotation(np.arctan2(p[:, 1], p[:, 0]), pitch, roll)
    return q, p, pitch, roll, R


def errors(chain, q, p, R):
    """Position (m) and rotation (rad) error of joints q for targets (p, R), float64, and limits."""
    with jax.enable_x64(True):
        T = np.asarray(chain.fk(np.asarray(q, np.float64)))
    pos = np.linalg.norm(T[:, :3, 3] - p, axis=1)
    E = np.einsum("bji,bjk->bik", R, T[:, :3, :3])
    rot = np.arccos(np.clip((np.trace(E, axis1=1, axis2=2) - 1) / 2, -1, 1))
    inside = chain.within_limits(q, tol=1e-6)
    return pos, rot, inside


def pk_ik_solver(pk_chain, chain, retries: int, iterations: int):
    limits = torch.tensor(np.stack([chain.lower, chain.upper], 1), dtype=torch.float32)
    return pk.PseudoInverseIK(pk_chain, pos_tolerance=POS_TOL, rot_tolerance=ROT_TOL, num_retries=retries,
                              joint_limits=limits, max_iterations=iterations,
                              early_stopping_any_converged=True)


def pk_solve(solver, p, R):
    M = np.tile(np.eye(4), (len(p), 1, 1))
    M[:, :3, :3], M[:, :3, 3] = R, p
    sol = solver.solve(pk.Transform3d(matrix=torch.tensor(M, dtype=torch.float32)))
    conv = sol.converged.numpy()
    err = (sol.err_pos + sol.err_rot).numpy()
    pick = np.where(conv.any(1), conv.argmax(1), err.argmin(1))
    return sol.solutions.numpy()[np.arange(len(p)), pick].astype(np.float64)


def row(cols, widths):
    return "  ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(cols, widths)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats; pytorch-kinematics IK on ≤ 1000 targets")
    args = ap.parse_args()
    repeats = 5 if args.quick else 15
    robot = load_robot()
    chain = robot.chain(TOOL)
    pk_chain = pk.build_serial_chain_from_urdf(paths.PX150_URDF.read_bytes(), TOOL)
    # torch's intra-op threads can slow it down on a small, shared CPU: give it its better setting
    probe = torch.rand(10_000, 5)
    speed = {}
    for n in sorted({1, os.cpu_count() or 1}):
        torch.set_num_threads(n)
        speed[n] = median_time(lambda: pk_chain.forward_kinematics(probe).get_matrix(), 3)
    torch.set_num_threads(min(speed, key=speed.get))
    print(f"# kinematics benchmark — {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__}, torch {torch.__version__} ({torch.get_num_threads()} threads), float32")
    sizes = (1, 100, 10_000)

    print("\n## FK and Jacobian of the tool chain (5 joints): configurations per second")
    w = (10, 7, 14, 14, 8)
    print(row(["what", "batch", "vinejax", "pytorch-kin", "ratio"], w))
    rng = np.random.default_rng(0)
    for what in ("FK", "Jacobian"):
        for B in sizes:
            q = rng.uniform(chain.lower, chain.upper, size=(B, 5)).astype(np.float32)
            qj, qt = jax.numpy.asarray(q), torch.from_numpy(q)
            if what == "FK":
                t_v = median_time(lambda: chain.fk(qj).block_until_ready(), repeats)
                t_p = median_time(lambda: pk_chain.forward_kinematics(qt).get_matrix(), repeats)
            else:
                t_v = median_time(lambda: chain.jacobian(qj).block_until_ready(), repeats)
                t_p = median_time(lambda: pk_chain.jacobian(qt), repeats)
            print(row([what, B, f"{B / t_v:,.0f}", f"{B / t_p:,.0f}", f"{t_p / t_v:.1f}×"], w))

    print(f"\n## IK, FK-generated targets, tolerances {POS_TOL * 1e3:g} mm / {ROT_TOL * 1e3:g} mrad")
    print("vinejax: solve_ik (geometric seeds + projected LM; 'no geo seed': mid-point + 8 random seeds, "
          "40 LM iterations each); pytorch-kinematics: PseudoInverseIK, 10 random retries, 50 iterations, "
          "its joint-limit enforcement")
    w = (20, 6, 11, 10, 9, 11, 11, 11, 9)
    print(row(["solver", "batch", "solves/s", "latency", "success", "pos p50", "pos p99", "rot p99", "limits"], w))
    pk_solver = pk_ik_solver(pk_chain, chain, retries=10, iterations=50)
    ratios = {}
    for B in sizes:
        q, p, pitch, roll, R = fk_targets(chain, B, seed=B)
        results = {}
        t_v = median_time(lambda: solve_ik(chain, p, pitch, roll), repeats if B < 10_000 else max(3, repeats // 3))
        res = solve_ik(chain, p, pitch, roll)
        results["vinejax"] = (t_v, res.q, B)
        nb = min(B, 1000) if args.quick else B
        t0 = time.perf_counter()
        q_pk = pk_solve(pk_solver, p[:nb], R[:nb])
        t_p = time.perf_counter() - t0
        if B == 1:  # latency: median of a few more single solves
            t_p = median_time(lambda: pk_solve(pk_solver, p[:1], R[:1]), min(repeats, 5))
        results["pytorch-kinematics"] = (t_p, q_pk, nb)
        if B == 10_000:  # the optimiser alone: multi-start LM from the mid-point, random seeds
            kw = dict(geometric_seeds=False)
            t_g = median_time(lambda: solve_ik(chain, p, pitch, roll, **kw), 2)
            results["vinejax, no geo seed"] = (t_g, solve_ik(chain, p, pitch, roll, **kw).q, B)
        for name, (t, qs, n) in results.items():
            pos, rot, inside = errors(chain, qs, p[:n], R[:n])
            ok = (pos <= POS_TOL) & (rot <= ROT_TOL) & inside
            label = name if n == B else f"{name} ({n})"
            print(row([label, B, f"{n / t:,.0f}", f"{t * 1e3:.2f} ms", f"{100 * ok.mean():.2f}%",
                       f"{np.percentile(pos, 50) * 1e3:.4f}mm", f"{np.percentile(pos, 99) * 1e3:.4f}mm",
                       f"{np.percentile(rot, 99) * 1e3:.4f}mr", f"{100 * inside.mean():.0f}%"], w))
        ratios[B] = (results["pytorch-kinematics"][0] / results["pytorch-kinematics"][2]) / (t_v / B)
    print("\nvinejax / pytorch-kinematics IK throughput: "
          + ", ".join(f"batch {B}: {r:,.0f}×" for B, r in ratios.items()))

    # Control-loop use: one target per call, after warm-up.
    q, p, pitch, roll, R = fk_targets(chain, 200, seed=3)
    solve_ik(chain, p[0], pitch[0], roll[0])
    ts = []
    for i in range(len(p)):
        t = time.perf_counter()
        solve_ik(chain, p[i], pitch[i], roll[i])
        ts.append(time.perf_counter() - t)
    print(f"vinejax single-target latency after warm-up ({len(ts)} calls): median {np.median(ts) * 1e3:.3f} ms, "
          f"p90 {np.percentile(ts, 90) * 1e3:.3f} ms")

    # Every in-limit configuration, also reaching over the top, with the yaw given explicitly.
    rng = np.random.default_rng(7)
    q = rng.uniform(chain.lower, chain.upper, size=(10_000, 5))
    with jax.enable_x64(True):
        T = np.asarray(chain.fk(q))
    pitch, roll = q[:, 1] + q[:, 2] + q[:, 3], q[:, 4]
    t = median_time(lambda: solve_ik(chain, T[:, :3, 3], pitch, roll, yaw=q[:, 0]), 3)
    res = solve_ik(chain, T[:, :3, 3], pitch, roll, yaw=q[:, 0])
    pos, rot, inside = errors(chain, res.q, T[:, :3, 3], tool_rotation(q[:, 0], pitch, roll))
    ok = (pos <= POS_TOL) & (rot <= ROT_TOL) & inside
    print(f"vinejax, 10 000 unrestricted configurations with explicit yaw: {10_000 / t:,.0f} solves/s, "
          f"success {100 * ok.mean():.2f}%, pos max {pos.max() * 1e3:.4f} mm, rot max {rot.max() * 1e3:.4f} mrad")


if __name__ == "__main__":
    main()
