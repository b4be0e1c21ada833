"""The XL430-W250 chain emulator, byte by byte over its pty (raw client) and through dynamixel-sdk."""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler

from vinejax.drivers import protocol as P
from vinejax.drivers.arm import open_port
from vinejax.drivers.servos import ServoTable
from vinejax.sim.emulator import ServoChainEmulator
from vinejax.sim.physics import Trajectory, trapezoid_times


class RawClient:
    """Writes instruction packets to the emulator's pty and collects whole status packets."""

    def __init__(self, path: str):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.reader = P.PacketReader()

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)

    def receive(self, n: int = 1, timeout: float = 1.0) -> list[P.Packet]:
        out: list[P.Packet] = []
        deadline = time.monotonic() + timeout
        while len(out) < n:
            while (pkt := self.reader.next_packet()) is not None:
                out.append(pkt)
            if len(out) >= n:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                break
            r, _, _ = select.select([self.fd], [], [], left)
            if r:
                self.reader.feed(os.read(self.fd, 4096))
        return out

    def request(self, dxl_id: int, inst: int, params: bytes = b"", n: int = 1, timeout: float = 1.0) -> list[P.Packet]:
        self.send(P.instruction_packet(dxl_id, inst, params))
        return self.receive(n, timeout)

    def silence(self, wait: float = 0.1) -> bool:
        """True if nothing arrives within ``wait`` s."""
        r, _, _ = select.select([self.fd], [], [], wait)
        return not r and self.reader.pending == 0

    def close(self) -> None:
        os.close(self.fd)


def read_params(addr: int, size: int) -> bytes:
    return P.le_bytes(addr, 2) + P.le_bytes(size, 2)


def write_params(addr: int, value: int, size: int) -> bytes:
    return P.le_bytes(addr, 2) + P.le_bytes(value, size)


class ManualClock:
    """The emulator's time source in these tests: the mechanics move only when a test advances
    it (``emu.clock.advance(s)``), so a loaded machine cannot change what a test sees."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds


@pytest.fixture
def emu():
    e = ServoChainEmulator.px150(clock=ManualClock())
    e.start()
    yield e
    e.stop()
    assert e.errors == []


@pytest.fixture
def client(emu):
    c = RawClient(emu.port)
    yield c
    c.close()


def test_manual_ping_vector_byte_exact(emu, client):
    # configure servo 1 as the manual's example device (model 0x0406, firmware 0x26)
    emu.servos[1].set("model_number", 0x0406)
    emu.servos[1].set("firmware_version", 0x26)
    client.send(bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E"))
    client.receive(1)
    raw = P.status_packet(1, 0, bytes([0x06, 0x04, 0x26]))
    assert raw == bytes.fromhex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")
    # read what the emulator put on the wire, raw
    client.send(bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E"))
    r, _, _ = select.select([client.fd], [], [], 1.0)
    assert r
    time.sleep(0.02)
    assert os.read(client.fd, 100) == raw


def test_manual_read_vector_returns_present_position(emu, client):
    client.send(bytes.fromhex("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"))
    (pkt,) = client.receive(1)
    assert pkt.crc_ok and pkt.error == 0 and len(pkt.params) == 4
    assert P.le_value(pkt.params, signed=True) == emu.register(1, "present_position") == 2048


def test_reply_only_after_the_whole_request(emu, client):
    pkt = P.instruction_packet(4, P.READ, read_params(132, 4))
    client.send(pkt[:7])
    assert client.silence(0.1)
    client.send(pkt[7:])
    (reply,) = client.receive(1)
    assert reply.dxl_id == 4 and reply.error == 0


def test_broadcast_ping_answers_in_id_order(client):
    replies = client.request(P.BROADCAST_ID, P.PING, n=8)
    assert [r.dxl_id for r in replies] == list(range(1, 9))
    assert all(P.le_value(r.params[:2]) == 1060 for r in replies)


def test_unknown_id_is_silent(client):
    client.send(P.instruction_packet(42, P.PING))
    assert client.silence(0.1)


def test_eeprom_write_needs_torque_off(emu, client):
    (r,) = client.request(1, P.WRITE, write_params(64, 1, 1))  # torque on
    assert r.error == 0
    (r,) = client.request(1, P.WRITE, write_params(10, 4, 1))  # drive mode (EEPROM)
    assert r.error == P.ERR_ACCESS
    assert emu.register(1, "drive_mode") == 0
    client.request(1, P.WRITE, write_params(64, 0, 1))
    (r,) = client.request(1, P.WRITE, write_params(10, 4, 1))
    assert r.error == 0 and emu.register(1, "drive_mode") == 4


def test_control_table_errors(emu, client):
    (r,) = client.request(1, P.WRITE, write_params(132, 5, 4))  # present position is read-only
    assert r.error == P.ERR_ACCESS
    (r,) = client.request(1, P.WRITE, write_params(117, 5, 2))  # middle of Goal Position
    assert r.error == P.ERR_ACCESS
    (r,) = client.request(1, P.WRITE, write_params(116, 5, 2))  # half of Goal Position
    assert r.error == P.ERR_DATA_LENGTH
    (r,) = client.request(1, P.READ, read_params(140, 20))  # past the end of the table
    assert r.error == P.ERR_DATA_RANGE
    (r,) = client.request(1, P.ACTION)  # not modelled: instruction error
    assert r.error == P.ERR_INSTRUCTION


def test_goal_outside_position_limits_is_refused_but_logged(emu, client):
    client.request(2, P.WRITE, write_params(64, 0, 1))
    client.request(2, P.WRITE, write_params(52, 762, 4))  # min position limit
    (r,) = client.request(2, P.WRITE, write_params(116, 100, 4))
    assert r.error == P.ERR_DATA_LIMIT
    assert emu.register(2, "goal_position") != 100
    assert 100 in emu.goals(2)  # it reached the bus: the log says so


def test_bad_request_crc_is_answered_with_crc_error(client):
    pkt = P.instruction_packet(3, P.READ, read_params(132, 4))
    client.send(pkt[:-1] + bytes([pkt[-1] ^ 0xFF]))
    (r,) = client.receive(1)
    assert r.dxl_id == 3 and r.error == P.ERR_CRC


def test_secondary_id_executes_but_never_replies(emu, client):
    # torque on both shoulder servos, then a WRITE to ID 2 moves the shadow (secondary ID 2) too
    for sid in (2, 3):
        client.request(sid, P.WRITE, write_params(64, 1, 1))
    goal = emu.register(2, "present_position") + 100
    client.send(P.instruction_packet(2, P.WRITE, write_params(116, goal, 4)))
    replies = client.receive(2, timeout=0.3)
    assert [r.dxl_id for r in replies] == [2]  # only the master answers
    assert emu.register(3, "goal_position") == goal
    assert [g.servo_id for g in emu.goal_log if g.addressed_id == 2] == [2, 3]
    # a READ addressed to ID 2 is answered once, by servo 2
    replies = client.request(2, P.READ, read_params(132, 4), n=2, timeout=0.3)
    assert [r.dxl_id for r in replies] == [2]


def test_sync_write_reaches_shadow_and_sync_read_keeps_list_order(emu, client):
    body = read_params(116, 4)[:2] + P.le_bytes(4, 2)
    for sid, goal in ((2, 2100), (4, 2000)):
        body += bytes([sid]) + P.le_bytes(goal, 4)
    client.send(P.instruction_packet(P.BROADCAST_ID, P.SYNC_WRITE, body))
    assert client.silence(0.1)  # Sync Write has no status packets
    assert emu.register(3, "goal_position") == 2100 and emu.register(5, "goal_position") == 2000
    replies = client.request(P.BROADCAST_ID, P.SYNC_READ, read_params(116, 4) + bytes([5, 1, 4]), n=3)
    assert [r.dxl_id for r in replies] == [5, 1, 4]
    assert [P.le_value(r.params) for r in replies] == [2000, 2048, 2000]


def test_torque_on_holds_and_time_based_profile_reaches_goal(emu, client):
    client.request(1, P.WRITE, write_params(10, 4, 1))  # time-based profile
    client.request(1, P.WRITE, write_params(64, 1, 1))
    assert emu.register(1, "goal_position") == emu.register(1, "present_position")  # no jump
    client.request(1, P.WRITE, write_params(112, 600, 4))  # move time 600 ms
    client.request(1, P.WRITE, write_params(108, 150, 4))
    client.request(1, P.WRITE, write_params(116, 2548, 4))
    assert emu.register(1, "moving") == 1
    assert emu.joints["waist"].traj.duration == pytest.approx(0.6) and emu.joints["waist"].traj.accel == pytest.approx(0.15)
    emu.clock.advance(0.8)
    assert emu.register(1, "present_position") == 2548 and emu.register(1, "moving") == 0
    assert emu.joint_angle("waist") == pytest.approx(500 * 2 * math.pi / 4096)


def test_trapezoid_in_time_closed_form():
    T, Ta = trapezoid_times(1.0, True, 2000, 500, 131)
    assert (T, Ta) == (2.0, 0.5)
    assert trapezoid_times(1.0, True, 2000, 1500, 131) == (2.0, 1.0)  # acceleration at most half
    tr = Trajectory(theta0=0.0, t0=0.0, theta1=1.0, duration=T, accel=Ta)
    v = 1.0 / (T - Ta)
    assert tr.at(Ta)[0] == pytest.approx(0.5 * v * Ta)
    assert tr.at(T / 2)[0] == pytest.approx(0.5)  # symmetric
    assert tr.at(1.0)[1] == pytest.approx(v)
    assert tr.at(T - Ta / 2)[1] == pytest.approx(v / 2)
    assert tr.at(T + 1)[:3] == (1.0, 0.0, False)
    # a move too fast for the velocity limit (131 x 0.229 rpm) is stretched
    T2, _ = trapezoid_times(3.0, True, 100, 0, 131)
    assert T2 == pytest.approx(3.0 / (131 * 0.229 * 2 * math.pi / 60))


def test_velocity_based_profile_closed_form():
    speed = 100 * 0.229 * 2 * math.pi / 60  # Profile Velocity 100 = 22.9 rev/min
    assert trapezoid_times(1.0, False, 100, 0, 265) == pytest.approx((1.0 / speed, 0.0))
    acc = 50 * 214.577 * 2 * math.pi / 3600  # Profile Acceleration 50 (214.577 rev/min² units)
    T, Ta = trapezoid_times(1.0, False, 100, 50, 265)
    assert Ta == pytest.approx(speed / acc) and T == pytest.approx(1.0 / speed + speed / acc)
    T, Ta = trapezoid_times(0.01, False, 100, 50, 265)  # too short to reach the speed: a triangle
    assert Ta == pytest.approx(math.sqrt(0.01 / acc)) and T == pytest.approx(2 * Ta)


def test_broadcast_write_and_status_return_level(emu, client):
    client.send(P.instruction_packet(P.BROADCAST_ID, P.WRITE, write_params(65, 1, 1)))  # every LED on
    assert client.silence(0.1)
    assert all(emu.register(i, "led") == 1 for i in range(1, 9))
    client.request(2, P.WRITE, write_params(68, 1, 1))  # status return level 1: PING and READ only
    client.send(P.instruction_packet(2, P.WRITE, write_params(65, 0, 1)))
    assert client.silence(0.1) and emu.register(2, "led") == 0
    (r,) = client.request(2, P.READ, read_params(65, 1))
    assert r.params == b"\x00"


def test_reverse_mode_and_homing_offset_change_the_reading(emu, client):
    theta = emu.joint_angle("wrist_angle")  # sleep pose: 0.8 rad
    ticks = lambda: P.le_value(client.request(6, P.READ, read_params(132, 4))[0].params, signed=True)
    mirrored = ticks()  # the servo is mounted mirrored: without the reverse bit it reads -theta
    assert mirrored == round(2048 - theta * 4096 / (2 * math.pi))
    client.request(6, P.WRITE, write_params(10, 1, 1))
    assert ticks() == round(2048 + theta * 4096 / (2 * math.pi))
    client.request(6, P.WRITE, write_params(20, -30, 4))
    assert ticks() == round(2048 + theta * 4096 / (2 * math.pi)) - 30


def test_signed_load_and_velocity_registers(emu, client):
    # the shoulder rests at -1.8 rad: gravity load is negative, sent as two's complement
    client.request(2, P.WRITE, write_params(64, 1, 1))
    (r,) = client.request(2, P.READ, read_params(126, 2))
    raw = P.le_value(r.params)
    assert raw > 32767 and P.to_signed(raw, 2) == emu.register(2, "present_load") < 0
    # moving the waist in the negative direction gives a negative Present Velocity
    client.request(1, P.WRITE, write_params(10, 4, 1))
    client.request(1, P.WRITE, write_params(64, 1, 1))
    client.request(1, P.WRITE, write_params(112, 2000, 4))
    client.request(1, P.WRITE, write_params(116, 1048, 4))
    emu.clock.advance(0.3)
    (r,) = client.request(1, P.READ, read_params(128, 4))
    assert P.to_signed(P.le_value(r.params), 4) < 0


def test_gripper_pwm_moves_to_its_stop_and_stalls_on_an_object(emu, client):
    table = ServoTable.load()
    client.request(8, P.WRITE, write_params(11, 16, 1))  # PWM mode
    client.request(8, P.WRITE, write_params(64, 1, 1))
    emu.set_gripper_obstacle(0.022)
    client.request(8, P.WRITE, write_params(100, -300, 2))
    emu.clock.advance(1.2)
    finger = table.gripper.finger_from_angle(float(table.ticks_to_rad(emu.register(8, "present_position"))))
    assert finger == pytest.approx(0.022, abs=2e-4)
    assert emu.register(8, "present_load") == round(-300 * 1000 / 885)  # stalled: full PWM load
    emu.set_gripper_obstacle(None)
    emu.clock.advance(0.6)
    lo = table.gripper.finger_limits_m[0]
    finger = table.gripper.finger_from_angle(float(table.ticks_to_rad(emu.register(8, "present_position"))))
    assert finger == pytest.approx(lo - 0.0005, abs=2e-4)  # the mechanical stop just past the limit
    (r,) = client.request(8, P.WRITE, write_params(100, 900, 2))  # beyond the PWM limit 885
    assert r.error == P.ERR_DATA_LIMIT


def test_overload_drops_torque_sets_alert_until_reboot(emu, client):
    client.request(4, P.WRITE, write_params(64, 1, 1))
    emu.boot_s = 0.4
    emu.inject_overload(4)
    (r,) = client.request(4, P.READ, read_params(70, 1))
    assert r.error & P.ALERT_BIT and r.params[0] == 1 << P.HW_OVERLOAD
    assert emu.register(4, "torque_enable") == 0
    client.request(4, P.WRITE, write_params(64, 1, 1))  # cannot re-enable while shut down
    assert emu.register(4, "torque_enable") == 0
    (r,) = client.request(4, P.REBOOT)
    assert r.error & P.ALERT_BIT  # the acknowledgement still carries the alert
    assert client.request(4, P.PING, timeout=0.03) == []  # booting
    emu.clock.advance(0.5)
    (r,) = client.request(4, P.READ, read_params(70, 1))
    assert r.error == 0 and r.params[0] == 0


def test_overheating_sets_bit_and_temperature(emu, client):
    emu.inject_overheating(6)
    (r,) = client.request(6, P.READ, read_params(146, 1))
    assert r.error & P.ALERT_BIT and r.params[0] > 72
    assert emu.register(6, "hardware_error_status") == 1 << P.HW_OVERHEATING


def test_silent_servo_corrupt_crc_and_slow_bus(emu, client):
    emu.set_silent(5)
    client.send(P.instruction_packet(5, P.PING))
    assert client.silence(0.1)
    emu.set_silent(5, False)
    emu.corrupt_crc(7, count=1)
    (r,) = client.request(7, P.PING)
    assert not r.crc_ok
    (r,) = client.request(7, P.PING)
    assert r.crc_ok
    emu.set_bus_delay(0.15)
    client.send(P.instruction_packet(1, P.PING))
    assert client.silence(0.1)  # not yet
    (r,) = client.receive(1, timeout=1.0)
    assert r.dxl_id == 1


def test_dynamixel_sdk_talks_to_the_emulator(emu):
    port = open_port(emu.port)
    try:
        ph = PacketHandler(2.0)
        model, result, error = ph.ping(port, 3)
        assert (model, result, error) == (1060, COMM_SUCCESS, 0)
        result, error = ph.write4ByteTxRx(port, 3, 20, P.to_unsigned(-77, 4))  # homing offset
        assert (result, error) == (COMM_SUCCESS, 0)
        value, result, _ = ph.read4ByteTxRx(port, 3, 20)
        assert P.to_signed(value, 4) == -77  # the SDK returns 4-byte reads unsigned
        emu.set_silent(3)
        _, result, _ = ph.ping(port, 3)
        assert result == COMM_RX_TIMEOUT
    finally:
        port.closePort()


def test_configured_px150_has_calibrated_shadows():
    e = ServoChainEmulator.px150(configured=True)
    for master, shadow in ((2, 3), (4, 5)):
        assert e.register(master, "present_position") == e.register(shadow, "present_position")
    assert e.register(6, "drive_mode") == 5 and e.register(8, "operating_mode") == 16


def test_stop_releases_thread_and_file_descriptors():
    before = {t.ident for t in threading.enumerate()}
    e = ServoChainEmulator.px150()
    e.start()
    fds = (e._master_fd, e._slave_fd, e._wake_r, e._wake_w)
    assert e.running
    e.stop()
    e.stop()  # idempotent
    assert not e.running
    assert {t.ident for t in threading.enumerate()} <= before
    for fd in fds:
        with pytest.raises(OSError):
            os.fstat(fd)
