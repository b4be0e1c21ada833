"""The host path (float64 Python, no JAX dispatch) against the compiled JAX kernels it stands in
for: FK on the PincherX 150 and on a generic tree, and IK on 10 000 targets solved in small
batches against one batched solve (same success flags, same joints, same errors)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.test_kinematics_fk import GENERIC_URDF
from vinejax.kinematics import host, load_robot, robot_from_urdf_string, solve_ik

TOOL = "px150/ee_gripper_link"


@pytest.fixture(scope="module")
def chain():
    return load_robot().chain(TOOL)


def _jax_fk64(ch, q):
    with jax.enable_x64(True):
        return np.asarray(ch.fk(jnp.asarray(q, jnp.float64)))


@pytest.mark.parametrize("tip", [TOOL, "px150/left_finger_link"])
def test_host_fk_equals_jax_fk_px150(tip):
    ch = load_robot().chain(tip)
    rng = np.random.default_rng(21)
    q = rng.uniform(ch.lower, ch.upper, size=(500, ch.n))
    with jax.enable_x64(True):
        T_host = np.concatenate([ch.fk(q[i:i + 5]) for i in range(0, 500, 5)])   # few rows: host
        assert isinstance(ch.fk(q[0]), np.ndarray) and ch.fk(q[0]).dtype == np.float64
    assert np.max(np.abs(T_host - _jax_fk64(ch, q))) < 1e-13


def test_host_fk_equals_jax_fk_on_a_generic_tree():
    """rpy origins, a non-principal axis, a prismatic joint, a mimic with multiplier and offset."""
    ch = robot_from_urdf_string(GENERIC_URDF).chain("tip")
    rng = np.random.default_rng(22)
    lo = np.where(np.isfinite(ch.lower), ch.lower, -np.pi)
    hi = np.where(np.isfinite(ch.upper), ch.upper, np.pi)
    q = rng.uniform(lo, hi, size=(200, ch.n))
    with jax.enable_x64(True):
        T_host = np.stack([ch.fk(qi) for qi in q])
    assert np.max(np.abs(T_host - _jax_fk64(ch, q))) < 1e-13


def test_host_fk_shapes_and_dtypes(chain):
    q = np.zeros((2, 3, 5))
    T = chain.fk(q)                          # 6 configurations, float64 without x64: float32 as JAX
    assert isinstance(T, np.ndarray) and T.shape == (2, 3, 4, 4) and T.dtype == np.float32
    assert chain.fk([0.0] * 5).shape == (4, 4)
    assert isinstance(chain.fk(np.zeros((host.FK_HOST_MAX_ROWS + 1, 5))), jax.Array)   # larger: JAX
    assert isinstance(chain.fk(jnp.zeros(5)), jax.Array)                             # a jax.Array: JAX
    np.testing.assert_allclose(chain.fk(np.zeros(5)), np.asarray(chain.fk(jnp.zeros(5))), atol=1e-6)


def _mixed_targets(chain, n, seed):
    """n targets: FK of in-limit configurations in front of the waist axis (yaw = atan2), a
    tenth reaching over the top with the yaw given, 2 % out of reach. Float64."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(4 * n, chain.n))
    T = _jax_fk64(chain, q)
    p = T[:, :3, 3]
    front = np.cos(np.arctan2(p[:, 1], p[:, 0]) - q[:, 0]) > 0.999
    n_over, n_far = n // 10, n // 50
    qf, pf = q[front][: n - n_over - n_far], p[front][: n - n_over - n_far]
    qo, po = q[~front][:n_over], p[~front][:n_over]
    far = rng.normal(size=(n_far, 3))
    far = 0.6 * far / np.linalg.norm(far, axis=1, keepdims=True)
    pos = np.concatenate([pf, po, far])
    pitch = np.concatenate([qf[:, 1] + qf[:, 2] + qf[:, 3], qo[:, 1] + qo[:, 2] + qo[:, 3], np.full(n_far, 1.2)])
    roll = np.concatenate([qf[:, 4], qo[:, 4], np.zeros(n_far)])
    yaw = np.concatenate([np.arctan2(pf[:, 1], pf[:, 0]), qo[:, 0], np.arctan2(far[:, 1], far[:, 0])])
    return pos, pitch, roll, yaw


def test_host_ik_equals_batched_ik_on_10000_targets(chain):
    pos, pitch, roll, yaw = _mixed_targets(chain, 10_000, seed=23)
    ref = solve_ik(chain, pos, pitch, roll, yaw=yaw)                     # one batch: the JAX solver
    sizes = [1, 2, 5, 16, 3, 1, 8, 16, 11, 1]
    q, ok, pe, re = [], [], [], []
    i, k = 0, 0
    while i < len(pos):
        j = min(i + sizes[k % len(sizes)], len(pos))
        r = solve_ik(chain, pos[i:j], pitch[i:j], roll[i:j], yaw=yaw[i:j])   # ≤ 16: the host path
        q.append(r.q)
        ok.append(r.success)
        pe.append(r.pos_err_m)
        re.append(r.rot_err_rad)
        i, k = j, k + 1
    q, ok, pe, re = (np.concatenate(a) for a in (q, ok, pe, re))
    assert ref.success.mean() > 0.97 and (~ref.success).sum() >= 200      # the far ones fail
    np.testing.assert_array_equal(ok, ref.success)
    assert chain.within_limits(q).all()
    assert np.max(np.abs(q - ref.q)[ok]) < 2e-3                          # the same branch, polished
    assert np.all(pe[ok] <= 1e-4) and np.all(re[ok] <= 1e-3)
    # failures are the batched solver's own answer (the host path hands them over)
    np.testing.assert_allclose(q[~ok], ref.q[~ok], atol=1e-5)
    np.testing.assert_allclose(pe[~ok], ref.pos_err_m[~ok], rtol=1e-5, atol=1e-7)
    assert q.dtype == ref.q.dtype and pe.dtype == ref.pos_err_m.dtype and re.dtype == ref.rot_err_rad.dtype


def test_host_ik_single_target_and_seed(chain):
    q0 = np.array([0.3, -0.4, 0.5, 0.6, -0.2])
    T = _jax_fk64(chain, q0[None])[0]
    p, pitch = T[:3, 3], q0[1] + q0[2] + q0[3]
    res = solve_ik(chain, p, pitch, q0[4])
    assert res.q.shape == (5,) and bool(res.success)
    np.testing.assert_allclose(res.q, q0, atol=1e-9)                    # closed form: exact
    assert res.pos_err_m < 1e-12
    # elbow-down configuration given as the seed: the geometric seeds come first (same as batched)
    seeded = solve_ik(chain, p, pitch, q0[4], q_seed=q0)
    np.testing.assert_allclose(seeded.q, res.q, atol=1e-12)
    # an unreachable target: the batched solver's nearest answer, not a success
    far = solve_ik(chain, [0.8, 0.0, 0.1], 0.0, 0.0)
    assert not bool(far.success) and chain.within_limits(far.q) and np.isfinite(far.pos_err_m)
