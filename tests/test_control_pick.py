"""The pick-and-place routine end to end on the emulated PincherX 150 (real dynamixel-sdk driver
against the protocol-level servo emulator) with synthetic trusses: outcomes, recovery, safety on
a lost camera and on Ctrl-C, the log and its replay, and the ``vinejax pick`` command.

References: the emulator's own state (true joint angles, torque and hardware-error registers,
the log of goals that reached the bus) and the synthetic truth.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from vinejax.cli import main
from vinejax.control.log import OUTCOMES, PickLog, attempts, read_log, replay
from vinejax.control.pick_place import SEQUENCE, ActParams, PickPlace, RunAborted
from vinejax.control.planner import Planner
from vinejax.evaluate.truth import check_grasp_on_truth
from vinejax.sim.arm import start_sim_arm
from vinejax.sim.camera import SimTrussCamera
from vinejax.sim.run import run_sim
from vinejax.sim.scenes import truss_in_reach

ARM_IDS = (1, 2, 4, 6, 7)
ARM_JOINTS = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
SLEEP = np.array([0.0, -1.80, 1.55, 0.8, 0.0])
ACT = ActParams(move_s=1.0)


#: A sim truss seed the default set-up plans correctly (asserted by the fixture).
GOOD_SEED = 0


@pytest.fixture(scope="module")
def good_truss(planner, setup):
    """Sim truss 0: the pipeline plans it and the grasp passes the truth check (both asserted)."""
    truss = truss_in_reach(GOOD_SEED, setup)
    frame = SimTrussCamera(setup, source=lambda k: truss).get_frame()
    res = planner.plan(frame.rgb, frame.depth_m)
    assert res.ok, f"sim truss 0 was not planned: {res.failure} {res.reason}"
    check = check_grasp_on_truth(res.grasp, truss.truth)
    assert check.ok, check.reason
    return truss


@pytest.fixture(scope="module")
def sim_arm():
    with start_sim_arm(time_scale=5.0) as (arm, emu):
        yield arm, emu


@pytest.fixture
def arm_emu(sim_arm):
    """The shared emulated arm, recovered to home with the gripper open before each test."""
    arm, emu = sim_arm
    emu.clear_faults()
    arm.reboot_faulted()
    arm.open_gripper()
    arm.home(duration_s=1.0)
    return arm, emu


def _angles(emu) -> np.ndarray:
    return np.array([emu.joint_angle(j) for j in ARM_JOINTS])


def _torques(emu) -> list[int]:
    return [emu.register(i, "torque_enable") for i in ARM_IDS]


def _routine(arm, planner, setup, truss, **kw):
    cam = kw.pop("camera", None) or SimTrussCamera(setup, source=lambda k: truss)
    return PickPlace(arm, cam, planner, act=ACT, **kw)


def test_success_runs_the_whole_sequence(arm_emu, planner, setup, good_truss):
    arm, emu = arm_emu
    routine = _routine(arm, planner, setup, good_truss)
    rec = routine.attempt(0)
    assert rec["outcome"] == "success", rec["reason"]
    assert [m["step"] for m in rec["motions"]] == [s for s, _ in SEQUENCE]
    # every arm target reached the bus and the emulated joints reached it
    for m in rec["motions"]:
        if "target" in m:
            assert m["ok"] and m["max_err_rad"] <= ACT.tol_rad
    np.testing.assert_allclose(_angles(emu), 0.0, atol=0.03)  # ends at home
    grasp_q = np.asarray(rec["plan"]["joint_targets"]["grasp"])
    ticks = emu.goals(4)  # elbow goals, ticks: 2048 at zero, 4096 per turn
    assert any(abs(t - (2048 + grasp_q[2] * 4096 / (2 * np.pi))) <= 1.5 for t in ticks)
    # the fingers opened as wide as the grasp core assumed: pads 2 (q - 19.5 mm) apart
    opening_mm = rec["features"]["grasp"]["opening_mm"]
    finger = next(m for m in rec["motions"] if m["step"] == "open")["finger_m"]
    assert 2 * (finger - 0.0195) * 1e3 == pytest.approx(opening_mm, abs=1e-6)


def test_overload_is_classified_and_recovered(arm_emu, planner, setup, good_truss):
    arm, emu = arm_emu

    def fault(trial):
        if trial == 0:
            emu.inject_overload(4)

    routine = _routine(arm, planner, setup, good_truss, before_attempt=fault)
    first = routine.attempt(0)
    assert first["outcome"] == "overload"
    assert "servo 4" in first["reason"] and "overload" in first["reason"]
    assert first["recovery"]["ok"] and first["recovery"]["steps"] == ["reboot", "open", "home"]
    assert emu.register(4, "hardware_error_status") == 0 and _torques(emu) == [1] * 5
    second = routine.attempt(1)
    assert second["outcome"] == "success", second["reason"]


def test_blocked_joint_is_a_control_failure_and_recovered(arm_emu, planner, setup, good_truss):
    # Something in the way of one joint: the pre-grasp is not reached within tolerance -> the
    # paper's "control" failure, then reboot / open / home (home stays reachable) and a success.
    arm, emu = arm_emu
    frame = SimTrussCamera(setup, source=lambda k: good_truss).get_frame()
    pre = planner.plan(frame.rgb, frame.depth_m).targets["pre_grasp"]
    j = int(np.argmax(np.abs(pre[:4])))  # the joint that travels farthest from home (0)
    assert abs(pre[j]) > 0.1
    half = pre[j] / 2
    lo, hi = (None, half) if half > 0 else (half, None)

    def block(trial):
        emu.block_joint(ARM_JOINTS[j], lo, hi) if trial == 0 else emu.block_joint(ARM_JOINTS[j])

    routine = _routine(arm, planner, setup, good_truss, before_attempt=block)
    first = routine.attempt(0)
    assert first["outcome"] == "control", first["reason"]
    step = next(m for m in first["motions"] if m["step"] == "pre_grasp")
    assert not step["ok"] and step["max_err_rad"] > ACT.tol_rad
    assert first["recovery"]["ok"] and first["recovery"]["steps"] == ["reboot", "open", "home"]
    np.testing.assert_allclose(_angles(emu), 0.0, atol=0.03)  # recovered at home
    second = routine.attempt(1)
    assert second["outcome"] == "success", second["reason"]


def test_unreachable_grasp_sends_no_goal(arm_emu, planner, setup, good_truss):
    arm, emu = arm_emu
    far = replace(setup, T_base_cam=setup.T_base_cam.copy())
    far.T_base_cam[0, 3] += 0.35
    p = Planner(setup=far)
    n_goals = len(emu.goal_log)
    rec = _routine(arm, p, far, good_truss).attempt(0)
    assert rec["outcome"] == "planning" and "unreachable" in rec["reason"]
    assert len(emu.goal_log) == n_goals  # nothing reached the bus
    assert rec["plan"]["joint_targets"]  # the best IK attempt is in the log


def test_camera_unplugged_mid_run(arm_emu, planner, setup, good_truss, tmp_path):
    arm, emu = arm_emu
    cam = SimTrussCamera(setup, source=lambda k: good_truss, stop_after=1)
    log = PickLog(tmp_path / "run.jsonl")
    routine = _routine(arm, planner, setup, good_truss, camera=cam, log=log)
    with pytest.raises(RunAborted, match="camera stopped"):
        routine.run(3)
    log.close()
    recs = read_log(tmp_path / "run.jsonl")
    att = attempts(recs)
    assert [a["outcome"] for a in att][1:] == ["vision"] and att[1]["reason"].startswith("camera:")
    assert recs[-1]["event"] == "error"
    np.testing.assert_allclose(_angles(emu), SLEEP, atol=0.03)  # left asleep, not limp
    assert _torques(emu) == [1] * 5


class _InterruptAfter:
    """Our arm driver, with a Ctrl-C arriving right after one of its calls (a test double of the
    user, not of a library: every call still goes to the real driver and the emulator)."""

    def __init__(self, arm, method: str):
        self._arm, self._method = arm, method

    def __getattr__(self, name):
        fn = getattr(self._arm, name)
        if name != self._method:
            return fn

        def wrapped(*a, **k):
            fn(*a, **k)
            self._method = None  # only once
            raise KeyboardInterrupt

        return wrapped


def test_ctrl_c_while_holding_keeps_the_pose(arm_emu, planner, setup, good_truss):
    arm, emu = arm_emu
    routine = _routine(_InterruptAfter(arm, "close_gripper"), planner, setup, good_truss)
    with pytest.raises(KeyboardInterrupt):
        routine.attempt(0)
    event = routine.log.records[-1]
    assert event["event"] == "interrupted" and event["arm"].startswith("holding")
    grasp_q = np.asarray(event["motions"][2]["target"])  # pre_grasp, open, grasp
    np.testing.assert_allclose(_angles(emu), grasp_q, atol=0.03)
    assert _torques(emu) == [1] * 5


def test_ctrl_c_before_the_grasp_goes_to_sleep(arm_emu, planner, setup, good_truss):
    arm, emu = arm_emu
    routine = _routine(_InterruptAfter(arm, "move"), planner, setup, good_truss)
    with pytest.raises(KeyboardInterrupt):
        routine.attempt(0)
    assert routine.log.records[-1]["arm"] == "sleep"
    np.testing.assert_allclose(_angles(emu), SLEEP, atol=0.03)
    assert _torques(emu) == [1] * 5


def test_sim_run_log_replays(planner, tmp_path):
    path = tmp_path / "sim.jsonl"
    with PickLog(path) as log:
        summary = run_sim(planner, 3, log=log, seed=0, fault_rate=0.0)
    assert summary.attempts == 3 and sum(summary.counts[k] for k in OUTCOMES) == 3
    recs = read_log(path)
    for a in attempts(recs):
        assert a["outcome"] in OUTCOMES and a["truth"] and "truth_check" in a
        if a["outcome"] == "success":
            assert a["truth_check"]["ok"] and all(m["ok"] for m in a["motions"])
            d3 = a["sim"]["3d"]  # judged in 3D: nothing under the table, fingertips under the stem
            assert d3["goals_checked"] >= 5 and d3["lowest_z_m"] >= 0.0
            assert 0.0 < d3["fingertip_z_m"] < d3["stem_underside_z_m"]
            # the lowest part over the attempt's goals is a finger at the grasp (same figure)
            assert d3["lowest_z_m"] == pytest.approx(d3["fingertip_z_m"], abs=5e-4)
    audit = next(r for r in recs if r.get("event") == "sim_audit")
    assert audit["goals"] >= 15 and audit["lowest_z_m"] >= 0.0
    report = replay(path)
    assert report.problems == [] and report.checked == 3
    # a tampered joint target no longer re-checks
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        rec = json.loads(line)
        if rec.get("event") == "attempt" and rec["plan"] and rec["plan"]["ok"]:
            rec["plan"]["joint_targets"]["grasp"][1] += 0.2
            lines[i] = json.dumps(rec)
            break
    else:
        pytest.skip("no planned attempt to tamper with")
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    problems = replay(bad).problems
    assert len(problems) == 1 and "grasp target" in problems[0]

    # a killed run's torn last line: the good lines still replay, the torn one is named
    good = path.read_text().splitlines()
    torn = tmp_path / "torn.jsonl"
    torn.write_text("\n".join(good) + "\n" + good[-1][: len(good[-1]) // 2])
    report = replay(torn)
    assert report.checked == 3 and len(report.problems) == 1
    assert f"torn.jsonl:{len(good) + 1}:" in report.problems[0] and "torn" in report.problems[0]
    # malformed attempts and an unknown gripper key are problems named per attempt, not a traceback
    recs = [json.loads(x) for x in good]
    first = next(r for r in recs if r.get("event") == "attempt")
    first.pop("trial")
    if first["plan"] and first["plan"].get("grasp"):
        first["plan"]["grasp"].pop("xy", None)
    start = next(r for r in recs if r.get("event") == "start")
    start["gripper"] = {**(start.get("gripper") or {}), "no_such_key_mm": 1.0}
    recs.append({"event": "attempt", "mode": "physics", "trial": 99, "outcome": "fruit_contact"})
    odd = tmp_path / "odd.jsonl"
    odd.write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    report = replay(odd)
    assert report.checked == 4
    assert any("gripper is not a gripper" in p for p in report.problems)
    assert not any(p.startswith("trial 99") for p in report.problems)       # a physics outcome is known
    assert main(["pick", "--replay", str(odd)]) in (0, 1)                    # prints, never raises


def test_pick_cli(tmp_path, capsys, planner):
    log = tmp_path / "cli.jsonl"
    assert main(["pick", "--sim", "--trials", "1", "--log", str(log), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "attempts" in out and "success rate" in out and str(log) in out
    assert main(["pick", "--replay", str(log)]) == 0
    assert "all consistent" in capsys.readouterr().out
    assert main(["pick", "--sim", "--trials", "1", "--log", str(log)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["pick", "--port", "/dev/nonexistent-port"]) == 2
    assert "needs a camera" in capsys.readouterr().err
    assert main(["pick", "--port", "/dev/nonexistent-port", "--recording", str(tmp_path / "x.db3"),
                 "--log", str(tmp_path / "r.jsonl")]) == 2
    assert "no such recording" in capsys.readouterr().err
    assert main(["pick", "--replay", str(tmp_path / "missing.jsonl")]) == 2
    assert main(["pick", "--sim", "--trials", "0", "--log", str(tmp_path / "z.jsonl")]) == 2


def test_pick_cli_real_path_with_a_recording_and_the_emulated_bus(setup, good_truss, planner, tmp_path, capsys):
    """``vinejax pick --port --recording``: the real camera driver plays a recorded scene, the real
    arm driver talks to the emulated bus; the recording ends after one frame, like a camera
    unplugged mid-run: the second attempt is logged, the arm goes to sleep, exit status 2."""
    from vinejax.drivers.realsense import write_recording
    from vinejax.sim.emulator import ServoChainEmulator

    frame = SimTrussCamera(setup, source=lambda k: good_truss).get_frame()
    rec = write_recording(tmp_path / "scene.db3", [frame])
    log = tmp_path / "real.jsonl"
    emu = ServoChainEmulator.px150(time_scale=5.0)
    port = emu.start()
    try:
        rc = main(["pick", "--port", port, "--recording", str(rec), "--trials", "2", "--log", str(log),
                   "--move-time", "1.0", "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and "camera stopped" in err and "recording ended" in err
        att = attempts(read_log(log))
        assert [a["outcome"] for a in att] == ["success", "vision"], att[0]["reason"]
        assert att[1]["reason"].startswith("camera:")
        np.testing.assert_allclose(_angles(emu), SLEEP, atol=0.03)
        assert _torques(emu) == [1] * 5
    finally:
        emu.stop()
    assert main(["pick", "--port", "/dev/nonexistent-port", "--recording", str(rec), "--log",
                 str(tmp_path / "wrong.jsonl")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vinejax: error:") and "/dev/nonexistent-port" in err and len(err.splitlines()) == 1


def test_pick_cli_no_servo_answering(setup, good_truss, tmp_path, capsys):
    from vinejax.drivers.realsense import write_recording
    from vinejax.sim.emulator import ServoChainEmulator

    rec = write_recording(tmp_path / "scene.db3", [SimTrussCamera(setup, source=lambda k: good_truss).get_frame()])
    emu = ServoChainEmulator.px150()
    port = emu.start()
    try:
        for servo_id in range(1, 9):
            emu.set_silent(servo_id)
        log = tmp_path / "silent.jsonl"
        assert main(["pick", "--port", port, "--recording", str(rec), "--log", str(log)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("vinejax: error:") and "no servo answers" in err
        assert read_log(log)[-1]["event"] == "error"
        assert emu.goal_log == []  # nothing was commanded
    finally:
        emu.stop()


def test_physics_flags_without_physics_are_refused(capsys):
    assert main(["pick", "--sim", "--trials", "1", "--rule", "paper"]) == 2
    assert "--rule and --view go with --physics" in capsys.readouterr().err
