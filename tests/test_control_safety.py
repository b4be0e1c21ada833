"""What the pick-and-place routine refuses and how it stops: the set-up's table plane in the sim,
3D judgement of executed motions, SIGTERM like Ctrl-C, deferred signals, fault classification."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from vinejax.camera_model import CameraSetup
from vinejax.cli import main
from vinejax.control.log import attempts, read_log
from vinejax.control.pick_place import (
    ActParams,
    PickPlace,
    Terminated,
    _no_sigint,
    is_hardware_fault,
)
from vinejax.drivers.servos import ServoTable
from vinejax.errors import ServoFault
from vinejax.evaluate.truth import check_grasp_on_truth
from vinejax.kinematics import load_robot
from vinejax.sim.arm import start_sim_arm
from vinejax.sim.camera import SimTrussCamera
from vinejax.sim.run import Judge3D
from vinejax.sim.scenes import truss_in_reach

TABLE = ServoTable.load()
SLEEP = np.array(TABLE.poses["sleep"])
#: Fingertips at z = 0.045 m (tool pointing down-ish), clear of a table at z = 0.
LOW_Q = np.array([0.0, 0.0, 0.3, 1.0, 0.0])
#: The seed of a sim truss the default set-up plans correctly (checked below).
GOOD_SEED = 0


def _fingertip_z(q):
    """Independent: tool point from the kinematics FK plus the finger reach past it."""
    chain = load_robot().chain("px150/ee_gripper_link")
    T = np.asarray(chain.fk(np.asarray(q, np.float32)[None]), float)[0]
    return T[2, 3] + (0.040 - 0.027575) * T[2, 0]


def test_a_high_table_reaches_the_sim_guard(tmp_path):
    """``vinejax pick --sim --trials 2 --setup high_table.json`` with the table at z = 0.10 m:
    no goal the emulator receives in the whole run puts any part of the arm below it, and no
    attempt is a success with fingertips under it (grasps up there are out of top-down reach:
    honest planning failures)."""
    d = json.loads(open("calib/default.json").read())
    d["table_height_m"] = 0.10
    setup_path = tmp_path / "high_table.json"
    setup_path.write_text(json.dumps(d))
    log = tmp_path / "high.jsonl"
    assert main(["pick", "--sim", "--trials", "2", "--setup", str(setup_path), "--log", str(log), "--quiet"]) == 0
    recs = read_log(log)
    audit = next(r for r in recs if r.get("event") == "sim_audit")
    assert audit["table_z_m"] == 0.10 and audit["goals"] >= 1
    assert audit["lowest_z_m"] >= 0.10
    for a in attempts(recs):
        assert "table contact" not in a["reason"]
        for m in a["motions"]:
            if "target" in m:
                assert _fingertip_z(m["target"]) >= 0.10


def test_judge3d_flags_table_contact_and_shallow_fingertips():
    """A goal under the set-up's table (the arm's guard set for z = 0 here) is a 3D failure; the
    fingertips at the grasp must reach under the stem."""
    tip = _fingertip_z(LOW_Q)
    assert 0.03 < tip < 0.06
    intr_setup = CameraSetup.load()
    high = CameraSetup(intr_setup.intrinsics, intr_setup.T_base_cam, table_height_m=0.10)
    with start_sim_arm(pose="home", time_scale=5.0) as (arm, emu):
        judge = Judge3D(emu, high, TABLE, stem_width_mm=4.0, mount_radius_m=0.08)
        judge.mark()
        assert arm.move(LOW_Q, duration_s=0.5)
        ok, reason, figures = judge({"motions": []})
        assert not ok and reason.startswith("table contact") and figures["lowest_z_m"] < 0.10
        flat = Judge3D(emu, intr_setup, TABLE, stem_width_mm=4.0, mount_radius_m=0.08)
        flat.mark()
        ok, reason, figures = flat({"motions": [{"step": "grasp", "target": LOW_Q.tolist()}]})
        # peduncle plane 0.035, underside 0.033: fingertips at 0.045 do not reach under the stem
        assert not ok and "do not reach under the stem" in reason
        assert figures["fingertip_z_m"] == pytest.approx(tip, abs=2e-4)


@pytest.fixture(scope="module")
def good_truss(planner, setup):
    truss = truss_in_reach(GOOD_SEED, setup)
    frame = SimTrussCamera(setup, source=lambda k: truss).get_frame()
    res = planner.plan(frame.rgb, frame.depth_m)
    assert res.ok and check_grasp_on_truth(res.grasp, truss.truth).ok, res.reason
    return truss


def _routine(arm, planner, setup, truss, **kw):
    cam = SimTrussCamera(setup, source=lambda k: truss)
    return PickPlace(arm, cam, planner, act=ActParams(move_s=1.0), **kw)


def test_a_failed_motion_judgement_is_a_control_failure(planner, setup, good_truss):
    with start_sim_arm(time_scale=5.0) as (arm, emu):
        routine = _routine(arm, planner, setup, good_truss,
                           judge_motion=lambda rec: (False, "table contact: px150/wrist_link at z=-0.01 m"))
        routine.prepare()
        rec = routine.attempt(0)
        assert rec["outcome"] == "control" and rec["reason"].startswith("table contact")
        assert rec["recovery"]["ok"]


class _SignalAfter:
    """The arm, sending ``signum`` to this process after its first call of ``method``."""

    def __init__(self, arm, method, signum):
        self._arm, self._method, self._signum, self._sent = arm, method, signum, False

    def __getattr__(self, name):
        attr = getattr(self._arm, name)
        if name != self._method:
            return attr

        def wrapped(*a, **kw):
            out = attr(*a, **kw)
            if not self._sent:
                self._sent = True
                os.kill(os.getpid(), self._signum)
            return out

        return wrapped


def test_sigterm_during_a_run_is_handled_like_ctrl_c(planner, setup, good_truss):
    with start_sim_arm(time_scale=5.0) as (arm, emu):
        routine = _routine(_SignalAfter(arm, "move", signal.SIGTERM), planner, setup, good_truss)
        before = signal.getsignal(signal.SIGTERM)
        with pytest.raises(Terminated):
            routine.run(2)
        assert signal.getsignal(signal.SIGTERM) is before       # handler restored
        event = routine.log.records[-1]
        assert event["event"] == "interrupted" and event["signal"] == "SIGTERM"
        assert event["arm"] == "sleep"
        angles = np.array([emu.joint_angle(j) for j in TABLE.arm_joints])
        np.testing.assert_allclose(angles, SLEEP, atol=0.03)
        assert [emu.register(s.id, "torque_enable") for s in TABLE.arm_servos] == [1] * 5


def test_no_sigint_defers_and_then_re_raises():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with _no_sigint():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("finished")          # the block is not cut short
    assert done == ["finished"]
    with pytest.raises(Terminated):
        with _no_sigint():
            os.kill(os.getpid(), signal.SIGTERM)
    with _no_sigint():                        # nothing pending: nothing raised
        pass


def test_hardware_fault_is_the_error_status_not_the_words():
    assert is_hardware_fault(ServoFault(4, "elbow", "no status packet", hardware_bits=0x20))
    assert not is_hardware_fault(ServoFault(4, "elbow", "overload of words in a message, alert"))
