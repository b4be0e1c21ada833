"""The five stages' joint targets have one home, ``control.planner.stage_targets``: the Planner
and ``physics.targets.grasp_targets`` (a grasp given in the base frame) both use it, with its
checks (finite positions, finite joints, the IK tolerances)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vinejax.control import planner as planner_mod
from vinejax.control.planner import STAGES, MotionParams, stage_targets
from vinejax.drivers.safety import TOOL_LINK
from vinejax.errors import InputError
from vinejax.kinematics import IKResult, load_robot
from vinejax.physics.targets import grasp_targets

CHAIN = load_robot().chain(TOOL_LINK)
GRASP = np.array([0.22, 0.05, 0.04])


def _positions(p):
    motion = MotionParams()
    up = np.array([0.0, 0.0, motion.approach_m])
    place = np.asarray(motion.place_m, float)
    return np.stack([p + up, p, p + up, place, place + np.array([0.0, 0.0, motion.retreat_m])])


def test_grasp_targets_are_the_stage_targets_and_reach_their_points():
    q = grasp_targets(GRASP, 0.3)
    sol = stage_targets(CHAIN, _positions(GRASP), 0.3, MotionParams())
    assert sol.ok.all() and list(q) == list(STAGES)
    for i, s in enumerate(STAGES):
        np.testing.assert_array_equal(q[s], sol.q[i])
        tip = np.asarray(CHAIN.fk(q[s][None], devices=1))[0]
        np.testing.assert_allclose(tip[:3, 3], _positions(GRASP)[i], atol=MotionParams().ik_pos_tol_m)
        assert tip[2, 0] < -0.999                      # the tool (its x axis) points down


def test_a_non_finite_grasp_is_an_input_error():
    with pytest.raises(InputError, match="non-finite"):
        grasp_targets([0.2, math.nan, 0.05], 0.0)
    with pytest.raises(InputError, match="non-finite"):
        stage_targets(CHAIN, _positions(np.array([math.inf, 0.0, 0.05])), 0.0, MotionParams())


def test_an_unreachable_grasp_names_its_stages():
    sol = stage_targets(CHAIN, _positions(np.array([0.9, 0.0, 0.05])), 0.0, MotionParams())
    assert not sol.ok[:3].any() and sol.ok[3:].all()
    with pytest.raises(InputError, match="unreachable: no IK solution for pre_grasp, grasp, lift"):
        grasp_targets([0.9, 0.0, 0.05], 0.0)


def test_non_finite_joints_are_not_a_solution(monkeypatch):
    """An IK that returned NaN joints with zero errors (the check grasp_targets once lacked)."""
    def nan_ik(chain, p, pitch, roll, **kw):
        n = len(p)
        q = np.zeros((n, chain.n))
        q[1] = np.nan
        return IKResult(q, np.ones(n, bool), np.zeros(n), np.zeros(n), chain.joint_names)

    monkeypatch.setattr(planner_mod, "solve_ik", nan_ik)
    sol = stage_targets(CHAIN, _positions(GRASP), 0.0, MotionParams())
    assert sol.ok.tolist() == [True, False, True, True, True]
    with pytest.raises(InputError, match="no IK solution for grasp "):
        grasp_targets(GRASP, 0.0)
