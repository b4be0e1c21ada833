"""IK of vinejax.kinematics: FK-generated targets (FK is checked against pytorch-kinematics in
test_kinematics_fk.py), limits, unreachable targets, bad input, recompilation."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from jax_compiles import assert_no_recompile, count_compiles

from vinejax.errors import InputError, RobotModelError
from vinejax.kinematics import load_robot, robot_from_urdf_string
from vinejax.kinematics.ik import IKResult, solve_ik, solve_ik_pose, tool_rotation

TOOL = "px150/ee_gripper_link"


@pytest.fixture(scope="module")
def chain():
    return load_robot().chain(TOOL)


def _fk64(chain, q):
    import jax
    with jax.enable_x64(True):
        return np.asarray(chain.fk(np.asarray(q, np.float64)))


def _fk_targets(chain, n, seed):
    """Random in-limit configurations and their tool poses (float64)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(n, chain.n))
    return q, _fk64(chain, q)


def _pose_errors(chain, q, p, R):
    T = _fk64(chain, q)
    pos = np.linalg.norm(T[:, :3, 3] - p, axis=1)
    E = np.einsum("bji,bjk->bik", R, T[:, :3, :3])  # R_target^T R
    rot = np.arccos(np.clip((np.trace(E, axis1=1, axis2=2) - 1) / 2, -1, 1))
    return pos, rot


def test_fk_targets_interbotix_convention(chain):
    """10 000 targets from FK of random configurations whose tool lies in front of the waist axis
    (there yaw = atan2(y, x) equals the waist angle, so the convention can express the pose)."""
    q, T = _fk_targets(chain, 16000, seed=11)
    p = T[:, :3, 3]
    front = np.cos(np.arctan2(p[:, 1], p[:, 0]) - q[:, 0]) > 0.999
    q, T, p = q[front][:10000], T[front][:10000], p[front][:10000]
    assert len(q) == 10000
    pitch, roll = q[:, 1] + q[:, 2] + q[:, 3], q[:, 4]
    res = solve_ik(chain, p, pitch, roll)
    assert isinstance(res, IKResult) and res.q.shape == (10000, 5)
    assert res.success.mean() >= 0.999
    assert chain.within_limits(res.q).all()
    assert np.isfinite(res.q).all()
    # errors recomputed independently in float64 from the returned joints
    yaw = np.arctan2(p[:, 1], p[:, 0])
    pos, rot = _pose_errors(chain, res.q, p, tool_rotation(yaw, pitch, roll))
    ok = res.success
    assert np.all(pos[ok] <= 1.05e-4) and np.all(rot[ok] <= 1.05e-3)
    np.testing.assert_allclose(res.pos_err_m, pos, atol=2e-6)


def test_fk_targets_any_configuration_with_explicit_yaw(chain):
    """Every in-limit configuration (reaching over the top too) is solved when the yaw is given."""
    q, T = _fk_targets(chain, 10000, seed=12)  # (the batch size of the test above: one compile)
    p = T[:, :3, 3]
    pitch, roll = q[:, 1] + q[:, 2] + q[:, 3], q[:, 4]
    res = solve_ik(chain, p, pitch, roll, yaw=q[:, 0])
    assert res.success.mean() >= 0.999
    pos, rot = _pose_errors(chain, res.q, p, tool_rotation(q[:, 0], pitch, roll))
    assert np.all(pos[res.success] <= 1.05e-4) and np.all(rot[res.success] <= 1.05e-3)
    assert chain.within_limits(res.q).all()


def test_single_target_home_and_straight_down(chain):
    res = solve_ik(chain, [0.358575, 0.0, 0.25457], 0.0, 0.0)
    assert res.q.shape == (5,) and bool(res.success)
    np.testing.assert_allclose(res.q, 0.0, atol=2e-3)  # home: all zeros (elbow-up branch)
    res = solve_ik(chain, [0.25, 0.1, 0.05], np.pi / 2, 0.3)
    assert bool(res.success)
    T = _fk64(chain, res.q[None])[0]
    np.testing.assert_allclose(T[:3, 0], [0, 0, -1], atol=2e-3)  # tool x axis straight down
    np.testing.assert_allclose(T[:3, 3], [0.25, 0.1, 0.05], atol=1e-4)


def test_float64_solve(chain):
    import jax
    q0 = np.array([0.3, -0.2, 0.4, 0.5, 0.1])
    with jax.enable_x64(True):
        T = _fk64(chain, q0[None])[0]
        res = solve_ik(chain, T[:3, 3], q0[1] + q0[2] + q0[3], q0[4], dtype=np.float64)
    assert res.q.dtype == np.float64 and bool(res.success)
    assert res.pos_err_m < 1e-10 and res.rot_err_rad < 1e-9
    np.testing.assert_allclose(res.q, q0, atol=1e-9)
    with pytest.raises(InputError, match="jax_enable_x64"):
        solve_ik(chain, T[:3, 3], 0.0, 0.0, dtype=np.float64)


def test_on_the_z_axis_yaw_is_zero(chain):
    # x = y = 0: atan2(0, 0) = 0, so the waist comes out at 0 (or ±π, reaching over)
    res = solve_ik(chain, [0.0, 0.0, 0.42], -np.pi / 2, 0.0)
    assert bool(res.success)
    assert min(abs(res.q[0]), abs(abs(res.q[0]) - np.pi)) < 1e-3


def test_unreachable_is_a_failure_with_nearest_solution(chain):
    p = np.array([[1.0, 0.2, 0.3], [0.0, 0.0, 0.6], [0.15, 0.0, -0.6]])
    res = solve_ik(chain, p, [0.0, -np.pi / 2, np.pi / 2], 0.0)
    assert not res.success.any()
    assert np.isfinite(res.q).all() and np.isfinite(res.pos_err_m).all() and np.isfinite(res.rot_err_rad).all()
    assert chain.within_limits(res.q).all()
    # straight up above the base, tool up: the nearest is the whole arm stretched up from the
    # shoulder axis (upper arm |(0.05, 0.15)|, then forearm + tool in line)
    reach_up = 0.06566 + 0.03891 + np.hypot(0.05, 0.15) + 0.15 + 0.158575
    assert res.pos_err_m[1] == pytest.approx(0.6 - reach_up, abs=2e-3)
    # the reported error is the real one
    rot = tool_rotation(np.arctan2(p[:, 1], p[:, 0]), [0.0, -np.pi / 2, np.pi / 2], 0.0)
    pos, _ = _pose_errors(chain, res.q, p, rot)
    np.testing.assert_allclose(res.pos_err_m, pos, atol=1e-5)


def test_targets_at_joint_limits(chain):
    rng = np.random.default_rng(13)
    q = rng.uniform(chain.lower, chain.upper, size=(240, 5))
    for k in (1, 2, 3):  # shoulder, elbow, wrist_angle pinned at a bound
        q[(k - 1) * 40:k * 40, k] = chain.lower[k]
        q[120 + (k - 1) * 40:120 + k * 40, k] = chain.upper[k]
    T = _fk64(chain, q)
    res = solve_ik(chain, T[:, :3, 3], q[:, 1] + q[:, 2] + q[:, 3], q[:, 4], yaw=q[:, 0])
    assert res.success.mean() >= 0.99
    assert chain.within_limits(res.q).all()


def test_q_seed_is_used_and_shapes_checked(chain):
    q0 = np.array([0.3, -0.4, 0.5, 0.6, -0.2])
    T = _fk64(chain, q0[None])[0]
    res = solve_ik(chain, T[:3, 3], q0[1] + q0[2] + q0[3], q0[4], q_seed=q0)
    assert bool(res.success)
    with pytest.raises(InputError, match="q_seed"):
        solve_ik(chain, T[:3, 3], 0.0, 0.0, q_seed=np.zeros(4))


def test_full_pose_with_weights_on_a_generic_chain():
    """solve_ik_pose on a 3-DoF planar-free chain (no geometric seed): position-only weights."""
    urdf = """<robot name="r3"><link name="b"/><link name="l1"/><link name="l2"/><link name="t"/>
      <joint name="a" type="revolute"><parent link="b"/><child link="l1"/><origin xyz="0 0 0.1"/>
        <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="b2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.05" rpy="0.2 0 0"/>
        <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
      <joint name="c" type="prismatic"><parent link="l2"/><child link="t"/><origin xyz="0.2 0 0"/>
        <axis xyz="1 0 0"/><limit lower="0" upper="0.15" effort="1" velocity="1"/></joint></robot>"""
    ch = robot_from_urdf_string(urdf).chain("t")
    rng = np.random.default_rng(14)
    q = rng.uniform(ch.lower, ch.upper, size=(200, 3))
    T = _fk64(ch, q)
    res = solve_ik_pose(ch, T, weights=(1, 1, 1, 0, 0, 0))
    assert res.success.mean() >= 0.99
    pos = np.linalg.norm(_fk64(ch, res.q)[:, :3, 3] - T[:, :3, 3], axis=1)
    assert np.all(pos[res.success] <= 1.05e-4)
    # full pose on the PincherX: its 6-D target from FK is met
    px = load_robot().chain(TOOL)
    qp, Tp = _fk_targets(px, 240, seed=15)
    res = solve_ik_pose(px, Tp)
    assert res.success.mean() >= 0.99


def test_bad_input_names_what_is_wrong(chain, tmp_path):
    with pytest.raises(InputError, match="position"):
        solve_ik(chain, np.zeros((4, 2)), 0.0, 0.0)
    with pytest.raises(InputError, match=r"position\[1\] is not finite"):
        solve_ik(chain, [[0.2, 0, 0.1], [np.nan, 0, 0.1]], 0.0, 0.0)
    with pytest.raises(InputError, match="pitch"):
        solve_ik(chain, np.zeros((3, 3)) + 0.2, np.zeros(2), 0.0)
    with pytest.raises(InputError, match="roll"):
        solve_ik(chain, [0.2, 0, 0.1], 0.0, np.inf)
    with pytest.raises(InputError, match="T_target"):
        solve_ik_pose(chain, np.eye(3))
    with pytest.raises(InputError, match="no rotation matrix"):
        solve_ik_pose(chain, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="Chain"):
        solve_ik("px150", [0.2, 0, 0.1], 0.0, 0.0)
    with pytest.raises(InputError, match="position must be numbers, got 'abc'"):
        solve_ik(chain, "abc", 0.0, 0.0)
    with pytest.raises(InputError, match="pitch must be numbers"):
        solve_ik(chain, [0.2, 0, 0.1], "steep", 0.0)
    with pytest.raises(InputError, match="T_target must be numbers"):
        solve_ik_pose(chain, [[1, 0], [0, 1, 2]])
    with pytest.raises(RobotModelError, match="unknown link 'px150/nope'"):
        load_robot().chain("px150/nope")
    with pytest.raises(InputError, match=r"shape \(\.\.\., 5\)"):
        chain.fk(np.zeros((3, 4)))
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(RobotModelError, match="cannot parse URDF"):
        load_robot(bad)
    with pytest.raises(RobotModelError, match="not found"):
        load_robot(tmp_path / "missing.urdf")
    with pytest.raises(RobotModelError, match="unsupported type 'floating'"):
        robot_from_urdf_string("<robot name='f'><link name='a'/><link name='b'/><joint name='j' "
                               "type='floating'><parent link='a'/><child link='b'/></joint></robot>")


def test_no_recompilation_for_the_same_batch_size(chain):
    rng = np.random.default_rng(16)
    for k in range(3):
        q = rng.uniform(chain.lower, chain.upper, size=(64, 5))
        T = _fk64(chain, q)
        p = T[:, :3, 3].copy()
        p[:5] = [2.0, 0.0, 0.0]  # a few unreachable ones exercise the retry pass too
        with count_compiles() as seen:
            solve_ik(chain, p, q[:, 1] + q[:, 2] + q[:, 3], q[:, 4], yaw=q[:, 0])
        assert k == 0 or not seen, f"solve_ik recompiled for new targets of the same shape ({len(seen)})"
    with count_compiles() as seen:
        chain.fk(jnp.asarray(rng.uniform(size=(7, 5)), jnp.float32))  # a jax.Array: JAX kernel
    assert len(seen) >= 1  # a new batch shape compiles FK once ...
    with assert_no_recompile("the same batch shape"):
        chain.fk(jnp.asarray(rng.uniform(size=(7, 5)), jnp.float32))  # ... and only once
