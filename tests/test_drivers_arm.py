"""PincherArm through the real dynamixel-sdk against the servo-chain emulator on a pty."""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest

from vinejax.cli import main
from vinejax.drivers import protocol as P
from vinejax.drivers.arm import PincherArm, scan
from vinejax.drivers.safety import (
    GoalGuard,
    GuardUnavailable,
    arm_collision,
    fingertip_beyond_tool_m,
)
from vinejax.drivers.servos import ServoTable
from vinejax.errors import DriverError, InputError, LimitError, ServoFault
from vinejax.sim.arm import start_sim_arm
from vinejax.sim.emulator import ServoChainEmulator

TABLE = ServoTable.load()
TICK = 2 * math.pi / 4096
ARM_IDS = [1, 2, 4, 6, 7]


@pytest.fixture
def sim():
    with start_sim_arm() as (arm, emu):
        yield arm, emu
        assert emu.errors == []


def expected_ticks(q) -> np.ndarray:
    return np.rint(np.asarray(q) * 4096 / (2 * math.pi) + 2048).astype(int)


def assert_goal_log_within_limits(emu: ServoChainEmulator) -> None:
    for g in emu.goal_log:
        spec = TABLE.by_id(g.servo_id)
        assert spec.min_ticks <= g.ticks <= spec.max_ticks, g


# ---------------------------------------------------------------------------------------------
# connect
# ---------------------------------------------------------------------------------------------


def test_connect_configures_every_servo(sim):
    arm, emu = sim
    assert arm.joint_names == ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
    for spec in TABLE.servos:
        reg = lambda name: emu.register(spec.id, name)
        assert reg("drive_mode") == (1 if spec.reverse else 0) | 4  # reverse bit + time-based profile
        assert reg("operating_mode") == (16 if spec.id == 8 else 3)
        assert (reg("min_position_limit"), reg("max_position_limit")) == (spec.min_ticks, spec.max_ticks)
        assert reg("return_delay_time") == 0 and reg("velocity_limit") == 131
        assert reg("secondary_id") == (spec.secondary_id if spec.is_shadow else 255)
        assert reg("torque_enable") == 1
    # shadows calibrated through Homing Offset: they read what their masters read
    for master, shadow, offset in ((2, 3, 7), (4, 5, -11)):
        assert emu.register(shadow, "present_position") == emu.register(master, "present_position")
        assert emu.register(shadow, "homing_offset") == offset
    # no fight between master and shadow: both feel the same (gravity) load
    assert emu.register(3, "present_load") == emu.register(2, "present_load")
    assert any(e.kind == "configure" for e in arm.events)


def test_connect_to_a_configured_arm_does_not_drop_torque():
    with start_sim_arm() as (arm, emu):
        arm.close()
        n = len(emu.write_log)
        arm2 = PincherArm.connect(emu.port)
        try:
            torque_off = [w for w in emu.write_log[n:] if w[2] == 64 and w[3] == b"\x00"]
            eeprom = [w for w in emu.write_log[n:] if w[2] < 64]
            assert torque_off == [] and eeprom == []
            assert not any(e.kind == "configure" for e in arm2.events)
        finally:
            arm2.close()


def test_wrong_port_is_a_one_line_driver_error():
    with pytest.raises(DriverError, match="cannot open serial port /dev/no_such_vinejax_port") as e:
        PincherArm.connect("/dev/no_such_vinejax_port")
    assert "\n" not in str(e.value)


def test_unsupported_baud_rate():
    with ServoChainEmulator.px150() as emu:
        with pytest.raises(DriverError, match="baud rate 12345 is not supported"):
            PincherArm.connect(emu.port, baud=12345)


def test_nothing_answering_on_a_bare_pty():
    master, slave = os.openpty()
    try:
        with pytest.raises(DriverError, match="no servo answers on"):
            PincherArm.connect(os.ttyname(slave))
        assert not any(r.answered for r in scan(os.ttyname(slave)))
    finally:
        os.close(master)
        os.close(slave)


def test_one_servo_missing_names_it():
    with ServoChainEmulator.px150() as emu:
        emu.set_silent(5)
        with pytest.raises(ServoFault) as e:
            PincherArm.connect(emu.port)
        assert (e.value.servo_id, e.value.joint) == (5, "elbow_shadow")
        assert "does not answer" in e.value.reason
        assert emu.write_log == []  # nothing was written to a partly answering chain


# ---------------------------------------------------------------------------------------------
# move and state
# ---------------------------------------------------------------------------------------------


def test_move_is_one_sync_write_and_reads_back_within_one_tick(sim):
    arm, emu = sim
    q = np.array([0.4, -0.3, 0.5, 0.6, -0.2])
    n_sync = emu.packet_counts[P.SYNC_WRITE]
    n_goals = len(emu.goal_log)
    assert arm.move(q, duration_s=1.0) is True
    assert emu.packet_counts[P.SYNC_WRITE] == n_sync + 1
    ticks = expected_ticks(q)
    for sid, t in zip(ARM_IDS, ticks):
        assert emu.register(sid, "present_position") == t
        assert emu.register(sid, "profile_velocity") == 1000 and emu.register(sid, "profile_acceleration") == 250
    # the shadows follow through their secondary ID and agree with their masters
    assert emu.register(3, "present_position") == ticks[1] and emu.register(5, "present_position") == ticks[2]
    new = emu.goal_log[n_goals:]
    assert sorted(g.servo_id for g in new) == [1, 2, 3, 4, 5, 6, 7]
    assert all(g.addressed_id in ARM_IDS for g in new)
    s = arm.read_state()
    assert np.all(np.abs(s.position - q) <= TICK)
    # the physical joints (URDF direction) are where we asked: the reverse bits are respected
    for name, v in zip(arm.joint_names, q):
        assert abs(emu.joint_angle(name) - v) <= TICK


def test_read_state_is_one_sync_read_with_signed_load(sim):
    arm, emu = sim
    n_sync, n_read = emu.packet_counts[P.SYNC_READ], emu.packet_counts[P.READ]
    s = arm.read_state()
    assert emu.packet_counts[P.SYNC_READ] == n_sync + 1 and emu.packet_counts[P.READ] == n_read
    # resting in the sleep pose: gravity pulls the shoulder negative
    for k, sid in enumerate(ARM_IDS):
        assert s.load[k] == emu.register(sid, "present_load") / 1000
    assert s.load[1] < 0
    assert s.position == pytest.approx(TABLE.poses["sleep"], abs=TICK)
    assert s.gripper == pytest.approx(0.037, abs=2e-4)


def test_velocity_is_signed_rad_per_s(sim):
    arm, emu = sim
    q = np.array(TABLE.poses["sleep"])
    q[0] = -1.0
    arm.move(q, duration_s=4.0, wait=False)  # cruise at -1 / 3 rad/s from 1 s to 3 s
    time.sleep(1.5)
    s = arm.read_state()
    assert s.velocity[0] == pytest.approx(-1.0 / 3.0, abs=0.229 * 2 * math.pi / 60 + 1e-9)


def test_too_fast_move_is_stretched_to_the_velocity_limit(sim):
    arm, emu = sim
    q = np.array([2.0, -1.8, 1.55, 0.8, 0.0])
    arm.move(q, duration_s=0.2, wait=False)
    arm.read_state()  # a round trip: the emulator has handled the (reply-less) Sync Write before it
    limit = 131 * 0.229 * 2 * math.pi / 60
    assert emu.register(1, "profile_velocity") >= 2.0 / limit / 0.75 * 1000


def test_home_and_sleep(sim):
    arm, emu = sim
    assert arm.home(duration_s=0.3)
    assert arm.read_state().position == pytest.approx(np.zeros(5), abs=TICK)
    assert arm.sleep(duration_s=0.3)
    assert arm.read_state().position == pytest.approx(TABLE.poses["sleep"], abs=TICK)


def test_faster_than_real_time_emulator():
    with start_sim_arm(time_scale=5.0) as (arm, emu):
        assert arm.home(duration_s=2.0)
        assert emu.register(1, "profile_velocity") == 2000  # the driver still asks for 2 s...
        assert emu.joints["shoulder"].traj.duration == pytest.approx(0.4)  # ...the emulator runs it 5x faster
        assert arm.read_state().position == pytest.approx(np.zeros(5), abs=TICK)


def test_blocked_joint_means_move_returns_false(sim):
    arm, emu = sim
    q = np.array(TABLE.poses["sleep"])
    q[2] = 1.3  # from the sleep pose's 1.55 rad...
    emu.block_joint("elbow", lo=1.45)  # ...but something stops the elbow at 1.45 rad
    assert arm.move(q, duration_s=0.3, timeout_s=0.3) is False
    s = arm.read_state()
    assert s.position[2] == pytest.approx(1.45, abs=TICK)
    assert s.load[2] == emu.register(4, "present_load") / 1000 < -0.3  # pushing hard against it
    emu.block_joint("elbow")
    assert arm.move(q, duration_s=0.3)


# ---------------------------------------------------------------------------------------------
# gripper
# ---------------------------------------------------------------------------------------------


def test_gripper_closes_and_opens_to_the_finger_limits(sim):
    arm, emu = sim
    lo, hi = TABLE.gripper.finger_limits_m
    closed = arm.close_gripper()
    assert lo - 5e-4 <= closed <= lo + 1e-4
    assert emu.register(8, "goal_pwm") == 0 and not arm.gripper_holding
    assert arm.read_state().gripper == pytest.approx(closed, abs=1e-4)
    opened = arm.open_gripper()
    assert hi - 1e-4 <= opened <= hi + 5e-4
    assert emu.register(8, "goal_pwm") == 0


def test_gripper_opens_to_a_commanded_width(sim):
    # The grasp core may choose a narrower opening to clear a pedicel: open to it from closed,
    # narrow to another from there, and stop with no PWM left on.
    arm, emu = sim
    arm.close_gripper()
    f1 = arm.open_gripper(finger_m=0.0275)
    assert f1 == pytest.approx(0.0275, abs=4e-4)
    assert emu.register(8, "goal_pwm") == 0 and not arm.gripper_holding
    arm.open_gripper()
    f2 = arm.open_gripper(finger_m=0.030)
    assert f2 == pytest.approx(0.030, abs=4e-4)
    assert emu.register(8, "goal_pwm") == 0 and not arm.gripper_holding
    assert arm.read_state().gripper == pytest.approx(f2, abs=1e-4)
    lo, hi = TABLE.gripper.finger_limits_m
    assert arm.open_gripper(finger_m=1.0) == pytest.approx(hi, abs=6e-4)  # clipped to the limit


def test_gripper_holds_an_object_with_pwm(sim):
    arm, emu = sim
    emu.set_gripper_obstacle(0.024)
    finger = arm.close_gripper()
    assert finger == pytest.approx(0.024, abs=3e-4)
    assert arm.gripper_holding and emu.register(8, "goal_pwm") == TABLE.gripper.pwm_close
    assert arm.read_state().gripper_load == pytest.approx(-250 / 885, abs=2e-3)


# ---------------------------------------------------------------------------------------------
# faults
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("inject,sid,joint,word", [
    ("inject_overload", 4, "elbow", "overload"),
    ("inject_overheating", 6, "wrist_angle", "overheating"),
    ("inject_overload", 8, "gripper", "overload"),
])
def test_hardware_error_is_reported_and_cleared_by_reboot(sim, inject, sid, joint, word):
    arm, emu = sim
    getattr(emu, inject)(sid)
    with pytest.raises(ServoFault) as e:
        arm.read_state()
    assert (e.value.servo_id, e.value.joint) == (sid, joint)
    assert word in e.value.reason and "torque off" in e.value.reason
    assert arm.reboot_faulted() == [sid]
    assert emu.register(sid, "hardware_error_status") == 0 and emu.register(sid, "torque_enable") == 1
    arm.read_state()
    assert arm.home(duration_s=0.3)


def test_shadow_fault_is_found_before_a_move(sim):
    arm, emu = sim
    emu.inject_overload(3)
    arm.read_state()  # the shadow is not in the state read...
    n_goals = len(emu.goal_log)
    with pytest.raises(ServoFault) as e:
        arm.move(np.zeros(5), duration_s=0.3)
    assert (e.value.servo_id, e.value.joint) == (3, "shoulder_shadow") and "overload" in e.value.reason
    assert len(emu.goal_log) == n_goals  # ...but the move was refused before sending
    assert arm.reboot_faulted() == [3]
    assert arm.move(np.zeros(5), duration_s=0.3)


def test_interrupted_transaction_does_not_leave_the_port_busy(sim):
    arm, emu = sim
    arm._port.is_using = True  # what a Ctrl-C between the SDK's request and its reply leaves
    assert arm.sleep(duration_s=0.2)


def test_servo_that_stops_answering(sim):
    arm, emu = sim
    emu.set_silent(7)
    with pytest.raises(ServoFault) as e:
        arm.read_state()
    assert (e.value.servo_id, e.value.joint) == (7, "wrist_rotate")
    assert "no status packet" in e.value.reason
    emu.set_silent(7, False)
    arm.read_state()


def test_one_corrupt_packet_is_retried_and_recorded(sim):
    arm, emu = sim
    emu.corrupt_crc(6, count=1)
    s = arm.read_state()
    assert s.position == pytest.approx(TABLE.poses["sleep"], abs=TICK)
    failed = [e for e in arm.events if e.kind == "sync read failed"]
    assert any(e.servo_id == 6 and "corrupt" in e.detail for e in failed)


def test_persistently_corrupt_packets_are_a_fault(sim):
    arm, emu = sim
    emu.corrupt_crc(6, count=1000)
    with pytest.raises(ServoFault) as e:
        arm.read_state()
    assert e.value.servo_id == 6 and "corrupt" in e.value.reason


def test_slow_bus(sim):
    arm, emu = sim
    emu.set_bus_delay(0.004)  # slower, but inside dynamixel-sdk's reply window
    assert arm.read_state().position == pytest.approx(TABLE.poses["sleep"], abs=TICK)
    emu.set_bus_delay(0.2)  # far outside it
    with pytest.raises(ServoFault) as e:
        arm.read_state()
    # Which servo is named first is timing: a late reply to the failed Sync Read can still land
    # as one servo's answer during the single-read retries (same ID, same length, same data).
    assert e.value.servo_id in TABLE.ids and "no status packet" in e.value.reason
    emu.clear_faults()
    time.sleep(0.5)  # let the emulator drain the late requests
    assert arm.read_state().position == pytest.approx(TABLE.poses["sleep"], abs=TICK)


# ---------------------------------------------------------------------------------------------
# goals that must never reach the bus
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(5))
def test_goal_outside_joint_limits_is_refused(sim, k):
    arm, emu = sim
    n_goals, n_sync = len(emu.goal_log), emu.packet_counts[P.SYNC_WRITE]
    lo, hi = arm.guard.lower, arm.guard.upper
    for bad in (hi[k] + 0.01, lo[k] - 0.01):
        q = np.zeros(5)
        q[k] = bad
        with pytest.raises(LimitError, match=arm.joint_names[k]):
            arm.move(q)
    assert len(emu.goal_log) == n_goals and emu.packet_counts[P.SYNC_WRITE] == n_sync


def test_bad_goal_values(sim):
    arm, _ = sim
    with pytest.raises(InputError):
        arm.move([0.0, float("nan"), 0.0, 0.0, 0.0])
    with pytest.raises(InputError):
        arm.move([0.0, 0.0, 0.0])
    with pytest.raises(InputError):
        arm.move(np.zeros(5), duration_s=0.0)
    with pytest.raises(InputError, match="joint goal must be numbers, got 'abc'"):
        arm.move("abc")
    with pytest.raises(LimitError, match="gripper opening must be finite"):
        arm.open_gripper(finger_m=float("nan"))


# ---------------------------------------------------------------------------------------------
# Independent reference: closed-form FK of the PX150 from its URDF origins
# ---------------------------------------------------------------------------------------------


def _rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    k = 3 - i - j
    R[..., k, k] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def closed_form_points(q):
    """Fingertip centre and corners (fingers open), tool point, wrist and marker mount (N, 3) m
    for q (N, 5), from the PX150 URDF origins: waist z 0.06566, shoulder z 0.03891, elbow
    (0.05, 0, 0.15), wrist (0.15, 0, 0), along the wrist x axis gripper_link 0.065, ee_arm 0.043
    (ar_tag at (-0.017, 0, 0.04155) from it), ee_bar 0.023, ee_gripper 0.027575; finger boxes
    end 0.040 past fingers_link, 0.037 m (open) + 0.008 m from the axis."""
    q = np.asarray(q, dtype=np.float64)
    R1 = _rot("z", q[:, 0]) @ _rot("y", q[:, 1])
    p_el = np.array([0.0, 0.0, 0.06566 + 0.03891]) + R1 @ np.array([0.05, 0.0, 0.15])
    R2 = R1 @ _rot("y", q[:, 2])
    p_wr = p_el + R2 @ np.array([0.15, 0.0, 0.0])
    R4 = R2 @ _rot("y", q[:, 3]) @ _rot("x", q[:, 4])
    p_ee_arm = p_wr + R4 @ np.array([0.065 + 0.043, 0.0, 0.0])
    p_tool = p_ee_arm + R4 @ np.array([0.023 + 0.027575, 0.0, 0.0])
    tip = p_ee_arm + R4 @ np.array([0.023 + 0.040, 0.0, 0.0])
    side = R4 @ np.array([0.0, 0.037 + 0.008, 0.0])
    return {"fingertip": tip, "left fingertip": tip + side, "right fingertip": tip - side, "tool": p_tool,
            "wrist": p_wr, "marker mount": p_ee_arm + R4 @ np.array([-0.017, 0.0, 0.04155])}


def test_goal_below_the_table_is_refused(sim):
    arm, emu = sim
    q = np.array([0.0, 1.0, 0.8, 0.6, 0.0])
    assert closed_form_points(q[None])["fingertip"][0, 2] < 0  # independent check: it is in the table
    n_goals = len(emu.goal_log)
    with pytest.raises(LimitError, match="below the table"):
        arm.move(q)
    assert len(emu.goal_log) == n_goals


def _path_through_table(rng, guard, floor):
    """Two poses the guard accepts whose joint-space segment dips below the table (closed-form FK)."""
    while True:
        a, b = rng.uniform(guard.lower, guard.upper, size=(2, 5))
        try:
            guard.check(a), guard.check(b)
        except LimitError:
            continue
        mid = closed_form_points(np.linspace(a, b, 17))
        if min(p[:, 2].min() for p in mid.values()) < floor - 0.01:
            return a, b


def test_path_through_the_table_is_refused(sim):
    arm, emu = sim
    a, b = _path_through_table(np.random.default_rng(3), arm.guard, arm.guard.table_z + arm.guard.clearance_m)
    for name, v in zip(arm.joint_names, a):  # put the arm at a by hand and hold it there
        emu.set_joint_angle(name, float(v))
    arm.torque(True)
    arm.check_goal(b)  # the goal alone is fine...
    n_goals = len(emu.goal_log)
    with pytest.raises(LimitError, match="on the way"):
        arm.move(b)  # ...the way there is not
    assert len(emu.goal_log) == n_goals


def test_random_goals_never_put_a_bad_goal_on_the_bus():
    with start_sim_arm(time_scale=10.0) as (arm, emu):  # long random moves, run 10x faster
        _random_goals(arm, emu)


def _random_goals(arm, emu):
    rng = np.random.default_rng(0)
    lo, hi = arm.guard.lower, arm.guard.upper
    floor = arm.guard.table_z + arm.guard.clearance_m
    accepted, refused = 0, 0
    start = len(emu.goal_log)
    for _ in range(25):
        q = rng.uniform(lo - 0.3, hi + 0.3)
        try:
            arm.move(q, duration_s=0.12)
            accepted += 1
        except LimitError:
            refused += 1
    assert accepted >= 3 and refused >= 3
    assert_goal_log_within_limits(emu)
    # rebuild each accepted goal from the log and check it (and the path to it) independently
    masters = [g for g in emu.goal_log[start:] if g.servo_id == g.addressed_id]
    goals = [np.array([TABLE.ticks_to_rad(g.ticks) for g in masters[i : i + 5]]) for i in range(0, len(masters), 5)]
    assert len(goals) == accepted
    prev = np.array(TABLE.poses["sleep"])
    for q in goals:
        pts = closed_form_points(np.linspace(prev, q, 33))
        assert min(p[:, 2].min() for p in pts.values()) > floor - 2e-3
        prev = q


def test_collision_model_agrees_with_the_closed_form():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.5, 1.5, size=(17, 5))
    ref, pts = closed_form_points(q), arm_collision().points(q)
    assert np.allclose(pts["px150/ee_gripper_link"][:, 0], ref["tool"], atol=2e-5)
    assert np.allclose(pts["px150/ar_tag_link"][:, 0], ref["marker mount"], atol=2e-5)
    fingers = np.concatenate([pts["px150/left_finger_link"], pts["px150/right_finger_link"]], axis=1)
    far = np.concatenate([ref["left fingertip"][:, None], ref["right fingertip"][:, None]], axis=1)
    # the outer far edge of each open finger box is a segment of corners; its centre is the reference
    for k in range(2):
        d = np.linalg.norm(fingers - far[:, k:k + 1], axis=2).min(axis=1)
        assert np.all(d <= 0.0101)   # a corner 10 mm (half the box's 20 mm height) from the edge centre
    home = closed_form_points(np.zeros((1, 5)))["tool"][0]
    assert home == pytest.approx([0.358575, 0.0, 0.25457], abs=1e-6)
    sleep = closed_form_points(np.array([TABLE.poses["sleep"]]))["tool"][0]
    assert sleep == pytest.approx([0.1231, 0.0, 0.0734], abs=1e-3)


def test_fingertip_offset_comes_from_the_urdf():
    """Finger boxes end 0.040 m past fingers_link; the tool point is 0.027575 m past it."""
    assert fingertip_beyond_tool_m() == pytest.approx(0.040 - 0.027575, abs=1e-7)


MARKER_GOAL = [1.313, 0.887, 0.537, -1.541, 2.909]


def test_marker_mount_under_the_table_never_reaches_the_bus(sim):
    """Fingertips, tool and wrist are above the table at this goal, but the marker mount is not."""
    arm, emu = sim
    ref = closed_form_points(np.array([MARKER_GOAL]))
    assert ref["marker mount"][0, 2] == pytest.approx(-0.017, abs=1e-3)
    assert min(ref[k][0, 2] for k in ("fingertip", "tool", "wrist")) > 0.005
    n_goals = len(emu.goal_log)
    with pytest.raises(LimitError, match="ar_tag_link"):
        arm.move(MARKER_GOAL)
    assert len(emu.goal_log) == n_goals


def test_the_table_plane_reaches_the_guard():
    """connect(table_z=0.10): a goal whose fingertips are between z = 0 and 0.10 is refused and
    never sent; it is accepted with the table at 0."""
    q = np.array([0.0, 0.0, 0.3, 1.0, 0.0])
    tip = closed_form_points(q[None])["fingertip"][0, 2]
    assert 0.02 < tip < 0.09
    with start_sim_arm(pose="home", table_z=0.10) as (arm, emu):
        assert arm.guard.table_z == 0.10
        n_goals = len(emu.goal_log)
        with pytest.raises(LimitError, match="below the table plane z=0.100"):
            arm.move(q)
        assert len(emu.goal_log) == n_goals
    GoalGuard.for_px150(TABLE, table_z=0.0).check(q)


def test_a_guard_without_kinematics_refuses_to_move():
    guard = GoalGuard(TABLE, points_fn=None)
    with start_sim_arm(guard=guard) as (arm, emu):
        n_goals = len(emu.goal_log)
        with pytest.raises(GuardUnavailable, match="refusing to move"):
            arm.home()
        assert len(emu.goal_log) == n_goals


# ---------------------------------------------------------------------------------------------
# CLI and clean-up
# ---------------------------------------------------------------------------------------------


def test_cli_state_home_sleep_ping_on_the_emulator(capsys):
    assert main(["arm", "state", "--sim"]) == 0
    out = capsys.readouterr().out
    assert "wrist_angle" in out and "gripper" in out and "no hardware error" in out
    assert main(["arm", "home", "--sim", "--duration", "0.3"]) == 0
    assert main(["arm", "sleep", "--sim", "--duration", "0.3"]) == 0
    assert main(["arm", "ping", "--sim"]) == 0
    assert capsys.readouterr().out.count("model 1060") == 8


def test_cli_wrong_port_and_no_servo(capsys):
    assert main(["arm", "state", "--port", "/dev/no_such_vinejax_port"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vinejax: error: cannot open serial port")
    master, slave = os.openpty()
    try:
        assert main(["arm", "ping", "--port", os.ttyname(slave)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("vinejax: error: no servo answers")
    finally:
        os.close(master)
        os.close(slave)


def test_sim_leaves_no_threads_or_file_descriptors():
    def fds():
        return set(os.listdir("/proc/self/fd"))

    before_threads, before_fds = {t.ident for t in threading.enumerate()}, fds()
    with start_sim_arm() as (arm, emu):
        arm.read_state()
        assert emu.running
    assert {t.ident for t in threading.enumerate()} <= before_threads
    assert fds() <= before_fds
