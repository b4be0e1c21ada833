"""Run by tests/test_scale_shard.py in a subprocess with 4 forced CPU devices (the XLA flag must
be set before jax is imported): the same inputs on 1 device and sharded over 4, saved as .npz."""

import os
import sys

os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from vinejax import devices  # noqa: E402
from vinejax.geometry import pack_features, plan_batch, plan_winners  # noqa: E402

# These batches are small (a few hundred rows); split them anyway, to test the split itself.
devices.MIN_ROWS_PER_DEVICE = 1
from vinejax.geometry.toy import random_truss  # noqa: E402
from vinejax.geometry.winners import WINNER_FIELDS  # noqa: E402
from vinejax.kinematics import load_robot, solve_ik, solve_ik_pose  # noqa: E402

out: dict[str, np.ndarray] = {"n_devices": np.array(len(jax.local_devices()))}
batch = pack_features([random_truss(i) for i in range(203)])       # 203: not a multiple of 4
for devs in (1, 4):
    w = plan_winners(batch, devices=devs)
    for f in WINNER_FIELDS:
        out[f"winners{devs}_{f}"] = np.asarray(getattr(w, f))
    full = plan_batch(batch, devices=devs)
    for f in ("index", "found", "reason", "cand_valid", "feasible", "xy"):
        out[f"batch{devs}_{f}"] = np.asarray(getattr(full, f))

chain = load_robot().chain("px150/ee_gripper_link")
rng = np.random.default_rng(7)
q = rng.uniform(chain.lower, chain.upper, (601, chain.n))
for devs in (1, 4):
    T = np.asarray(chain.fk(q, devices=devs))
    out[f"fk{devs}"] = T
    r = solve_ik(chain, T[:, :3, 3], np.pi / 2, 0.0, dtype=np.float64, devices=devs)
    rp = solve_ik_pose(chain, T, dtype=np.float64, devices=devs)
    for name, res in (("ik", r), ("pose", rp)):
        out[f"{name}{devs}_q"] = res.q
        out[f"{name}{devs}_success"] = res.success
        out[f"{name}{devs}_pos_err"] = res.pos_err_m
        out[f"{name}{devs}_rot_err"] = res.rot_err_rad
        out[f"{name}{devs}_tip"] = np.asarray(chain.fk(res.q, devices=1))

# Calibration of many set-ups: three of 15 poses and one with too few poses (its CalibrationError
# comes back in its place). Every set-up of one padded size: one compile of the sharded solve.
from vinejax.calibration.fk import marker_link_fk  # noqa: E402
from vinejax.calibration.solve import calibrate, calibrate_many  # noqa: E402
from vinejax.calibration.synthetic import synthetic_dataset  # noqa: E402

fk = marker_link_fk()[0]
setups = [synthetic_dataset(300 + k, fk, n_poses=15)[0] for k in range(3)]
setups.append(synthetic_dataset(399, fk, n_poses=5)[0])


def calib_rows(results):
    T = np.full((len(results), 4, 4), np.nan)
    for i, r in enumerate(results):
        if not isinstance(r, Exception):
            T[i] = r.T_base_cam
    return T, np.array([isinstance(r, Exception) for r in results])


def calibrate_or_error(s):
    try:
        return calibrate(s, fk)
    except Exception as e:  # noqa: BLE001  (the error is the result compared)
        return e


out["calib_loop_T"], out["calib_loop_failed"] = calib_rows([calibrate_or_error(s) for s in setups])
out["calib4_T"], out["calib4_failed"] = calib_rows(calibrate_many(setups, fk, devices=4))

# Compile count against the batch size: a first sweep warms the bucketed shapes; a second sweep
# over other sizes in the same buckets must compile nothing again. Counted as XLA backend
# compiles (every new executable: the kernels and the per-device programs of vinejax.devices).
from jax._src import dispatch, monitoring  # noqa: E402

compiles = []
monitoring.register_event_duration_secs_listener(
    lambda event, _secs, **_kw: compiles.append(event) if event == dispatch.BACKEND_COMPILE_EVENT else None)
pool = [random_truss(i) for i in range(500)]
for label, sizes in (("warm", (300, 500)), ("again", (260, 350, 470))):
    before = len(compiles)
    for b in sizes:
        plan_winners(pack_features(pool[:b], n_candidates=batch.n_candidates), devices=4)
        solve_ik(chain, out["fk1"][:b, :3, 3], np.pi / 2, 0.0, dtype=np.float64, devices=4)
        chain.fk(q[:b], devices=4).block_until_ready()
    out[f"compiles_{label}"] = np.array(len(compiles) - before)
before = len(compiles)
jax.jit(lambda x: x + 1)(np.ones(3))          # the counter sees a compile
out["compiles_probe"] = np.array(len(compiles) - before)

np.savez(sys.argv[1], **out)
