"""FK and Jacobians of vinejax.kinematics against independent references.

References: pytorch-kinematics (its own URDF parser and FK), yourdfpy's scene-graph FK, the
PincherX 150's closed form at home and sleep, and jax.jacfwd for the analytic Jacobian.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pytorch_kinematics as pk
import torch
import yourdfpy

from vinejax import paths
from vinejax.kinematics import load_robot, robot_from_urdf_string

TOOL = "px150/ee_gripper_link"
ARM = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")

# A made-up tree exercising what the PincherX 150 lacks: rpy origins, a non-principal axis, a
# continuous joint, a negative axis, a branch, a mimic with multiplier and offset, a prismatic tip.
GENERIC_URDF = """<?xml version="1.0"?>
<robot name="generic">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 -0.02 0.3" rpy="0.3 -0.2 0.7"/><axis xyz="0.48 0.6 0.64"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.25 0" rpy="1.2 0 0"/><axis xyz="0 0 -1"/></joint>
  <joint name="j3" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0.05 0 0.1" rpy="0 0.4 0"/><axis xyz="0.6 0.8 0"/>
    <limit lower="0" upper="0.3" effort="1" velocity="1"/></joint>
  <joint name="f1" type="fixed"><parent link="c"/><child link="d"/><origin xyz="0 0 0.12" rpy="0.1 0.2 0.3"/></joint>
  <joint name="m1" type="revolute"><parent link="d"/><child link="tip"/>
    <origin xyz="0.07 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/><mimic joint="j2" multiplier="-0.5" offset="0.2"/></joint>
  <joint name="j4" type="revolute"><parent link="a"/><child link="e"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def _random_q(lower, upper, n, seed):
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(lower), lower, -np.pi)
    hi = np.where(np.isfinite(upper), upper, np.pi)
    return rng.uniform(lo, hi, size=(n, len(lo)))


@pytest.fixture()
def pk64(monkeypatch):
    """pytorch-kinematics chains built in float64 throughout.

    pytorch-kinematics parses URDF origins and joint axes into float32 tensors (its
    ``urdf._convert_transform``, ``Joint(dtype=float32)``, ``Chain(dtype=float32)`` defaults), which
    alone costs ~1e-8 m over this arm; ``.to(float64)`` afterwards cannot restore the digits. For a
    1e-9 m comparison these three defaults are switched to float64 (the origins built from its own
    parser's ``xyz``/``rpy`` with its own ``quaternion_from_euler``). Tree, joint motion, FK and
    Jacobian are pytorch-kinematics' own code.
    """
    import pytorch_kinematics.chain as pk_chain
    import pytorch_kinematics.frame as pk_frame
    import pytorch_kinematics.transforms as tf
    import pytorch_kinematics.urdf as pk_urdf

    def convert64(origin):
        if origin is None:
            return tf.Transform3d(dtype=torch.float64)
        rpy = torch.tensor(origin.rpy, dtype=torch.float64)
        return tf.Transform3d(rot=tf.quaternion_from_euler(rpy, "sxyz"),
                              pos=torch.tensor(origin.xyz, dtype=torch.float64), dtype=torch.float64)

    def float64_default(init):
        def wrapped(self, *args, **kwargs):
            kwargs.setdefault("dtype", torch.float64)
            init(self, *args, **kwargs)
        return wrapped

    monkeypatch.setattr(pk_urdf, "_convert_transform", convert64)
    monkeypatch.setattr(pk_frame.Joint, "__init__", float64_default(pk_frame.Joint.__init__))
    monkeypatch.setattr(pk_chain.Chain, "__init__", float64_default(pk_chain.Chain.__init__))

    def build(data, tip=None):
        ch = pk.build_chain_from_urdf(data) if tip is None else pk.build_serial_chain_from_urdf(data, tip)
        assert ch.dtype == torch.float64
        return ch
    return build


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def urdf_bytes():
    return paths.PX150_URDF.read_bytes()


def test_robot_structure(robot):
    assert robot.joint_names == (*ARM, "gripper", "left_finger")
    assert robot.link_names[0] == "px150/base_link"
    assert all(n.startswith("px150/") for n in robot.link_names)
    for tip in (TOOL, "px150/ar_tag_link"):
        ch = robot.chain(tip)
        assert ch.joint_names == ARM
    ch = robot.chain(TOOL)
    np.testing.assert_allclose(np.rad2deg(ch.lower[1:4]), [-113, -120, -100], atol=1e-9)
    np.testing.assert_allclose(np.rad2deg(ch.upper[1:4]), [111, 95, 123], atol=1e-9)
    np.testing.assert_allclose(ch.velocity, np.pi)
    # the right finger follows the left one: its chain brings in left_finger
    assert robot.chain("px150/right_finger_link").joint_names == (*ARM, "left_finger")


def test_home_and_sleep_closed_form(robot):
    ch = robot.chain(TOOL)
    with jax.enable_x64(True):
        T = np.asarray(ch.fk(np.zeros(5)))
        np.testing.assert_allclose(T[:3, 3], [0.358575, 0.0, 0.25457], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
        # Closed form of the planar arm: shoulder axis at z0, links (0.05, 0.15), 0.15, then the
        # tool 0.065 + 0.043 + 0.023 + 0.027575 along the pitched x axis. Positive joint angles
        # about +y pitch the arm down.
        z0, tool = 0.06566 + 0.03891, 0.065 + 0.043 + 0.023 + 0.027575
        for q in ([0, -1.80, 1.55, 0.8, 0], [0.7, 0.3, -0.4, 0.9, 0.25]):
            w, s, e, wa, wr = q
            r = 0.05 * np.cos(s) + 0.15 * np.sin(s)
            z = z0 - 0.05 * np.sin(s) + 0.15 * np.cos(s)
            r += 0.15 * np.cos(s + e) + tool * np.cos(s + e + wa)
            z += -0.15 * np.sin(s + e) - tool * np.sin(s + e + wa)
            T = np.asarray(ch.fk(np.array(q, dtype=np.float64)))
            np.testing.assert_allclose(T[:3, 3], [r * np.cos(w), r * np.sin(w), z], atol=1e-12)
            p = s + e + wa
            Rz = np.array([[np.cos(w), -np.sin(w), 0], [np.sin(w), np.cos(w), 0], [0, 0, 1]])
            Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
            Rx = np.array([[1, 0, 0], [0, np.cos(wr), -np.sin(wr)], [0, np.sin(wr), np.cos(wr)]])
            np.testing.assert_allclose(T[:3, :3], Rz @ Ry @ Rx, atol=1e-12)
        sleep = np.asarray(ch.fk(np.array([0, -1.80, 1.55, 0.8, 0.0])))
        np.testing.assert_allclose(sleep[:3, 3], [0.1231, 0.0, 0.0734], atol=1e-4)


@pytest.mark.parametrize("tip", [TOOL, "px150/ar_tag_link", "px150/left_finger_link"])
def test_fk_and_jacobian_match_pytorch_kinematics(robot, urdf_bytes, pk64, tip):
    ch = robot.chain(tip)
    pk_chain = pk64(urdf_bytes, tip)
    assert tuple(pk_chain.get_joint_parameter_names()) == ch.joint_names
    lower = np.where(np.isfinite(ch.lower), ch.lower, -np.pi)
    q = _random_q(lower, ch.upper, 1000, seed=1)
    T_ref = pk_chain.forward_kinematics(torch.from_numpy(q)).get_matrix().numpy()
    J_ref = pk_chain.jacobian(torch.from_numpy(q)).numpy()
    with jax.enable_x64(True):
        T = np.asarray(ch.fk(q))
        J = np.asarray(ch.jacobian(q))
    assert T.dtype == np.float64 and T.shape == (1000, 4, 4)
    assert np.max(np.abs(T[:, :3, 3] - T_ref[:, :3, 3])) < 1e-9
    assert np.max(np.abs(T[:, :3, :3] - T_ref[:, :3, :3])) < 1e-9
    assert np.max(np.abs(J - J_ref)) < 1e-9


def test_full_tree_matches_pytorch_kinematics_with_mimic(robot, urdf_bytes, pk64):
    pk_chain = pk64(urdf_bytes)
    names = pk_chain.get_joint_parameter_names()
    q = _random_q(robot.lower, robot.upper, 200, seed=2)
    q_pk = np.zeros((len(q), len(names)))
    for i, n in enumerate(names):  # pytorch-kinematics ignores <mimic>; feed the follower itself
        q_pk[:, i] = -q[:, robot.joint_names.index("left_finger")] if n == "right_finger" \
            else q[:, robot.joint_names.index(n)]
    ref = pk_chain.forward_kinematics(torch.from_numpy(q_pk))
    with jax.enable_x64(True):
        T_all = np.asarray(robot.fk(q))
    assert T_all.shape == (200, len(robot.link_names), 4, 4)
    for k, link in enumerate(robot.link_names):
        err = np.max(np.abs(T_all[:, k] - ref[link].get_matrix().numpy()))
        assert err < 1e-9, link


def test_fk_matches_yourdfpy(robot):
    urdf = yourdfpy.URDF.load(str(paths.PX150_URDF), build_scene_graph=True, load_meshes=False)
    assert tuple(urdf.actuated_joint_names) == robot.joint_names
    q = _random_q(robot.lower, robot.upper, 30, seed=3)
    with jax.enable_x64(True):
        T_all = np.asarray(robot.fk(q))
    for qi, Ti in zip(q, T_all):
        urdf.update_cfg(qi)
        for k, link in enumerate(robot.link_names):
            ref = urdf.get_transform(frame_to=link, frame_from=urdf.base_link)
            assert np.max(np.abs(Ti[k] - ref)) < 1e-9, link


def test_generic_urdf_against_yourdfpy_and_pytorch_kinematics(pk64):
    robot = robot_from_urdf_string(GENERIC_URDF)
    assert robot.joint_names == ("j1", "j2", "j3", "j4")
    urdf = yourdfpy.URDF.load(__import__("io").BytesIO(GENERIC_URDF.encode()),
                              build_scene_graph=True, load_meshes=False)
    q = _random_q(robot.lower, robot.upper, 20, seed=4)
    with jax.enable_x64(True):
        T_all = np.asarray(robot.fk(q))
        ch = robot.chain("tip")
        assert ch.joint_names == ("j1", "j2", "j3")
        J = np.asarray(ch.jacobian(q[:, :3]))
    for qi, Ti in zip(q, T_all):
        urdf.update_cfg(qi)
        for k, link in enumerate(robot.link_names):
            ref = urdf.get_transform(frame_to=link, frame_from=urdf.base_link)
            assert np.max(np.abs(Ti[k] - ref)) < 1e-9, link
    # pytorch-kinematics on the same URDF with the mimic joint fed by hand (its chain: j1 j2 j3 m1)
    pk_chain = pk64(GENERIC_URDF.encode(), "tip")
    assert pk_chain.get_joint_parameter_names() == ["j1", "j2", "j3", "m1"]
    q_pk = np.concatenate([q[:, :3], -0.5 * q[:, 1:2] + 0.2], axis=1)
    T_ref = pk_chain.forward_kinematics(torch.from_numpy(q_pk)).get_matrix().numpy()
    J_ref = pk_chain.jacobian(torch.from_numpy(q_pk)).numpy()
    assert np.max(np.abs(T_all[:, robot.link_names.index("tip")] - T_ref)) < 1e-9
    # chain rule of the mimic: column j2 += -0.5 * column m1
    J_ref_chain = J_ref[:, :, :3].copy()
    J_ref_chain[:, :, 1] += -0.5 * J_ref[:, :, 3]
    assert np.max(np.abs(J - J_ref_chain)) < 1e-9


def _jacobian_by_autodiff(ch, q):
    """Geometric Jacobian from jax.jacfwd of FK: linear = d(p)/dq, angular = vee(dR/dq R^T)."""
    def single(qi):
        dT = jax.jacfwd(ch.fk)(qi)  # (4, 4, n)
        R = ch.fk(qi)[:3, :3]
        lin = dT[:3, 3, :]
        W = jnp.einsum("ijn,kj->nik", dT[:3, :3, :], R)  # skew matrices per joint
        ang = jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=0)
        return jnp.concatenate([lin, ang], axis=0)
    return jax.vmap(single)(q)


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-12), (np.float32, 2e-6)])
def test_jacobian_matches_jacfwd(robot, dtype, tol):
    ch = robot.chain(TOOL)
    q = _random_q(ch.lower, ch.upper, 200, seed=5).astype(dtype)
    with jax.enable_x64(bool(dtype == np.float64)):
        J = ch.jacobian(q)
        J_ad = _jacobian_by_autodiff(ch, jnp.asarray(q))
        assert J.dtype == dtype and J.shape == (200, 6, 5)
        assert float(jnp.max(jnp.abs(J - J_ad))) < tol


def test_reverse_mode_gradient_is_the_jacobian(robot):
    ch = robot.chain(TOOL)
    q = _random_q(ch.lower, ch.upper, 1, seed=8)[0].astype(np.float32)
    g = jax.grad(lambda x: ch.fk(x)[:3, 3].sum())(q)  # d(x + y + z)/dq
    np.testing.assert_allclose(g, np.asarray(ch.jacobian(q))[:3].sum(0), atol=2e-6)


def test_float32_close_to_float64(robot):
    ch = robot.chain(TOOL)
    q = _random_q(ch.lower, ch.upper, 500, seed=6)
    T32 = ch.fk(q.astype(np.float32))
    assert T32.dtype == jnp.float32
    with jax.enable_x64(True):
        T64 = np.asarray(ch.fk(q))
    assert np.max(np.abs(np.asarray(T32) - T64)) < 1e-6


def test_batch_shapes_vmap_and_link_pose(robot):
    ch = robot.chain(TOOL)
    q = _random_q(ch.lower, ch.upper, 24, seed=7).reshape(2, 3, 4, 5).astype(np.float32)
    T = ch.fk(q)
    assert T.shape == (2, 3, 4, 4, 4)
    np.testing.assert_allclose(jax.vmap(ch.fk)(q.reshape(24, 5)), T.reshape(24, 4, 4), atol=1e-6)
    full = np.zeros((24, robot.n_q), np.float32)
    full[:, :5] = q.reshape(24, 5)
    np.testing.assert_allclose(robot.link_pose(full, TOOL), T.reshape(24, 4, 4), atol=1e-6)
    k = robot.link_names.index(TOOL)
    np.testing.assert_allclose(robot.fk(full)[:, k], T.reshape(24, 4, 4), atol=1e-6)
    Jfull = robot.link_jacobian(full, TOOL)
    assert Jfull.shape == (24, 6, robot.n_q)
    np.testing.assert_allclose(Jfull[..., :5], ch.jacobian(q.reshape(24, 5)), atol=1e-6)
    assert float(jnp.max(jnp.abs(Jfull[..., 5:]))) == 0.0
