"""Lifting image grasps to the base frame: round trips through a pinhole projection, depth and
plane modes, distortion, the roll that realises a closing angle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vinejax.camera_model import CameraSetup, Intrinsics
from vinejax.errors import InputError
from vinejax.features import Grasp2D
from vinejax.geometry.lift import lift_grasp, roll_for_closing_angle


def _rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _setup(tilt=0.25, dist=(0.0, 0.0, 0.0, 0.0, 0.0)):
    """A camera 0.6 m up, looking down and tilted, at an arbitrary yaw."""
    R = _rot("z", 0.4) @ _rot("x", math.pi + tilt)          # optical z points (mostly) down
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.25, -0.05, 0.6]
    intr = Intrinsics(910.0, 905.0, 641.0, 358.0, 1280, 720, dist)
    return CameraSetup(intr, T, {"peduncle_height_m": 0.035, "table_height_m": 0.01})


def _project(setup, p_base):
    T = setup.T_base_cam
    pc = T[:3, :3].T @ (p_base - T[:3, 3])
    i = setup.intrinsics
    return np.array([i.fx * pc[0] / pc[2] + i.cx, i.fy * pc[1] / pc[2] + i.cy]), pc[2]


@pytest.mark.parametrize("closing", [0.0, 0.7, -1.2, math.pi / 2])
def test_plane_lift_inverts_the_projection(closing):
    setup = _setup()
    p = np.array([0.22, 0.03, 0.045])                        # on the plane 0.01 + 0.035
    d = np.array([math.cos(closing), math.sin(closing), 0.0])
    px, _ = _project(setup, p)
    px2, _ = _project(setup, p + 0.01 * d)
    img_angle = math.atan2(px2[1] - px[1], px2[0] - px[0])
    pose = lift_grasp(Grasp2D(True, px, img_angle), setup, approach_m=0.05)
    np.testing.assert_allclose(pose.position, p, atol=1e-9)
    diff = (pose.closing_angle - closing + math.pi / 2) % math.pi - math.pi / 2
    assert abs(diff) < 1e-6 and -math.pi / 2 < pose.closing_angle <= math.pi / 2
    np.testing.assert_allclose(pose.pre_grasp, p + [0, 0, 0.05], atol=1e-9)
    np.testing.assert_allclose(pose.lift, p + [0, 0, 0.05], atol=1e-9)


def test_depth_lift_and_explicit_height():
    setup = _setup()
    p = np.array([0.18, -0.04, 0.07])
    px, depth = _project(setup, p)
    pose = lift_grasp(Grasp2D(True, px, 0.3), setup, depth_m=depth)
    np.testing.assert_allclose(pose.position, p, atol=1e-9)
    pose = lift_grasp(Grasp2D(True, px, 0.3), setup, grasp_height_m=0.07)
    np.testing.assert_allclose(pose.position, p, atol=1e-9)


def test_distortion_is_undone():
    import cv2
    setup = _setup(dist=(0.12, -0.25, 0.001, -0.0005, 0.05))
    p = np.array([0.3, 0.1, 0.045])
    T = setup.T_base_cam
    pc = T[:3, :3].T @ (p - T[:3, 3])
    px, _ = cv2.projectPoints(pc.reshape(1, 1, 3), np.zeros(3), np.zeros(3), setup.intrinsics.K,
                              np.asarray(setup.intrinsics.dist))
    pose = lift_grasp(Grasp2D(True, px.reshape(2), 0.0), setup)
    np.testing.assert_allclose(pose.position, p, atol=2e-5)


def test_default_setup_axes():
    """calib/default.json: image right = base -y, image down = base -x."""
    setup = CameraSetup.load()
    c = setup.intrinsics
    pose = lift_grasp(Grasp2D(True, np.array([c.cx, c.cy]), 0.0), setup)
    np.testing.assert_allclose(pose.position[2], setup.table_height_m + setup.peduncle_height_m, atol=1e-12)
    assert abs(abs(pose.closing_angle) - math.pi / 2) < 1e-9   # image x -> base y axis


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.3, 2.8])
@pytest.mark.parametrize("closing", [0.0, 1.0, -0.6, math.pi / 2])
def test_roll_realises_the_closing_angle(yaw, closing):
    roll = roll_for_closing_angle(closing, yaw)
    assert -math.pi / 2 < roll <= math.pi / 2
    R = _rot("z", yaw) @ _rot("y", math.pi / 2) @ _rot("x", roll)
    y_tool = R[:, 1]
    assert abs(y_tool[2]) < 1e-12                            # fingers close horizontally
    got = math.atan2(y_tool[1], y_tool[0])
    diff = (got - closing + math.pi / 2) % math.pi - math.pi / 2
    assert abs(diff) < 1e-9
    np.testing.assert_allclose(R[:, 0], [0, 0, -1], atol=1e-12)   # approach straight down


def test_lift_refuses_bad_input():
    setup = _setup()
    with pytest.raises(InputError, match="not found"):
        lift_grasp(Grasp2D(False, reason="no_space"), setup)
    with pytest.raises(InputError, match="finite"):
        lift_grasp(Grasp2D(True, np.array([np.nan, 1.0]), 0.0), setup)
    with pytest.raises(InputError, match="depth"):
        lift_grasp(Grasp2D(True, np.array([600.0, 300.0]), 0.0), setup, depth_m=-0.2)
    with pytest.raises(InputError, match="in front"):
        lift_grasp(Grasp2D(True, np.array([600.0, 300.0]), 0.0), setup, grasp_height_m=2.0)
    with pytest.raises(InputError, match="peduncle_height_m"):
        CameraSetup(setup.intrinsics, setup.T_base_cam, {"peduncle_height_m": "high"})


def test_heights_have_one_meaning(tmp_path):
    """The peduncle plane is ``table_height_m + peduncle_height_m`` (height ABOVE the table) for
    the lift, the nominal scale and the file round trip; the keys load from the file's top level
    and from an ``extra`` object of older files."""
    setup = _setup()
    assert setup.table_height_m == 0.01 and setup.peduncle_height_m == 0.035
    assert "peduncle_height_m" not in setup.extra
    xy = np.array([600.0, 300.0])
    pose = lift_grasp(Grasp2D(True, xy, 0.0), setup)
    assert pose.position[2] == pytest.approx(0.045, abs=1e-12)
    px, depth = setup.project(pose.position)
    np.testing.assert_allclose(px, xy, atol=1e-6)
    i = setup.intrinsics
    _, d0 = setup.pixel_to_plane_depth(np.array([i.cx, i.cy]), 0.045)
    assert setup.px_per_mm() == pytest.approx(0.5 * (i.fx + i.fy) / (d0 * 1000.0))
    import json

    d = setup.to_json()
    d["T_base_cam"] = np.asarray(d["T_base_cam"]).tolist()
    top = tmp_path / "top.json"
    top.write_text(json.dumps(d))
    old = {k: v for k, v in d.items() if k not in ("table_height_m", "peduncle_height_m")}
    old["extra"] = {"table_height_m": 0.01, "peduncle_height_m": 0.035}
    nested = tmp_path / "nested.json"
    nested.write_text(json.dumps(old))
    for f in (top, nested):
        back = CameraSetup.load(f)
        assert (back.table_height_m, back.peduncle_height_m) == (0.01, 0.035)


def test_pixel_to_plane_undistorts():
    """With lens distortion the ray of a distorted pixel meets the plane where the point projects
    from (cv2.projectPoints as the independent forward model)."""
    import cv2

    setup = _setup(dist=(-0.12, 0.05, 0.001, -0.0008, 0.0))
    rng = np.random.default_rng(4)
    p = np.column_stack([rng.uniform(0.1, 0.35, 20), rng.uniform(-0.15, 0.1, 20), np.full(20, 0.045)])
    T = setup.T_base_cam
    pc = (p - T[:3, 3]) @ T[:3, :3]
    i = setup.intrinsics
    px, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), i.K, np.asarray(i.dist))
    back = setup.pixel_to_plane(px.reshape(-1, 2), 0.045)
    np.testing.assert_allclose(back, p, atol=2e-5)
    pinhole = CameraSetup(Intrinsics(i.fx, i.fy, i.cx, i.cy, i.width, i.height), T)
    naive = pinhole.pixel_to_plane(px.reshape(-1, 2), 0.045)
    assert np.max(np.linalg.norm(naive - p, axis=1)) > 1e-3   # ignoring the distortion is wrong
