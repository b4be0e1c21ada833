"""The pick sequence in MuJoCo classifies hand-placed grasps on one test truss by what happens.

The truss (``two_tomato_features``: a straight peduncle over two 25 mm tomatoes) is built by the
same generator as the simulation's trusses; every grasp is a tool point and closing direction in
the base frame turned into joint targets by the IK, with the real routine's timing.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from test_physics_model import X0, two_tomato_features  # noqa: E402

from vinejax.camera_model import CameraSetup  # noqa: E402
from vinejax.drivers.safety import fingertip_beyond_tool_m  # noqa: E402
from vinejax.physics.cell import Cell  # noqa: E402
from vinejax.physics.pick import execute  # noqa: E402
from vinejax.physics.targets import grasp_targets  # noqa: E402
from vinejax.physics.truss import truss_body  # noqa: E402

#: Tool point above the stem's centre line so that the fingertips end 3 mm below its underside.
UP = fingertip_beyond_tool_m() - 0.002 - 0.003


@pytest.fixture(scope="module")
def scene():
    setup = CameraSetup.load()
    body = truss_body(two_tomato_features(setup), setup)
    return setup, body


def run(scene, xyz, closing_angle=0.0, finger_m=0.037):
    setup, body = scene
    cell = Cell(body, setup)
    return execute(cell, grasp_targets(xyz, closing_angle), finger_m)


def stem_z(body, y: float) -> float:
    return float(np.interp(y, body.peduncle[:, 1], body.peduncle[:, 2]))


def test_grasp_on_the_stem_between_the_junctions_lifts_the_truss(scene):
    _, body = scene
    r = run(scene, [X0, 0.0, stem_z(body, 0.0) + UP])        # closing along x: across the stem
    assert r.outcome == "success", r.reason
    assert r.lift_m >= 0.05
    lift = next(s for s in r.steps if s["step"] == "lift")
    assert lift["holds_stem"] and lift["grip_stem_n"] > 5.0
    assert max(r.trace["truss_com_z"]) > r.trace["truss_com_z"][0] + 0.02   # the fruit came up too
    assert "finger-tomato" not in r.contacts.get("grasp", {})


def test_grasp_on_a_tomato_is_fruit_contact(scene):
    _, body = scene
    c = body.centers[0]
    r = run(scene, [c[0], c[1], stem_z(body, c[1]) + UP])
    assert r.outcome == "fruit_contact", r.reason
    hit = r.contacts["grasp"]["finger-tomato"]
    assert hit["max_n"] > 0.2 and any("truss/tomato0" in g for g in hit["geoms"])


def test_grasp_off_the_stem_holds_nothing(scene):
    _, body = scene
    # 40 mm beyond the peduncle's free end, at its height: the fingers close on air
    y = float(body.peduncle[0, 1]) - 0.04
    r = run(scene, [X0, y, stem_z(body, body.peduncle[0, 1]) + UP])
    assert r.outcome in ("no_grasp", "slip"), r.reason
    assert r.outcome == "no_grasp"
    assert not np.isfinite(r.lift_m) or r.lift_m < 0.01


def test_grasp_below_the_table_is_a_collision(scene):
    setup, body = scene
    table = setup.table_height_m
    r = run(scene, [X0 + 0.06, 0.08, table - 0.01 + UP])
    assert r.outcome == "collision", r.reason
    assert "finger-table" in r.contacts["grasp"] or "arm-table" in r.contacts["grasp"]
