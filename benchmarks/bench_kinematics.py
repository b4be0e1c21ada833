"""Kinematics benchmark: vinejax (JAX, CPU) beside pytorch-kinematics, roboticstoolbox-python and
Pinocchio in the same run.

    python benchmarks/bench_kinematics.py [--quick]

FK and Jacobian throughput of the PincherX 150 tool chain for batch 1, 100 and 10 000; IK on targets
made by FK of random in-limit configurations (tool in front of the waist axis, so Interbotix's
yaw = atan2(y, x) convention can express them): vinejax's ``solve_ik`` against
pytorch-kinematics' ``PseudoInverseIK`` on the same targets and tolerances (0.1 mm, 1 mrad), with
success rates and error percentiles. Then the control-loop view: one configuration or target per
call (vinejax's host path, its JAX kernel forced, roboticstoolbox's C++ ``fkine`` / ``ik_LM`` /
``ik_GN`` with the 5-DoF weights as its mask, its own restarts and ``joint_limits=True``,
Pinocchio's FK with a Levenberg–Marquardt loop in NumPy), and small batches on vinejax's host
path against its JAX kernel (where the threshold ``host.HOST_MAX_ROWS`` comes from). Every
solver's errors are recomputed the same way: vinejax's float64 FK of the returned joints (checked
against pytorch-kinematics and yourdfpy in the tests), with joint limits checked. A peer that is
not installed is skipped with a line saying so. Medians of repeated runs after a warm-up; float32
for the batched libraries. ``--quick`` uses fewer repeats and at most 1 000 targets for
pytorch-kinematics' IK (its 10 000-target solve takes minutes) and 300 for the per-call peers.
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
from vinejax.kinematics import host, load_robot, solve_ik, tool_rotation  # noqa: E402

try:
    import roboticstoolbox as rtb  # noqa: E402
except ImportError:
    rtb = None
try:
    import pinocchio as pin  # noqa: E402
except ImportError:
    pin = None

TOOL = "px150/ee_gripper_link"
POS_TOL, ROT_TOL = 1e-4, 1e-3
#: vinejax's default IK residual weights (m, and m per rad): the peers' mask / weights too.
WEIGHTS = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])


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


class PinocchioLM:
    """Pinocchio's FK and frame Jacobian with a projected Levenberg–Marquardt loop in NumPy: the
    same weights and tolerances as vinejax, the limits' mid-point then random restarts."""

    def __init__(self, restarts: int = 10, iterations: int = 40):
        full = pin.buildModelFromUrdf(str(paths.PX150_URDF))
        arm = [full.getJointId(n) for n in ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")]
        lock = [j for j in range(1, full.njoints) if j not in arm]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(TOOL)
        self.lo, self.hi = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        self.restarts, self.iterations = restarts, iterations
        self.rng = np.random.default_rng(0)

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.fid].homogeneous

    def _residual(self, q, target):
        pin.framesForwardKinematics(self.model, self.data, q)
        M = self.data.oMf[self.fid]
        return np.concatenate([target.translation - M.translation, pin.log3(target.rotation @ M.rotation.T)])

    def solve(self, T):
        target = pin.SE3(T[:3, :3], T[:3, 3])
        best, best_c = None, np.inf
        for r in range(self.restarts):
            q = self.rng.uniform(self.lo, self.hi) if r else 0.5 * (self.lo + self.hi)
            e = self._residual(q, target)
            c, mu = float((WEIGHTS * e) @ (WEIGHTS * e)), 1.0
            for _ in range(self.iterations):
                if np.linalg.norm(e[:3]) <= POS_TOL and np.linalg.norm(e[3:]) <= ROT_TOL:
                    return q
                J = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
                Jw, ew = J * WEIGHTS[:, None], e * WEIGHTS
                dq = np.linalg.solve(Jw.T @ Jw + (mu * c + 1e-9) * np.eye(5), Jw.T @ ew)
                qn = np.clip(q + dq, self.lo, self.hi)
                en = self._residual(qn, target)
                cn = float((WEIGHTS * en) @ (WEIGHTS * en))
                if cn < c:
                    q, e, c, mu = qn, en, cn, max(mu / 3, 1e-6)
                else:
                    mu = min(mu * 4, 1e6)
                    self._residual(q, target)   # the data back at q for the next Jacobian
            if c < best_c:
                best, best_c = q, c
        return best


def per_call_latency(fn, args, repeats: int = 1) -> float:
    """Median seconds of ``fn(a)`` over the items of ``args`` (after one warm-up call)."""
    fn(args[0])
    ts = []
    for a in args:
        for _ in range(repeats):
            t = time.perf_counter()
            fn(a)
            ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def poses(p, R):
    M = np.tile(np.eye(4), (len(p), 1, 1))
    M[:, :3, :3], M[:, :3, 3] = R, p
    return M


def control_loop_section(chain, pk_chain, n_targets: int) -> None:
    """One configuration / target per call, then small batches: host path against JAX kernel."""
    peers = []
    if rtb is None:
        print("# skipped roboticstoolbox-python: not installed (python3 -m pip install roboticstoolbox-python)")
    else:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            ets = rtb.Robot.URDF(str(paths.PX150_URDF)).ets(end=TOOL)
        # its stopping rule E = ½ eᵀ diag(mask) e: mask = weights², tol below ½ (0.1 mm)²
        mask, tol = WEIGHTS ** 2, 0.05 * POS_TOL ** 2
        peers.append(("roboticstoolbox ets.ik_LM (C++)", ("roboticstoolbox ets.fkine (C++)", ets.fkine),
                      lambda T: ets.ik_LM(T, mask=mask, tol=tol, joint_limits=True).q))
        peers.append(("roboticstoolbox ets.ik_GN (C++)", None,
                      lambda T: ets.ik_GN(T, mask=mask, tol=tol, joint_limits=True, pinv=True).q))
    if pin is None:
        print("# skipped Pinocchio: not installed (python3 -m pip install pin)")
    else:
        pl = PinocchioLM()
        peers.append(("Pinocchio FK + LM loop (NumPy)", ("Pinocchio framesForwardKinematics", pl.fk), pl.solve))

    q, p, pitch, roll, R = fk_targets(chain, n_targets, seed=5)
    q32 = q.astype(np.float32)
    print(f"\n## One configuration per call (control loop): FK latency, median over {min(len(q), 200)} calls")
    w = (34, 12)
    print(row(["FK of the tool", "latency"], w))
    fks = [("vinejax chain.fk, NumPy in (host)", lambda x: chain.fk(x), q),
           ("vinejax chain.fk, jax.Array in", lambda x: chain.fk(x).block_until_ready(),
            [jax.numpy.asarray(x) for x in q32[:200]]),
           ("pytorch-kinematics", lambda x: pk_chain.forward_kinematics(x).get_matrix(),
            [torch.from_numpy(x) for x in q32[:200]])]
    fks += [(fk[0], fk[1], q) for _, fk, _ in peers if fk is not None]
    for name, fn, args in fks:
        print(row([name, f"{per_call_latency(fn, args[:200], 3) * 1e6:.1f} us"], w))

    print(f"\n## One target per call: {len(p)} FK-generated targets, errors by vinejax's float64 FK, "
          f"success = {POS_TOL * 1e3:g} mm / {ROT_TOL * 1e3:g} mrad and in limits")
    w = (34, 10, 12, 9, 11, 11)
    print(row(["solver", "solves/s", "single p50", "success", "pos p99", "rot p99"], w))
    T = poses(p, R)
    saved = host.HOST_MAX_ROWS
    solvers = [("vinejax solve_ik (host path)", lambda i: solve_ik(chain, p[i], pitch[i], roll[i]).q)]

    def jax_kernel(i):
        host.HOST_MAX_ROWS = 0
        try:
            return solve_ik(chain, p[i], pitch[i], roll[i]).q
        finally:
            host.HOST_MAX_ROWS = saved
    solvers.append(("vinejax solve_ik (JAX kernel forced)", jax_kernel))
    solvers += [(name, (lambda i, f=solve: f(T[i]))) for name, _, solve in peers]
    idx = list(range(len(p)))
    for name, fn in solvers:
        fn(0)   # warm-up (compiles)
        t0 = time.perf_counter()
        qs = np.array([fn(i) for i in idx])
        rate = len(idx) / (time.perf_counter() - t0)
        lat = per_call_latency(fn, idx[:200])
        pos, rot, inside = errors(chain, qs, p, R)
        ok = (pos <= POS_TOL) & (rot <= ROT_TOL) & inside
        print(row([name, f"{rate:,.0f}", f"{lat * 1e3:.3f} ms", f"{100 * ok.mean():.1f}%",
                   f"{np.percentile(pos, 99) * 1e3:.4f}mm", f"{np.percentile(rot, 99) * 1e3:.4f}mr"], w))

    print("\n## Small batches, NumPy in and out: vinejax's host path against its JAX kernel (median per call)")
    w = (6, 13, 13, 13, 13)
    print(row(["batch", "FK host", "FK JAX", "IK host", "IK JAX"], w))
    saved_fk = host.FK_HOST_MAX_ROWS
    for B in (1, 2, 4, 8, 16, 32):
        qb, pb, tb, rb = q32[:B], p[:B], pitch[:B], roll[:B]
        out = []
        for what, fn in (("FK", lambda: np.asarray(chain.fk(qb))), ("IK", lambda: solve_ik(chain, pb, tb, rb))):
            for forced in (False, True):
                host.HOST_MAX_ROWS, host.FK_HOST_MAX_ROWS = (0, 0) if forced else (64, 64)
                try:
                    out.append(f"{median_time(fn, 50 if what == 'FK' else 30) * 1e6:.1f} us")
                finally:
                    host.HOST_MAX_ROWS, host.FK_HOST_MAX_ROWS = saved, saved_fk
        print(row([B, *out], w))
    print(f"the host path is taken up to host.FK_HOST_MAX_ROWS = {saved_fk} configurations (FK, "
          f"NumPy input) and host.HOST_MAX_ROWS = {saved} targets (IK)")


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

    control_loop_section(chain, pk_chain, 300 if args.quick else 2000)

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
