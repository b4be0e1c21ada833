"""The MuJoCo cell against independent references: URDF forward kinematics, closed-form masses,
the camera's table plane, and the one-line error without mujoco."""

from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from vinejax.camera_model import CameraSetup  # noqa: E402
from vinejax.features import TrussFeatures  # noqa: E402
from vinejax.physics.arm import ArmDynamics  # noqa: E402
from vinejax.physics.cell import Cell  # noqa: E402
from vinejax.physics.truss import truss_body  # noqa: E402


def project(setup: CameraSetup, p: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) of base-frame points (M, 3)."""
    T = np.linalg.inv(np.asarray(setup.T_base_cam, float))
    pc = np.asarray(p, float) @ T[:3, :3].T + T[:3, 3]
    i = setup.intrinsics
    return np.stack([i.fx * pc[:, 0] / pc[:, 2] + i.cx, i.fy * pc[:, 1] / pc[:, 2] + i.cy], 1)


X0 = 0.17  # the test truss's peduncle runs along base y at this x


def two_tomato_features(setup: CameraSetup, ppm: float = 1.7) -> TrussFeatures:
    """A straight peduncle along base y at x = X0 lying over two 25 mm tomatoes (centres 10 mm to
    either side of it at y = -/+45 mm), each hanging on a pedicel from a junction at y = -/+30 mm."""
    ys = np.linspace(-0.075, 0.075, 11)                       # 15 mm apart: junctions at index 3, 7
    ped = project(setup, np.stack([np.full(11, X0), ys, np.full(11, 0.05)], 1))
    cen = np.array([[X0 + 0.01, -0.045, 0.025], [X0 - 0.01, 0.045, 0.025]])
    cal = project(setup, cen + [0, 0, 0.025])
    return TrussFeatures(px_per_mm=ppm, centers=project(setup, cen), radii=np.array([25.0, 25.0]) * ppm,
                         peduncle=ped, junctions=ped[[3, 7]], ends=ped[[0, -1]],
                         branches=[np.stack([ped[3], cal[0]]), np.stack([ped[7], cal[1]])], status="ok")


@pytest.fixture(scope="module")
def setup() -> CameraSetup:
    return CameraSetup.load()


def test_tool_point_matches_the_urdf_kinematics(setup):
    from vinejax.control.planner import TOOL_LINK
    from vinejax.kinematics import load_robot

    chain = load_robot().chain(TOOL_LINK)
    cell = Cell(None, setup)
    rng = np.random.default_rng(4)
    for q in [np.zeros(5), np.array([0.0, -1.80, 1.55, 0.8, 0.0]), *rng.uniform(-1.0, 1.0, (3, 5))]:
        cell.reset(q)
        expect = np.asarray(chain.fk(np.asarray(q, np.float64)))[:3, 3]
        assert np.allclose(cell.tool_position(), expect, atol=1e-6)
    cell.reset()
    assert np.allclose(cell.tool_position(), [0.358575, 0.0, 0.25457], atol=1e-6)  # home, from the URDF


def test_servo_model_constants_follow_the_xl430():
    d = ArmDynamics()
    # 1 tick of error -> Kp = 640/128 PWM of 885: stall * 5/885 per tick, 4096/(2 pi) ticks per rad
    assert d.kp_per_servo == pytest.approx(1.5 * 5 / 885 * 4096 / (2 * math.pi))
    assert d.back_emf_nms == pytest.approx(1.5 / (61 * 2 * math.pi / 60))
    assert d.gripper_force_n == pytest.approx(250 / 885 * 1.5 / 0.014)


def test_truss_masses_and_rest_geometry(setup):
    f = two_tomato_features(setup)
    body = truss_body(f, setup)
    assert np.allclose(body.radii, 0.025, atol=1e-9)
    assert np.allclose(body.centers[:, 2], 0.025, atol=1e-9)                        # resting on the table
    assert np.allclose(body.centers[:, :2], [[X0 + 0.01, -0.045], [X0 - 0.01, 0.045]], atol=1e-3)
    # the peduncle rests on the tomatoes it crosses (surface + stem radius) and bridges between them
    over = np.argmin(np.abs(body.peduncle[:, 1] + 0.045))
    top = 0.025 + math.sqrt(0.025 ** 2 - 0.01 ** 2)
    assert body.peduncle[over, 2] == pytest.approx(top + 0.002 + 5e-4, abs=1.5e-3)
    mid = np.argmin(np.abs(body.peduncle[:, 1]))
    assert body.peduncle[mid, 2] == pytest.approx(top + 0.0025, abs=2.5e-3)
    cell = Cell(body, setup)
    m = cell.model
    sphere = 4 / 3 * math.pi * 0.025 ** 3 * 1000.0
    for name in body.tomato_geoms:
        g = m.geom(name).id
        assert m.geom_size[g][0] == pytest.approx(0.025)
    stem_mass = sum(float(m.body_mass[b]) for b in range(m.nbody)
                    if m.body(b).name.startswith("truss/")) - 2 * sphere
    assert 0 < stem_mass < 0.01                                                        # grams of stem
    # every pedicel ends on the top of its tomato
    for p, t in zip(body.pedicels, body.pedicel_tomato):
        assert np.linalg.norm(p[-1] - body.centers[t]) == pytest.approx(0.025 + 0.0015, abs=1e-3)
    assert sorted(body.pedicel_tomato) == [0, 1] and not body.loose


def test_the_truss_rests_still_and_the_camera_sees_the_table(setup):
    body = truss_body(two_tomato_features(setup), setup)
    cell = Cell(body, setup)
    c0 = cell.truss_com()
    cell.step(500)                                                                     # 1 s
    assert np.linalg.norm(cell.truss_com() - c0) < 3e-3
    depth = cell.depth_image()
    intr = setup.intrinsics
    assert depth[0, 0] == pytest.approx(0.57, abs=1e-4)                                # the table plane
    # a point of tomato 0's surface 12 mm from its top, on the side away from the stem
    h = 0.025 + math.sqrt(0.025 ** 2 - 0.012 ** 2)
    px = project(setup, body.centers[:1] + [0.012, 0, h - 0.025])[0]
    assert depth[int(round(px[1])), int(round(px[0]))] == pytest.approx(0.57 - h, abs=1.5e-3)
    assert depth.shape == (intr.height, intr.width)


def test_pick_physics_without_mujoco_says_how_to_install(monkeypatch, capsys):
    import builtins

    from vinejax.cli import main

    real = builtins.__import__

    def no_mujoco(name, *a, **k):
        if name == "mujoco" or name.startswith("mujoco."):
            raise ImportError("no mujoco")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    rc = main(["pick", "--physics", "--trials", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1
    assert err[0].startswith("vinejax: error:") and "pip install" in err[0] and "physics" in err[0]


def test_trial_trusses_lie_in_reach_and_clear_of_the_base(setup):
    from vinejax.physics.run import Placement, truss_for_trial

    place = Placement()
    for seed in (0, 1, 2):
        truss = truss_for_trial(seed, setup, place)
        body = truss_body(truss.truth, setup)
        w = body.radii ** 3
        com = (body.centers * w[:, None]).sum(0) / w.sum()
        assert place.com_radius_m[0] - 0.01 <= np.hypot(com[0], com[1]) <= place.com_radius_m[1] + 0.01
        bx, by = place.base_clear_m
        near = (np.abs(body.centers[:, 0]) < bx + body.radii) & (np.abs(body.centers[:, 1]) < by + body.radii)
        assert not near.any()
        assert truss_for_trial(seed, setup, place).truth.extra["shift_px"] == truss.truth.extra["shift_px"]


def test_the_paper_rule_is_stem_aligned_fully_open_and_clearance_blind():
    from vinejax.geometry import GripperParams
    from vinejax.physics.run import paper_gripper

    g = paper_gripper()
    assert g.angle_step_deg == 0 and g.min_opening_mm == g.opening_mm == GripperParams.default().opening_mm
    assert g.finger_depth_mm < 0.01          # a tomato disc of radius sqrt(D (2R - D)) < 0.4 mm
    assert g.max_penetration_mm >= 1000
