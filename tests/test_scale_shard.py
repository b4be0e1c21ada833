"""Sharding the batch axis over local JAX devices (vinejax.devices): plan_winners, plan_batch,
Chain.fk, solve_ik / solve_ik_pose and calibrate_many give the one-device results on 4 forced
CPU devices, and
their kernels do not compile again for new batch sizes. The 4-device run happens in a subprocess
(tests/_sharded_run.py): the XLA flag that forces host devices must be set before jax is imported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from vinejax.devices import BATCH_AXIS, batch_mesh, local_devices, on_rows, padded_rows, worth_splitting
from vinejax.errors import InputError
from vinejax.geometry.winners import WINNER_FIELDS

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("shard") / "run.npz"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "_sharded_run.py"), str(out)],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(np.load(out))


def test_four_forced_devices(sharded):
    assert int(sharded["n_devices"]) == 4


def test_sharded_winners_are_the_one_device_winners(sharded):
    for f in WINNER_FIELDS:
        a, b = sharded[f"winners1_{f}"], sharded[f"winners4_{f}"]
        assert a.shape == b.shape == (203,) + a.shape[1:], f
        if a.dtype.kind == "f":
            # float32 px near 1000: the per-device slice compiles to other vector code, a few ulps
            np.testing.assert_allclose(b, a, rtol=1e-6, atol=3e-4, err_msg=f)
        else:
            np.testing.assert_array_equal(b, a, err_msg=f)
    assert sharded["winners1_found"].sum() > 150      # a real set: most trusses have a grasp


def test_sharded_full_scorer_is_the_one_device_scorer(sharded):
    for f in ("index", "found", "reason", "cand_valid", "feasible"):
        np.testing.assert_array_equal(sharded[f"batch4_{f}"], sharded[f"batch1_{f}"], err_msg=f)
    np.testing.assert_allclose(sharded["batch4_xy"], sharded["batch1_xy"], rtol=1e-6, atol=3e-4)
    np.testing.assert_array_equal(sharded["batch4_index"], sharded["winners4_index"])


def test_sharded_fk_and_ik_equal_to_1e9_m(sharded):
    np.testing.assert_allclose(sharded["fk4"], sharded["fk1"], rtol=0, atol=1e-12)
    for name in ("ik", "pose"):
        np.testing.assert_array_equal(sharded[f"{name}4_success"], sharded[f"{name}1_success"])
        # Tip poses of the solutions agree to 1e-9 m. Joint angles agree except where a target has
        # two exact solutions (elbow up / down) whose costs tie to rounding.
        np.testing.assert_allclose(sharded[f"{name}4_tip"], sharded[f"{name}1_tip"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(sharded[f"{name}4_pos_err"], sharded[f"{name}1_pos_err"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(sharded[f"{name}4_rot_err"], sharded[f"{name}1_rot_err"], rtol=0, atol=1e-8)
    assert sharded["pose1_success"].mean() > 0.99       # FK-generated full poses: reachable
    same_q = np.abs(sharded["pose4_q"] - sharded["pose1_q"]).max(axis=1) < 1e-9
    assert same_q.mean() > 0.9


def test_calibrate_many_over_four_devices_is_calibrate_per_set_up(sharded):
    loop, failed = sharded["calib_loop_T"], sharded["calib_loop_failed"]
    assert failed.tolist() == [False] * 3 + [True]        # the 5-pose set-up is refused, the rest solve
    assert np.array_equal(sharded["calib4_failed"], failed)
    T = sharded["calib4_T"][~failed]
    assert np.abs(T[:, :3, 3] - loop[~failed][:, :3, 3]).max() < 1e-8            # m
    assert np.abs(T[:, :3, :3] - loop[~failed][:, :3, :3]).max() < 1e-8


def test_compile_count_does_not_grow_with_the_batch(sharded):
    assert int(sharded["compiles_probe"]) == 1      # the counter counts backend compiles
    assert int(sharded["compiles_warm"]) > 0        # the first sweep compiled its buckets
    assert int(sharded["compiles_again"]) == 0


def test_one_device_is_a_plain_call():
    assert batch_mesh(1) is None
    calls = []
    out = on_rows(lambda x, y: calls.append(x.shape) or x + y, (np.ones(3),), None, 1.0)
    assert calls == [(3,)] and np.array_equal(out, np.full(3, 2.0))


def test_padding_and_device_arguments():
    mesh = batch_mesh(local_devices())
    assert padded_rows(5, None) == 5
    assert padded_rows(5, None, sizes=(16, 256)) == 16
    assert padded_rows(300, None, sizes=(16, 256)) == 512
    if mesh is not None:
        assert mesh.axis_names == (BATCH_AXIS,)
    with pytest.raises(InputError):
        local_devices(len(jax.local_devices()) + 1)
    with pytest.raises(InputError):
        local_devices([])


def test_small_batches_of_cheap_rows_stay_on_one_device():
    assert not worth_splitting(32, 4) and not worth_splitting(1023, 4) and worth_splitting(1024, 4)
    assert worth_splitting(4, 4, min_rows_per_device=1) and not worth_splitting(3, 4, min_rows_per_device=1)
    assert not worth_splitting(10_000, 1)
