"""The Planner's fruit check in 3D against an independent reference and against MuJoCo physics.

``fruit_penetration_3d`` is compared with a brute-force distance from each ball to points filling
the fingers' swept box. Then two trusses built by the simulation's own generator go through the
whole Planner (features and the cell's ray-cast depth) and the physics: one with room around the
stem (the grasp the Planner calls clear of fruit must meet no fruit and lift the truss), and one
whose stem runs low between two large tomatoes that rise above it (the grasp core's 2D test calls
the centre grasp clear and physics shows the fingers meet fruit there; the fruit check flags it).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from test_physics_model import X0, project, two_tomato_features  # noqa: E402

from vinejax.camera_model import CameraSetup  # noqa: E402
from vinejax.control.pick_place import grasp_finger_m  # noqa: E402
from vinejax.control.planner import MotionParams, Planner  # noqa: E402
from vinejax.features import TrussFeatures  # noqa: E402
from vinejax.geometry import GripperParams  # noqa: E402
from vinejax.geometry.gripper import fruit_penetration_3d  # noqa: E402
from vinejax.physics.cell import Cell  # noqa: E402
from vinejax.physics.pick import Timing, execute  # noqa: E402
from vinejax.physics.truss import truss_body  # noqa: E402


def test_fruit_penetration_matches_brute_force_distance():
    g = GripperParams.default()
    rng = np.random.default_rng(7)
    tool = np.array([0.17, 0.02, 0.06])
    tip = 0.0124
    for _ in range(6):
        angle = rng.uniform(-np.pi / 2, np.pi / 2)
        opening = rng.uniform(16.0, 35.0)
        centers = tool + rng.uniform([-0.05, -0.05, -0.06], [0.05, 0.05, 0.0], (40, 3))
        radii = rng.uniform(0.015, 0.033, 40)
        got = fruit_penetration_3d(tool, angle, opening, centers, radii, g, tip)
        # the box sampled densely in its own frame, then rotated into the base frame
        hu, hv = g.finger_width_mm / 2000, (opening / 2 + g.finger_thickness_mm) / 1000
        u, v, z = np.meshgrid(np.linspace(-hu, hu, 9), np.linspace(-hv, hv, 61),
                              np.linspace(0.0, 0.12, 121), indexing="ij")
        across = np.array([np.cos(angle), np.sin(angle)])
        along = np.array([-across[1], across[0]])
        pts = np.stack([tool[0] + u * along[0] + v * across[0], tool[1] + u * along[1] + v * across[1],
                        tool[2] - tip + z], -1).reshape(-1, 3)
        dist = np.min(np.linalg.norm(pts[None] - centers[:, None], axis=-1), axis=1)
        ref = radii - dist
        outside = got < 0     # inside the box the brute-force distance is 0, not the depth: compare signs
        assert np.all((ref > 0.0015) <= (got > 0)) and np.all((ref < -0.0015) <= outside)
        far = outside & (ref < 0)
        assert np.allclose(got[far], ref[far], atol=1.5e-3)   # grid spacing 1 mm


def stem_between_fruit(setup: CameraSetup, ppm: float = 1.7) -> TrussFeatures:
    """The two-tomato truss plus two 30 mm tomatoes beside the stem's middle, one each side, their
    centres 31 mm from it: their tops (60 mm) rise above the stem (about 50 mm) it passes between."""
    f = two_tomato_features(setup, ppm)
    side = np.array([[X0 + 0.031, 0.0, 0.03], [X0 - 0.031, 0.0, 0.03]])
    return TrussFeatures(px_per_mm=ppm, centers=np.concatenate([f.centers, project(setup, side)]),
                         radii=np.concatenate([f.radii, np.array([30.0, 30.0]) * ppm]),
                         peduncle=f.peduncle, junctions=f.junctions, ends=f.ends, branches=f.branches,
                         status="ok")


@pytest.fixture(scope="module")
def planners():
    setup = CameraSetup.load()
    seen = MotionParams(stem_depth_is_top=True)            # the cell's depth shows the stem's top
    return (setup, Planner(setup=setup, motion=seen),
            Planner(setup=setup, motion=MotionParams(stem_depth_is_top=True, fruit_check_tries=0)))


def plan_and_run(setup, planner, features):
    body = truss_body(features, setup)
    cell = Cell(body, setup)
    cell.reset()
    depth = cell.depth_image()
    plan = planner.plan_features(features, depth)
    assert plan.ok, plan.reason
    cell.reset()
    res = execute(cell, plan.targets, grasp_finger_m(plan.grasp), Timing(stop_when_decided=True))
    return plan, res


def test_a_grasp_called_clear_of_fruit_meets_no_fruit_and_lifts(planners):
    setup, planner, _ = planners
    plan, res = plan_and_run(setup, planner, two_tomato_features(setup))
    assert plan.grasp.extra["fruit_clear"] and plan.grasp.extra["clear"]
    assert res.outcome == "success", res.reason
    # no finger meets fruit on the way down or while closing (hanging fruit may touch the
    # fingers once the truss is carried)
    assert not any("finger-tomato" in res.contacts.get(s, {}) for s in ("pre_grasp", "open", "grasp", "close"))


def test_a_stem_between_higher_fruit_is_not_called_clear(planners):
    setup, planner, core_only = planners
    features = stem_between_fruit(setup)
    # the 2D test alone calls the grasp between the side tomatoes clear; physics shows fruit contact
    plan2d, res2d = plan_and_run(setup, core_only, features)
    assert plan2d.grasp.extra["clear"]
    assert abs(plan2d.pose.position[1]) < 0.02                     # between the side tomatoes
    assert res2d.outcome == "fruit_contact", res2d.reason
    # between the junctions (y = -/+30 mm) no grasp keeps the fingers 5 mm off the side tomatoes:
    # the fruit check flags the grasp it returns, and physics agrees that it meets fruit
    plan, res = plan_and_run(setup, planner, features)
    assert not plan.grasp.extra["clear"] and not plan.grasp.extra["fruit_clear"]
    assert plan.grasp.extra["fruit_penetration_mm"] > 0
    assert res.outcome == "fruit_contact", res.reason
