"""The driver against what the real XL430-W250 does: late replies, shadows without a Secondary ID,
Status Return Level 1 (and 0), refused profile values, the operating modes it has; and the
emulator's injectable clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

from vinejax.drivers import protocol as P
from vinejax.drivers.arm import PincherArm
from vinejax.drivers.servos import ServoTable
from vinejax.drivers.xl430 import (
    ADDR_PRESENT_VOLTAGE,
    ADDR_PROFILE_VELOCITY,
    MAX_TIME_PROFILE_MS,
    OPERATING_MODES,
)
from vinejax.errors import DriverError, InputError, RobotModelError
from vinejax.sim.arm import start_sim_arm
from vinejax.sim.emulator import ServoChainEmulator
from vinejax.sim.physics import trapezoid_times

TABLE = ServoTable.load()
ARM_IDS = [s.id for s in TABLE.arm_servos]


def _connect(emu: ServoChainEmulator, **kw) -> PincherArm:
    return PincherArm.connect(emu.start(), **kw)


def test_a_late_reply_is_not_taken_for_the_next_read():
    """Servo 1's answer to READ 144/3 arrives after the host gave up on it, while the next
    transaction (a Sync Read of Hardware Error Status) waits for its replies: the driver must not
    take the voltage's low byte (120 = 12.0 V) for servo 1's hardware error."""
    with start_sim_arm(configured=True) as (arm, emu):
        emu.delay_replies(1, 0.05)
        arm._free_port()
        _data, result, _err = arm._ph.readTxRx(arm._port, 1, ADDR_PRESENT_VOLTAGE, 3)
        assert result == COMM_RX_TIMEOUT          # the host gave up (SDK timeout ~34 ms)
        emu.set_bus_delay(0.03)                   # the Sync Read's replies come after the late one
        assert arm.faults() == []
        emu.set_bus_delay(0.0)
        health = arm.read_health()
        assert all(h["hardware_error"] == 0 and h["voltage_v"] == 12.0 for h in health.values())
        assert any(e.kind in ("sync read failed", "retry") and e.servo_id == 1 for e in arm.events)
        assert emu.errors == []


def test_a_stray_hardware_error_is_re_read_before_it_is_reported():
    with start_sim_arm(configured=True) as (arm, emu):
        assert arm._confirmed_hardware_error(4, 120) == 0
        assert any(e.kind == "unconfirmed" and e.servo_id == 4 for e in arm.events)


def test_unlinked_shadows_refuse_every_move_until_configured():
    """Shadows without their Secondary ID would hold while the masters move: the driver reads the
    Secondary ID and Drive Mode back and refuses to move; a configuring connect links them."""
    emu = ServoChainEmulator.px150(configured=True, unlinked_shadows=True)
    try:
        arm = _connect(emu, configure=False)
        try:
            assert sorted(arm.unlinked_shadows) == [3, 5]
            assert "Secondary ID 255, not 2" in arm.unlinked_shadows[3]
            n = len(emu.goal_log)
            with pytest.raises(DriverError, match="shadow servo 3 .* not linked"):
                arm.home(duration_s=0.5)
            assert len(emu.goal_log) == n
        finally:
            arm.close()
        arm = PincherArm.connect(emu.port)  # configure=True writes the Secondary IDs
        try:
            assert arm.unlinked_shadows == {}
            assert emu.register(3, "secondary_id") == 2 and emu.register(5, "secondary_id") == 4
            assert arm.move([0.0, -0.5, 0.5, 0.3, 0.0], duration_s=0.5)
            shadow_goals = [g for g in emu.goal_log if g.servo_id == 3]
            assert shadow_goals and shadow_goals[-1].addressed_id == 2   # it follows its master now
        finally:
            arm.close()
        assert emu.errors == []
    finally:
        emu.stop()


def test_a_shadow_with_the_wrong_drive_mode_is_not_linked():
    emu = ServoChainEmulator.px150(configured=True)
    emu.servos[5].set("drive_mode", 4)  # reverse bit missing: it would turn against its master
    try:
        arm = _connect(emu, configure=False)
        try:
            assert list(arm.unlinked_shadows) == [5] and "Drive Mode 4, not 5" in arm.unlinked_shadows[5]
            with pytest.raises(DriverError, match="not linked"):
                arm.sleep(duration_s=0.5)
        finally:
            arm.close()
    finally:
        emu.stop()


@pytest.mark.parametrize("level", [1, 0])
def test_status_return_level_is_read_and_set_at_connect(level):
    """Level 1 answers PING and READ but not WRITE; level 0 only PING. Connect sets 2 on every
    servo (with an event) and the arm works."""
    emu = ServoChainEmulator.px150(configured=True, status_return_level=level)
    try:
        arm = _connect(emu)
        try:
            assert [emu.register(s.id, "status_return_level") for s in TABLE.servos] == [2] * 8
            noted = {e.servo_id for e in arm.events if e.kind == "status return level"}
            assert noted >= {s.id for s in TABLE.masters}  # a write to a master reaches its shadow too
            assert arm.move([0.0, -0.5, 0.5, 0.3, 0.0], duration_s=0.3)
        finally:
            arm.close()
    finally:
        emu.stop()


def test_profile_velocity_range_of_the_time_based_profile():
    """The servo refuses Profile Velocity 32760 (above 32737 ms); the driver never sends it."""
    with start_sim_arm(configured=True) as (arm, emu):
        arm._free_port()
        result, error = arm._ph.write4ByteTxRx(arm._port, 1, ADDR_PROFILE_VELOCITY, 32760)
        assert result == COMM_SUCCESS and error & 0x7F == P.ERR_DATA_LIMIT
        result, error = arm._ph.write4ByteTxRx(arm._port, 1, ADDR_PROFILE_VELOCITY, MAX_TIME_PROFILE_MS)
        assert result == COMM_SUCCESS and error == 0
        n = len(emu.goal_log)
        with pytest.raises(InputError, match="32.737"):
            arm.move(TABLE.poses["home"], duration_s=32.76)
        assert len(emu.goal_log) == n


def test_a_refused_goal_is_a_failure():
    """Servo 1 left in the velocity-based profile (drive mode 0): Profile Velocity 500 means a
    speed above its Velocity Limit there, so the servo refuses the whole write of the Sync Write
    (which has no status packet). The driver reads the goal back and raises instead of waiting."""
    emu = ServoChainEmulator.px150(configured=True)
    emu.servos[1].set("drive_mode", 0)
    try:
        arm = _connect(emu, configure=False)
        try:
            with pytest.raises(DriverError, match="servo 1 .waist. refused the goal"):
                arm.move([0.3, -0.5, 0.5, 0.3, 0.0], duration_s=0.5, wait=True)
            assert emu.register(1, "profile_velocity") != 500
        finally:
            arm.close()
    finally:
        emu.stop()


def test_operating_modes_are_those_of_the_xl430(tmp_path):
    assert OPERATING_MODES == {"velocity": 1, "position": 3, "extended_position": 4, "pwm": 16}
    import json
    from pathlib import Path

    data = json.loads(Path(TABLE.source).read_text())
    data["servos"][0]["operating_mode"] = "current"
    bad = tmp_path / "servos.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(RobotModelError, match="unknown operating mode 'current'"):
        ServoTable.load(bad)
    with start_sim_arm(configured=True) as (arm, emu):
        arm.torque(False)
        arm._free_port()
        result, error = arm._ph.write1ByteTxRx(arm._port, 7, 11, 0)  # current mode: not on an XL430
        assert result == COMM_SUCCESS and error & 0x7F == P.ERR_DATA_LIMIT
        assert emu.register(7, "operating_mode") == 3


class ManualClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_injected_clock_makes_the_profile_exact():
    """With a manual clock the emulated mechanics advance only when the test says so: a 1 s
    time-based move is exactly at its trapezoid's midpoint after 0.5 s, at the goal after 1 s."""
    clock = ManualClock()
    emu = ServoChainEmulator.px150(configured=True, pose="home", clock=clock)
    try:
        arm = _connect(emu)
        try:
            goal = np.array([0.4, 0.0, 0.0, 0.0, 0.0])
            assert arm.move(goal, duration_s=1.0, accel_fraction=0.25, wait=False)
            T, Ta = trapezoid_times(0.4, True, 1000, 250, TABLE.velocity_limit)
            assert (T, Ta) == (1.0, 0.25)
            start = emu.joint_angle("waist")
            clock.t += 0.5
            target = float(TABLE.ticks_to_rad(TABLE.rad_to_ticks(0.4)))
            mid = emu.joint_angle("waist")
            assert mid == pytest.approx(start + 0.5 * (target - start), abs=1e-9)  # symmetric trapezoid
            clock.t += 0.5
            end = emu.joint_angle("waist")
            assert end == pytest.approx(target, abs=1e-9)
            assert arm.wait_until_reached(goal, timeout_s=2.0)
        finally:
            arm.close()
    finally:
        emu.stop()
    assert math.isfinite(end)
