"""The PincherX 150 over dynamixel-sdk (Protocol 2.0): connect, move, read state, gripper, faults.

    arm = PincherArm.connect("/dev/ttyUSB0")      # or the emulator's pty (vinejax.sim.arm)
    arm.move([0.0, -0.3, 0.4, 0.2, 0.0], duration_s=1.5)   # one Sync Write; True if reached
    s = arm.read_state()                            # one Sync Read: position/velocity/load (5,)
    arm.close_gripper(); arm.open_gripper()
    arm.close()                                     # the arm keeps holding (torque stays on)

Every goal is checked by :class:`~vinejax.drivers.safety.GoalGuard` (joint limits, table plane,
along the path) before a byte is sent; a refused goal raises LimitError. A status packet with the
alert bit, a servo that does not answer or keeps sending corrupt packets raises ServoFault with
the servo's ID, its name and the reason.

Units: joint angles rad (URDF convention), velocities rad/s, load as a signed fraction of the
servo's maximum torque (−1..1), gripper as the finger position in m from the gripper centre
(0.015 closed … 0.037 open).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from dynamixel_sdk.protocol2_packet_handler import (
    INST_READ,
    INST_WRITE,
    PKT_ERROR,
    PKT_ID,
    PKT_INSTRUCTION,
    PKT_LENGTH_H,
    PKT_LENGTH_L,
    PKT_PARAMETER0,
)

from vinejax.checks import float_array
from vinejax.drivers import protocol as P
from vinejax.drivers.safety import GoalGuard, GuardUnavailable
from vinejax.drivers.servos import ServoSpec, ServoTable
from vinejax.drivers.xl430 import (
    ADDR_DRIVE_MODE,
    ADDR_GOAL_POSITION,
    ADDR_GOAL_PWM,
    ADDR_HARDWARE_ERROR,
    ADDR_HOMING_OFFSET,
    ADDR_MAX_POSITION,
    ADDR_MIN_POSITION,
    ADDR_MOVING_STATUS,
    ADDR_OPERATING_MODE,
    ADDR_PRESENT_LOAD,
    ADDR_PRESENT_POSITION,
    ADDR_PRESENT_VOLTAGE,
    ADDR_PROFILE_ACCELERATION,
    ADDR_RETURN_DELAY,
    ADDR_SECONDARY_ID,
    ADDR_STATUS_RETURN_LEVEL,
    ADDR_TORQUE_ENABLE,
    ADDR_VELOCITY_LIMIT,
    MAX_TIME_PROFILE_MS,
    RPM_UNIT,
    STATUS_RETURN_ALL,
)
from vinejax.errors import (
    DriverError,
    InputError,
    LimitError,
    RobotModelError,
    ServoFault,
)

log = logging.getLogger(__name__)

STATE_LENGTH = 12  # load 126/2, velocity 128/4, position 132/4
MOVE_LENGTH = 12  # profile acceleration 108/4, profile velocity 112/4, goal position 116/4

#: Pauses between the tries of a transaction that failed (a busy host can miss the SDK's ~34 ms
#: reply window once or twice; a servo that is really gone fails all of them).
RETRY_PAUSES_S = (0.005, 0.02, 0.05)
#: Pause before servos that did not answer PING at connect are pinged once more (when others
#: answered): a busy host must not report a servo missing that is there.
PING_AGAIN_PAUSE_S = 0.2
# Opening the PWM-driven gripper to a width (open_gripper(finger_m=...)).
_GRIPPER_LEAD_TICKS = 60  # the full-PWM pass stops 5.3° short of the width ...
_GRIPPER_TOL_TICKS = 4  # ... and the fine passes aim within 0.35° (about 0.1 mm of finger)
_GRIPPER_PASSES = 5
_GRIPPER_MIN_PWM = 30  # 3.4 %: below this an XL430 barely turns the gripper linkage


@dataclass(frozen=True)
class ArmState:
    """One Sync Read of the arm.

    position, velocity, load: (5,) in ``PincherArm.joint_names`` order; rad, rad/s, fraction of
    maximum torque (signed). gripper: finger position (m); gripper_load: fraction (signed);
    stamp: time.monotonic() of the read; ticks: (6,) raw present positions of the arm masters and
    the gripper.
    """

    position: np.ndarray
    velocity: np.ndarray
    load: np.ndarray
    gripper: float
    gripper_load: float = 0.0
    stamp: float = 0.0
    ticks: np.ndarray = field(default_factory=lambda: np.zeros(6, dtype=np.int64))


@dataclass(frozen=True)
class DriverEvent:
    """Something the driver noticed and handled (a retried read, a reboot, a re-configuration)."""

    t: float
    servo_id: int | None
    name: str
    kind: str
    detail: str


@dataclass(frozen=True)
class PingResult:
    servo_id: int
    name: str
    model_number: int | None  # None: no answer

    @property
    def answered(self) -> bool:
        return self.model_number is not None


def _result_reason(result: int) -> str:
    if result == COMM_RX_TIMEOUT:
        return "no status packet (servo not answering, or the bus is too slow)"
    if result == COMM_RX_CORRUPT:
        return "corrupt status packet (CRC mismatch or truncated)"
    return f"communication failed (dynamixel-sdk result {result})"


def open_port(port: str, baud: int = 1_000_000) -> PortHandler:
    """Open a serial port with dynamixel-sdk; DriverError with one line if it cannot be opened."""
    handler = PortHandler(port)
    try:
        ok = handler.openPort()
    except Exception as e:  # serial.SerialException and OSError from pyserial
        raise DriverError(f"cannot open serial port {port}: {e}") from None
    if not ok:
        raise DriverError(f"cannot open serial port {port}")
    try:
        ok = handler.setBaudRate(int(baud))
    except Exception as e:
        handler.closePort()
        raise DriverError(f"cannot set {baud} baud on {port}: {e}") from None
    if not ok:
        handler.closePort()
        raise DriverError(f"baud rate {baud} is not supported on {port}")
    return handler


def scan(port: str, baud: int = 1_000_000, table: ServoTable | None = None) -> list[PingResult]:
    """Ping every servo of the table on ``port`` (nothing is written). DriverError if the port does not open."""
    table = table or ServoTable.load()
    handler = open_port(port, baud)
    try:
        ph = PacketHandler(2.0)
        out = []
        for s in table.servos:
            model = None
            for _ in range(2):
                m, result, _err = ph.ping(handler, s.id)
                if result == COMM_SUCCESS:
                    model = m
                    break
            out.append(PingResult(s.id, s.name, model))
        return out
    finally:
        handler.closePort()


class PincherArm:
    """The PincherX 150 on one Dynamixel bus. Create with :meth:`connect`."""

    def __init__(self, handler: PortHandler, table: ServoTable, guard: GoalGuard, port: str, baud: int):
        self._port = handler
        self._ph = PacketHandler(2.0)
        self.table = table
        self.guard = guard
        self.port = port
        self.baud = baud
        self.joint_names: tuple[str, ...] = table.arm_joints
        self.events: list[DriverEvent] = []
        self._lock = threading.RLock()
        self._arm = table.arm_servos
        self._grip = table.gripper_servo
        self._state_ids = [s.id for s in self._arm] + [self._grip.id]
        self._sync_state = GroupSyncRead(handler, self._ph, ADDR_PRESENT_LOAD, STATE_LENGTH)
        for sid in self._state_ids:
            self._sync_state.addParam(sid)
        self._sync_moving = GroupSyncRead(handler, self._ph, ADDR_MOVING_STATUS, 1)
        for s in self._arm:
            self._sync_moving.addParam(s.id)
        self._sync_faults = GroupSyncRead(handler, self._ph, ADDR_HARDWARE_ERROR, 1)
        for sid in table.ids:
            self._sync_faults.addParam(sid)
        self._sync_goal = GroupSyncRead(handler, self._ph, ADDR_PROFILE_ACCELERATION, MOVE_LENGTH)
        for s in self._arm:
            self._sync_goal.addParam(s.id)
        g = table.gripper
        lo, hi = g.finger_limits_m
        self._grip_closed_ticks = int(table.rad_to_ticks(g.angle_from_finger(lo)))
        self._grip_open_ticks = int(table.rad_to_ticks(g.angle_from_finger(hi)))
        self.gripper_holding = False
        self.configured = True  # False when connect(configure=False) found EEPROM differences
        #: Why each shadow is not verified to follow its master (empty: all linked); moves are
        #: refused while it is not empty.
        self.unlinked_shadows: dict[int, str] = {}
        self._closed = False

    # ------------------------------------------------------------------------------------------
    # connect / close
    # ------------------------------------------------------------------------------------------
    @classmethod
    def connect(cls, port: str, baud: int = 1_000_000, *, table: ServoTable | None = None,
                table_z: float = 0.0, clearance_m: float = 0.005, configure: bool = True,
                torque_on: bool = True, guard: GoalGuard | None = None) -> "PincherArm":
        """Open ``port``, ping all servos and (``configure``) bring them into the driver's set-up.

        Set-up: servos whose EEPROM differs from servos.json (return delay, drive mode with the
        time-based profile bit, operating mode — position for the arm, PWM for the gripper —
        secondary ID, velocity limit, position limits) get torque off and are rewritten, masters
        before shadows (a shadow also executes what is sent to its master's ID); latched hardware
        errors are cleared by REBOOT; shadows are calibrated through Homing Offset so they read what
        their master reads. An arm that is already set up is not touched (no torque drop). Then
        (``torque_on``) every servo holds its present position.

        ``table_z``/``clearance_m``: the table plane (base-frame z, m) and the margin every part of
        the arm's URDF collision model keeps above it (``guard``: a ready goal guard instead).
        Raises DriverError (port, no answer, wrong model), GuardUnavailable (no robot model to
        check goals with: the arm would not move) or ServoFault.
        """
        table = table or ServoTable.load()
        if guard is None:
            try:
                guard = GoalGuard.for_px150(table, table_z=table_z, clearance_m=clearance_m)
            except RobotModelError as e:
                raise GuardUnavailable(f"cannot check goals against the robot model ({e}); refusing to move") from None
        guard.warm_up()  # compile the FK now, not in the middle of the first move
        handler = open_port(port, baud)
        arm = cls(handler, table, guard, port, baud)
        try:
            arm._ping_all()
            arm._ensure_status_return_level()
            if configure:
                arm._configure()
            else:
                diffs = arm._eeprom_differences()
                if diffs:
                    arm.configured = False
                    arm._event(None, "not configured", f"EEPROM differs from servos.json on servos {sorted(diffs)}; "
                               "positions of reversed servos may read mirrored until a configuring connect", logging.INFO)
            arm._verify_shadows()
            if torque_on:
                arm.torque(True)
        except BaseException:
            handler.closePort()
            arm._closed = True
            raise
        return arm

    def close(self) -> None:
        """Close the port. Torque is left as it is, so the arm keeps holding its pose."""
        with self._lock:
            if not self._closed:
                try:
                    self._port.closePort()
                finally:
                    self._closed = True

    def __enter__(self) -> "PincherArm":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------
    # low-level transactions (all through dynamixel-sdk)
    # ------------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise DriverError(f"the arm on {self.port} is closed")

    def _event(self, servo_id: int | None, kind: str, detail: str, level: int = logging.WARNING) -> None:
        name = self.table.joint_of(servo_id) if servo_id is not None else ""
        self.events.append(DriverEvent(time.monotonic(), servo_id, name, kind, detail))
        if len(self.events) > 1000:  # a long run: keep the recent ones
            del self.events[:100]
        log.log(level, "servo %s (%s): %s: %s", servo_id, name, kind, detail)

    def _free_port(self) -> None:
        """dynamixel-sdk marks the port busy from a request until its reply is parsed; an exception
        (Ctrl-C, a timeout in our code) in between would leave it busy forever. Transactions here
        run under ``self._lock``, so clearing the mark before each one is safe."""
        self._port.is_using = False

    def _fault(self, servo_id: int, reason: str, hardware_bits: int = 0) -> ServoFault:
        return ServoFault(servo_id, self.table.joint_of(servo_id), reason, hardware_bits)

    def _exchange(self, tx: list[int], n_params: int) -> tuple[list[int], int, int]:
        """Send one instruction packet and take its status packet: ``(params, sdk result, error
        byte)``. A status packet that does not carry exactly ``n_params`` parameters (the late
        reply to an earlier request: status packets carry no address) counts as corrupt."""
        self._free_port()
        rx, result, error = self._ph.txRxPacket(self._port, tx)
        if result != COMM_SUCCESS:
            return [], result, 0
        if (rx[PKT_LENGTH_L] | rx[PKT_LENGTH_H] << 8) != n_params + 4:  # instruction, error, CRC
            return [], COMM_RX_CORRUPT, 0
        return list(rx[PKT_PARAMETER0 + 1: PKT_PARAMETER0 + 1 + n_params]), COMM_SUCCESS, rx[PKT_ERROR]

    def _retry_pause(self, servo_id: int, what: str, attempt: int, result: int, pause: float) -> None:
        """After a failed try: note it, wait, then drop whatever arrived meanwhile (a late reply)."""
        self._event(servo_id, "retry", f"{what} try {attempt + 1}: {_result_reason(result)}")
        time.sleep(pause)
        self._port.clearPort()

    def _try_read(self, servo_id: int, addr: int, size: int) -> tuple[bytes, int, int]:
        """READ, tried up to 3 times: ``(data, sdk result, error byte)`` of the last try."""
        tx = [0] * 14
        tx[PKT_ID], tx[PKT_LENGTH_L], tx[PKT_LENGTH_H], tx[PKT_INSTRUCTION] = servo_id, 7, 0, INST_READ
        tx[PKT_PARAMETER0: PKT_PARAMETER0 + 4] = list(P.le_bytes(addr, 2) + P.le_bytes(size, 2))
        result, error = COMM_RX_TIMEOUT, 0
        data: list[int] = []
        for attempt, pause in enumerate(RETRY_PAUSES_S):
            data, result, error = self._exchange(tx, size)
            if result == COMM_SUCCESS:
                break
            self._retry_pause(servo_id, f"READ {addr}/{size}", attempt, result, pause)
        return bytes(data), result, error

    def _read(self, servo_id: int, addr: int, size: int) -> bytes:
        """READ, tried up to 3 times; ServoFault on failure or a status error."""
        data, result, error = self._try_read(servo_id, addr, size)
        if result != COMM_SUCCESS:
            raise self._fault(servo_id, _result_reason(result))
        if error & 0x7F:
            raise self._fault(servo_id, f"READ {addr}/{size} refused: {P.describe_status_error(error)}")
        return bytes(data)

    def _write(self, servo_id: int, addr: int, value: int, size: int) -> int:
        """WRITE with status, tried up to 3 times (writes here are idempotent); returns the error
        byte's alert bit. ServoFault on failure or a refused write."""
        tx = [0] * (size + 12)
        tx[PKT_ID], tx[PKT_LENGTH_L], tx[PKT_LENGTH_H], tx[PKT_INSTRUCTION] = servo_id, size + 5, 0, INST_WRITE
        tx[PKT_PARAMETER0: PKT_PARAMETER0 + 2 + size] = list(P.le_bytes(addr, 2) + P.le_bytes(value, size))
        result, error = COMM_RX_TIMEOUT, 0
        for attempt, pause in enumerate(RETRY_PAUSES_S):
            _, result, error = self._exchange(tx, 0)
            if result == COMM_SUCCESS:
                break
            self._retry_pause(servo_id, f"WRITE {addr}/{size}", attempt, result, pause)
        if result != COMM_SUCCESS:
            raise self._fault(servo_id, _result_reason(result))
        if error & 0x7F:
            raise self._fault(servo_id, f"WRITE {value} to address {addr} refused: {P.describe_status_error(error)}")
        return error & P.ALERT_BIT

    def _read_value(self, servo_id: int, addr: int, size: int, signed: bool = False) -> int:
        return P.le_value(self._read(servo_id, addr, size), signed=signed)

    def _sync_read(self, group: GroupSyncRead, ids: list[int], size: int) -> tuple[dict[int, bytes], dict[int, int], dict[int, int]]:
        """One Sync Read: (data per ID, error byte per ID, failed ID -> sdk result).

        GroupSyncRead sends the request; the status packets are taken in ID-list order with the
        SDK's rxPacket so the error byte (alert bit) of each one is kept; a packet from another ID
        or of another length than ``size`` (a late reply) fails the read.
        """
        data: dict[int, bytes] = {}
        errors: dict[int, int] = {}
        failed: dict[int, int] = {}
        self._free_port()
        result = group.txPacket()
        if result != COMM_SUCCESS:
            return data, errors, {ids[0]: result}
        for sid in ids:
            rx, result = self._ph.rxPacket(self._port, False)
            if result == COMM_SUCCESS and (rx[PKT_ID] != sid or (rx[PKT_LENGTH_L] | rx[PKT_LENGTH_H] << 8) != size + 4):
                result = COMM_RX_CORRUPT
            if result != COMM_SUCCESS:
                failed[sid] = result
                break  # later packets are unusable after a lost one; they get flushed
            data[sid] = bytes(rx[PKT_PARAMETER0 + 1: PKT_PARAMETER0 + 1 + size])
            errors[sid] = rx[PKT_ERROR]
        self._port.is_using = False
        return data, errors, failed

    def _robust_sync_read(self, group: GroupSyncRead, ids: list[int], addr: int, size: int) -> tuple[dict[int, bytes], dict[int, int]]:
        """Sync Read; on a failure, find the culprit with single READs (each retried once).

        A transient error is recorded in ``events`` and the single reads' data are used; a servo
        that keeps failing raises ServoFault with its ID and the reason.
        """
        data, errors, failed = self._sync_read(group, ids, size)
        if not failed:
            return data, errors
        sid, result = next(iter(failed.items()))
        self._event(sid, "sync read failed", _result_reason(result))
        data, errors = {}, {}
        bad: list[tuple[int, int]] = []
        for s in ids:
            payload, res, err = self._try_read(s, addr, size)
            if res != COMM_SUCCESS:
                bad.append((s, res))
                continue
            data[s], errors[s] = payload, err
        if bad:
            s, res = bad[0]
            reason = _result_reason(res)
            if len(bad) == len(ids):
                reason += f"; none of the {len(ids)} servos answered"
            elif len(bad) > 1:
                reason += "; also " + ", ".join(f"{i} ({self.table.joint_of(i)})" for i, _ in bad[1:])
            raise self._fault(s, reason)
        self._event(sid, "recovered", "single reads succeeded after the failed sync read")
        return data, errors

    # ------------------------------------------------------------------------------------------
    # set-up
    # ------------------------------------------------------------------------------------------
    def _ping_all(self) -> None:
        missing = self._ping(list(self.table.servos))
        if missing and len(missing) < len(self.table.servos):
            time.sleep(PING_AGAIN_PAUSE_S)
            missing = self._ping(missing)
        if len(missing) == len(self.table.servos):
            raise DriverError(f"no servo answers on {self.port} at {self.baud} baud "
                              "(check the power supply, the cable and the baud rate)")
        if missing:
            first = missing[0]
            others = ", ".join(f"{s.id} ({s.name})" for s in missing[1:])
            raise ServoFault(first.id, first.name, "does not answer PING" + (f"; neither do {others}" if others else ""))

    def _ping(self, servos: list[ServoSpec]) -> list[ServoSpec]:
        """PING each servo (retried); returns those that did not answer. DriverError for a wrong model."""
        missing: list[ServoSpec] = []
        for s in servos:
            model, result = None, COMM_RX_TIMEOUT
            for pause in RETRY_PAUSES_S:
                self._free_port()
                model, result, _err = self._ph.ping(self._port, s.id)
                if result == COMM_SUCCESS:
                    break
                time.sleep(pause)
            if result != COMM_SUCCESS:
                missing.append(s)
            elif model != self.table.model_number:
                raise DriverError(f"servo {s.id} ({s.name}) on {self.port} is model {model}, "
                                  f"expected {self.table.model_number} (XL430-W250)")
        return missing

    def _ensure_status_return_level(self) -> None:
        """Read every servo's Status Return Level (68) and set it to 2 where it is lower (the
        driver needs a status packet for every WRITE). Level 1 answers READ, so the value is read
        and rewritten with a write that expects no reply; level 0 answers only PING, so a servo
        whose READ fails gets the same blind write. DriverError if a servo does not take it."""
        for s in self.table.servos:
            data, result, _err = self._try_read(s.id, ADDR_STATUS_RETURN_LEVEL, 1)
            level = data[0] if result == COMM_SUCCESS else None
            if level == STATUS_RETURN_ALL:
                continue
            self._free_port()
            self._ph.write1ByteTxOnly(self._port, s.id, ADDR_STATUS_RETURN_LEVEL, STATUS_RETURN_ALL)
            time.sleep(0.002)
            data, result, _err = self._try_read(s.id, ADDR_STATUS_RETURN_LEVEL, 1)
            if result != COMM_SUCCESS or data[0] != STATUS_RETURN_ALL:
                was = "unreadable (level 0 answers only PING)" if level is None else str(level)
                raise DriverError(f"servo {s.id} ({s.name}) answers PING but its Status Return Level is {was} "
                                  f"and it did not take {STATUS_RETURN_ALL}; set address 68 to 2")
            self._event(s.id, "status return level", f"was {'unreadable' if level is None else level}, "
                        f"set to {STATUS_RETURN_ALL} so that writes are acknowledged", logging.INFO)

    def _verify_shadows(self) -> None:
        """Read back each shadow's Secondary ID and Drive Mode: a shadow follows its master only
        with Secondary ID = the master's ID and its own drive mode (reverse bit, time-based
        profile); otherwise it holds while the master moves and the two fight."""
        self.unlinked_shadows = {}
        for s in self.table.shadows:
            sec = self._read_value(s.id, ADDR_SECONDARY_ID, 1)
            mode = self._read_value(s.id, ADDR_DRIVE_MODE, 1)
            problems = []
            if sec != s.secondary_id:
                problems.append(f"Secondary ID {sec}, not {s.secondary_id}")
            if mode != s.drive_mode:
                problems.append(f"Drive Mode {mode}, not {s.drive_mode}")
            if problems:
                self.unlinked_shadows[s.id] = ", ".join(problems)
                self._event(s.id, "shadow not linked", self.unlinked_shadows[s.id])

    def _eeprom_plan(self, s: ServoSpec) -> list[tuple[int, int, int]]:
        """(address, size, value) of every EEPROM item the driver sets on servo ``s``."""
        return [
            (ADDR_RETURN_DELAY, 1, self.table.return_delay_time),
            (ADDR_DRIVE_MODE, 1, s.drive_mode),
            (ADDR_OPERATING_MODE, 1, s.operating_mode_value),
            (ADDR_SECONDARY_ID, 1, s.secondary_id if s.secondary_id is not None else 255),
            (ADDR_VELOCITY_LIMIT, 4, self.table.velocity_limit),
            (ADDR_MAX_POSITION, 4, s.max_ticks),
            (ADDR_MIN_POSITION, 4, s.min_ticks),
        ]

    def _eeprom_differences(self) -> dict[int, list[tuple[int, int, int]]]:
        diffs: dict[int, list[tuple[int, int, int]]] = {}
        for s in self.table.servos:
            block_a = self._read(s.id, ADDR_RETURN_DELAY, 4)  # 9..12
            block_b = self._read(s.id, ADDR_VELOCITY_LIMIT, 12)  # 44..55
            have = {9: block_a[0], 10: block_a[1], 11: block_a[2], 12: block_a[3],
                    44: P.le_value(block_b[0:4]), 48: P.le_value(block_b[4:8]), 52: P.le_value(block_b[8:12])}
            d = [(a, n, v) for a, n, v in self._eeprom_plan(s) if have[a] != v]
            if d:
                diffs[s.id] = d
        return diffs

    def _shadow_offsets(self) -> dict[int, int]:
        """Ticks by which each shadow's reading differs from its master's (0 when calibrated)."""
        out = {}
        for s in self.table.shadows:
            master = self.table.master(s.joint)
            pm = self._read_value(master.id, ADDR_PRESENT_POSITION, 4, signed=True)
            ps = self._read_value(s.id, ADDR_PRESENT_POSITION, 4, signed=True)
            out[s.id] = pm - ps
        return out

    def _configure(self) -> None:
        with self._lock:
            faults = self.faults()
            diffs = self._eeprom_differences()
            offsets = self._shadow_offsets()
            needs_calibration = {sid: d for sid, d in offsets.items() if abs(d) > 1}
            if not faults and not diffs and not needs_calibration:
                return  # already set up: leave torque alone
            self._event(None, "configure", f"EEPROM differs on {sorted(diffs)}, faults on "
                        f"{[f.servo_id for f in faults]}, shadow offsets {offsets}; torque off for set-up", logging.INFO)
            for s in self.table.servos:  # torque off before EEPROM writes
                self._write(s.id, ADDR_TORQUE_ENABLE, 0, 1)
            for f in faults:
                self._reboot_one(f.servo_id)
            # masters first: what is written to a master's ID also reaches its shadow
            ordered = list(self.table.masters) + list(self.table.shadows)
            for s in ordered:
                for addr, size, value in self._eeprom_plan(s):
                    current = self._read_value(s.id, addr, size)
                    if current != value:
                        self._write(s.id, addr, value, size)
            left = self._eeprom_differences()
            if left:
                raise DriverError(f"EEPROM set-up did not hold on servos {sorted(left)}: {left}")
            self._calibrate_shadows()

    def _calibrate_shadows(self) -> None:
        """Homing Offset of each shadow := its offset + (master reading − shadow reading)."""
        for s in self.table.shadows:
            master = self.table.master(s.joint)
            pm = self._read_value(master.id, ADDR_PRESENT_POSITION, 4, signed=True)
            ps = self._read_value(s.id, ADDR_PRESENT_POSITION, 4, signed=True)
            offset = self._read_value(s.id, ADDR_HOMING_OFFSET, 4, signed=True)
            if pm != ps:
                self._write(s.id, ADDR_HOMING_OFFSET, offset + (pm - ps), 4)
                self._event(s.id, "calibrated", f"homing offset {offset} -> {offset + pm - ps} to match servo {master.id}", logging.INFO)
            check = self._read_value(s.id, ADDR_PRESENT_POSITION, 4, signed=True)
            pm2 = self._read_value(master.id, ADDR_PRESENT_POSITION, 4, signed=True)
            if abs(check - pm2) > 1:
                raise ServoFault(s.id, s.name, f"shadow calibration failed: reads {check}, master {master.id} reads {pm2}")

    # ------------------------------------------------------------------------------------------
    # torque, faults, reboot
    # ------------------------------------------------------------------------------------------
    def _hold_here(self, servos: list[ServoSpec]) -> None:
        """Goal Position := Present Position (inside the limits) and Goal PWM := 0 before torque on."""
        for s in servos:
            if s.operating_mode == "pwm":
                self._write(s.id, ADDR_GOAL_PWM, 0, 2)
                continue
            present = self._read_value(s.id, ADDR_PRESENT_POSITION, 4, signed=True)
            goal = int(np.clip(present, s.min_ticks, s.max_ticks))
            self._write(s.id, ADDR_GOAL_POSITION, goal, 4)

    def torque(self, on: bool) -> None:
        """Torque on (every servo holds where it is) or off (the arm goes limp!) for all servos."""
        with self._lock:
            self._check_open()
            if on:
                # shadows' own goals first, then masters (whose goal also reaches the shadow)
                self._hold_here(list(self.table.shadows) + list(self.table.masters))
                for s in list(self.table.shadows) + list(self.table.masters):
                    self._write(s.id, ADDR_TORQUE_ENABLE, 1, 1)
                faults = self.faults()
                if faults:
                    raise faults[0]
            else:
                for s in self.table.servos:
                    self._write(s.id, ADDR_TORQUE_ENABLE, 0, 1)
                self.gripper_holding = False

    def faults(self) -> list[ServoFault]:
        """Hardware errors of all servos (shadows included), read with one Sync Read of address 70."""
        with self._lock:
            self._check_open()
            ids = list(self.table.ids)
            data, _errors = self._robust_sync_read(self._sync_faults, ids, ADDR_HARDWARE_ERROR, 1)
            out = []
            for sid in ids:
                bits = data[sid][0] and self._confirmed_hardware_error(sid, data[sid][0])
                if bits:
                    out.append(self._fault(sid, self._hardware_reason(sid, bits), bits))
            return out

    def _confirmed_hardware_error(self, sid: int, bits: int) -> int:
        """Hardware Error Status re-read by a single READ before it is reported: a status packet
        names no address, so a stray reply could pass for it. Returns the re-read value."""
        again = self._read_value(sid, ADDR_HARDWARE_ERROR, 1)
        if again != bits:
            self._event(sid, "unconfirmed", f"hardware error status read 0x{bits:02x}, re-read 0x{again:02x}")
        return again

    def _hardware_reason(self, sid: int, bits: int) -> str:
        text = f"{P.describe_hardware_error(bits)} (hardware error status 0x{bits:02x})"
        try:
            torque = self._read_value(sid, ADDR_TORQUE_ENABLE, 1)
            text += ", torque off" if torque == 0 else ", torque still on"
        except ServoFault:
            pass
        return text

    def check_faults(self) -> None:
        """Raise ServoFault for the first servo with a hardware error (all are in ``faults()``)."""
        faults = self.faults()
        if faults:
            if len(faults) > 1:
                others = ", ".join(f"{f.servo_id} ({f.joint}): {f.reason}" for f in faults[1:])
                raise ServoFault(faults[0].servo_id, faults[0].joint, f"{faults[0].reason}; also {others}",
                                 faults[0].hardware_bits)
            raise faults[0]

    def _reboot_one(self, sid: int) -> None:
        self._free_port()
        result, _error = self._ph.reboot(self._port, sid)
        if result != COMM_SUCCESS:
            raise self._fault(sid, f"REBOOT not acknowledged: {_result_reason(result)}")
        deadline = time.monotonic() + 2.0
        while True:  # the servo does not answer while it boots
            time.sleep(0.02)
            self._free_port()
            _m, result, _e = self._ph.ping(self._port, sid)
            if result == COMM_SUCCESS:
                break
            if time.monotonic() > deadline:
                raise self._fault(sid, "does not answer after REBOOT")
        self._event(sid, "rebooted", "hardware error cleared by REBOOT")

    def reboot_faulted(self, torque_on: bool = True) -> list[int]:
        """REBOOT every servo with a hardware error, then hold it where it is (``torque_on``).

        A rebooted servo has no torque until it is re-enabled, so the joint may sag for ~0.1 s.
        Returns the rebooted IDs (empty if nothing was faulted).
        """
        with self._lock:
            self._check_open()
            ids = [f.servo_id for f in self.faults()]
            for sid in ids:
                self._reboot_one(sid)
                if sid == self._grip.id:
                    self.gripper_holding = False
            if ids and torque_on:
                specs = [self.table.by_id(i) for i in ids]
                self._hold_here(specs)
                for s in specs:
                    self._write(s.id, ADDR_TORQUE_ENABLE, 1, 1)
                left = self.faults()
                if left:
                    raise left[0]
            return ids

    # ------------------------------------------------------------------------------------------
    # state
    # ------------------------------------------------------------------------------------------
    def read_state(self) -> ArmState:
        """Position, velocity and load of the arm and the gripper by one Sync Read (126, 12 bytes).

        Raises ServoFault if a status packet carries the alert bit (hardware error), or a servo does
        not answer / keeps sending corrupt packets.
        """
        with self._lock:
            self._check_open()
            data, errors = self._robust_sync_read(self._sync_state, self._state_ids, ADDR_PRESENT_LOAD, STATE_LENGTH)
            stamp = time.monotonic()
            alerted = [sid for sid in self._state_ids if errors.get(sid, 0) & P.ALERT_BIT]
            for sid in alerted:
                bits = self._read_value(sid, ADDR_HARDWARE_ERROR, 1)
                if bits:
                    raise self._fault(sid, self._hardware_reason(sid, bits), bits)
                self._event(sid, "unconfirmed", "alert bit in a status packet, hardware error status 0")
            load = np.empty(6)
            vel = np.empty(6)
            ticks = np.empty(6, dtype=np.int64)
            for k, sid in enumerate(self._state_ids):
                d = data[sid]
                load[k] = P.le_value(d[0:2], signed=True) / 1000.0
                vel[k] = P.le_value(d[2:6], signed=True) * RPM_UNIT * 2 * np.pi / 60.0
                ticks[k] = P.le_value(d[6:10], signed=True)
            pos = self.table.ticks_to_rad(ticks)
            finger = self.table.gripper.finger_from_angle(float(pos[5]))
            return ArmState(position=pos[:5], velocity=vel[:5], load=load[:5], gripper=finger,
                            gripper_load=float(load[5]), stamp=stamp, ticks=ticks)

    def read_health(self) -> dict[int, dict[str, float]]:
        """Input voltage (V), temperature (°C) and hardware error bits of every servo (single READs)."""
        with self._lock:
            self._check_open()
            out = {}
            for s in self.table.servos:
                d = self._read(s.id, ADDR_PRESENT_VOLTAGE, 3)
                bits = self._read_value(s.id, ADDR_HARDWARE_ERROR, 1)
                bits = bits and self._confirmed_hardware_error(s.id, bits)
                out[s.id] = {"voltage_v": P.le_value(d[0:2]) / 10.0, "temperature_c": float(d[2]),
                             "hardware_error": float(bits)}
            return out

    # ------------------------------------------------------------------------------------------
    # motion
    # ------------------------------------------------------------------------------------------
    def check_goal(self, q, q_from=None) -> np.ndarray:
        """The LimitError check that :meth:`move` runs (limits, table plane along the path)."""
        return self.guard.check(q, q_from)

    def move(self, q, duration_s: float = 1.5, wait: bool = True, *, tol_rad: float = 0.02,
             accel_fraction: float = 0.25, timeout_s: float = 1.0) -> bool:
        """Move the 5 arm joints to ``q`` (5,) rad in ``duration_s`` by one Sync Write of Profile
        Acceleration / Profile Velocity (time-based: ms) / Goal Position at address 108.

        Refused before anything is sent: a shadow not verified linked to its master (DriverError),
        a goal or a joint-space path from the present position that the guard refuses
        (LimitError), a duration outside the time-based profile's (0, 32.737] s (InputError). The
        duration is stretched (up to 32.737 s) if a joint would exceed the velocity limit. After
        the Sync Write the profile and goal are read back: a servo that refused them (a Sync Write
        has no status packet) raises DriverError. With ``wait``: polls the state until every joint
        is within ``tol_rad`` and still, returns False if that did not happen within
        ``duration + timeout_s``; ServoFault on a hardware error. Without ``wait`` returns True
        once the goal is sent and confirmed.
        """
        if not (np.isfinite(duration_s) and 0 < duration_s <= MAX_TIME_PROFILE_MS / 1000):
            raise InputError(f"move duration must be in (0, {MAX_TIME_PROFILE_MS / 1000}] s, got {duration_s}")
        if not 0 <= accel_fraction <= 0.5:
            raise InputError(f"accel_fraction must be in [0, 0.5], got {accel_fraction}")
        q = self.guard.as_goal(q)
        with self._lock:
            self._check_open()
            if self.unlinked_shadows:
                sid, why = next(iter(self.unlinked_shadows.items()))
                raise DriverError(f"refusing to move: shadow servo {sid} ({self.table.joint_of(sid)}) is not "
                                  f"linked to its master ({why}); connect with configure=True to set it up")
            now = self.read_state()
            q = self.guard.check(q, now.position)  # raises LimitError before anything is sent
            self.check_faults()  # shadows do not show up in the state read
            speed_limit = self.table.velocity_limit * RPM_UNIT * 2 * np.pi / 60.0
            peak = float(np.max(np.abs(q - now.position))) / (duration_s * (1 - accel_fraction))
            if peak > speed_limit:
                duration_s = float(np.max(np.abs(q - now.position))) / (speed_limit * (1 - accel_fraction)) * 1.02
                duration_s = min(duration_s, MAX_TIME_PROFILE_MS / 1000)
            vel_ms = int(round(duration_s * 1000))
            acc_ms = int(round(vel_ms * accel_fraction))
            ticks = self.table.rad_to_ticks(q)
            for s, t in zip(self._arm, ticks):  # the guard's limits are inside the servo limits
                if not s.min_ticks <= t <= s.max_ticks:
                    raise AssertionError(f"internal: goal {t} outside servo {s.id} limits")
            writer = GroupSyncWrite(self._port, self._ph, ADDR_PROFILE_ACCELERATION, MOVE_LENGTH)
            for s, t in zip(self._arm, ticks):
                writer.addParam(s.id, list(P.le_bytes(acc_ms, 4) + P.le_bytes(vel_ms, 4) + P.le_bytes(int(t), 4)))
            self._free_port()
            result = writer.txPacket()
            if result != COMM_SUCCESS:
                raise DriverError(f"Sync Write of the goal failed on {self.port}: {_result_reason(result)}")
            self._confirm_goal(vel_ms, ticks)
            self._last_goal = q
        if not wait:
            return True
        return self.wait_until_reached(q, duration_s + timeout_s, tol_rad)

    def _confirm_goal(self, vel_ms: int, ticks: np.ndarray) -> None:
        """Read Profile Velocity and Goal Position back from every arm master (one Sync Read);
        DriverError naming the first servo that did not take them."""
        ids = [s.id for s in self._arm]
        data, _ = self._robust_sync_read(self._sync_goal, ids, ADDR_PROFILE_ACCELERATION, MOVE_LENGTH)
        for s, t in zip(self._arm, ticks):
            got_vel = P.le_value(data[s.id][4:8])
            got_goal = P.le_value(data[s.id][8:12], signed=True)
            if got_vel != vel_ms or got_goal != int(t):
                raise DriverError(f"servo {s.id} ({s.name}) refused the goal: it holds profile {got_vel} ms and goal "
                                  f"{got_goal} ticks, not {vel_ms} ms and {int(t)} ticks")

    def profile_running(self) -> bool:
        """True while any arm servo still runs its motion profile (Moving Status bit 1, one Sync Read)."""
        with self._lock:
            ids = [s.id for s in self._arm]
            data, _ = self._robust_sync_read(self._sync_moving, ids, ADDR_MOVING_STATUS, 1)
            return any(data[i][0] & 0x02 for i in ids)

    def wait_until_reached(self, q, timeout_s: float, tol_rad: float = 0.02) -> bool:
        """Poll the state until every joint is within ``tol_rad`` of ``q``, still, and its profile
        has ended (True), or the timeout passes (False). ServoFault on a hardware error."""
        q = float_array(q, "q")
        deadline = time.monotonic() + timeout_s
        reached = False
        while True:
            s = self.read_state()
            close = np.all(np.abs(s.position - q) <= tol_rad)
            still = np.all(np.abs(s.velocity) < 0.05)
            if close and still and not self.profile_running():
                reached = True
                break
            if time.monotonic() > deadline:
                break
            time.sleep(0.01)
        self.check_faults()
        return reached

    def home(self, duration_s: float = 2.0) -> bool:
        """Move to the home pose (all joints 0)."""
        return self.move(self.table.poses["home"], duration_s)

    def sleep(self, duration_s: float = 2.0) -> bool:
        """Move to the sleep (rest) pose [0, −1.80, 1.55, 0.8, 0]."""
        return self.move(self.table.poses["sleep"], duration_s)

    # ------------------------------------------------------------------------------------------
    # gripper (PWM mode)
    # ------------------------------------------------------------------------------------------
    def _gripper_ticks(self) -> int:
        return self._read_value(self._grip.id, ADDR_PRESENT_POSITION, 4, signed=True)

    def _set_gripper_pwm(self, pwm: int) -> None:
        alert = self._write(self._grip.id, ADDR_GOAL_PWM, int(pwm), 2)
        if alert:
            bits = self._read_value(self._grip.id, ADDR_HARDWARE_ERROR, 1)
            raise self._fault(self._grip.id, self._hardware_reason(self._grip.id, bits), bits)

    def _run_gripper(self, pwm: int, timeout_s: float, stop_ticks: int | None = None) -> float:
        """Drive the gripper by PWM until ``stop_ticks`` (default: the finger limit in the
        direction of ``pwm``), a stall, or the timeout."""
        opening = pwm > 0
        if stop_ticks is None:
            stop_ticks = self._grip_open_ticks if opening else self._grip_closed_ticks
        with self._lock:
            self._check_open()
            self._set_gripper_pwm(pwm)
            t0 = time.monotonic()
            history: list[tuple[float, int]] = []
            while True:
                ticks = self._gripper_ticks()
                now = time.monotonic()
                if opening and ticks >= stop_ticks or (not opening and ticks <= stop_ticks):
                    self._set_gripper_pwm(0)  # the target or the finger limit: stop pushing
                    self.gripper_holding = False
                    break
                history.append((now, ticks))
                old = [t for (tt, t) in history if now - tt >= 0.15]
                if old and now - t0 > 0.2 and abs(ticks - old[-1]) <= 2:
                    # stalled before the limit: an object between the fingers
                    if opening:
                        self._set_gripper_pwm(0)
                        self.gripper_holding = False
                    else:
                        self.gripper_holding = True  # keep the PWM: that is the grip force
                    break
                if now - t0 > timeout_s:
                    self._set_gripper_pwm(0)
                    self.gripper_holding = False
                    raise DriverError(f"gripper did not reach its limit or stall within {timeout_s} s")
                time.sleep(0.005)
            ticks = self._gripper_ticks()  # where it came to rest
            return self.table.gripper.finger_from_angle(float(self.table.ticks_to_rad(ticks)))

    def open_gripper(self, timeout_s: float = 3.0, finger_m: float | None = None) -> float:
        """Open by PWM until the open finger limit (0.037 m), or only to ``finger_m`` (m, each
        finger's distance from the centre, clipped to the finger limits; from a wider opening
        the fingers close to it). Returns the finger position (m).

        A width is reached in passes: full PWM to just short of it, then at a quarter of the
        PWM, then back at half that again if a late position reading let the fingers overshoot
        (a PWM-driven finger coasts for as long as a read takes: 1–2 mm at full PWM when the bus
        retries)."""
        g = self.table.gripper
        if finger_m is None:
            return self._run_gripper(g.pwm_open, timeout_s)
        if not math.isfinite(finger_m):
            raise LimitError(f"gripper opening must be finite, got {finger_m}")
        lo, hi = (g.angle_from_finger(v) for v in g.finger_limits_m)
        target = int(self.table.rad_to_ticks(min(max(g.angle_from_finger(finger_m), lo), hi)))
        # (stop this far short of the target, share of the PWM): full PWM to just short of it,
        # then ever slower passes onto it, either way.
        passes = [(_GRIPPER_LEAD_TICKS, 1.0)] + [(0, 0.25 / 2 ** k) for k in range(_GRIPPER_PASSES - 1)]
        t_end = time.monotonic() + timeout_s
        now = self._gripper_ticks()
        for lead, scale in passes:
            if abs(now - target) <= _GRIPPER_TOL_TICKS:
                break
            if abs(now - target) <= lead:  # already close: straight to the slow passes
                continue
            opening = now < target
            base = g.pwm_open if opening else g.pwm_close
            pwm = int(math.copysign(max(abs(base) * scale, _GRIPPER_MIN_PWM), base))
            self._run_gripper(pwm, max(t_end - time.monotonic(), 0.2),
                              stop_ticks=target - lead if opening else target + lead)
            now = self._gripper_ticks()
            if self.gripper_holding:  # narrowed onto something: opening to a width never grips
                with self._lock:
                    self._set_gripper_pwm(0)
                self.gripper_holding = False
                break
        return g.finger_from_angle(float(self.table.ticks_to_rad(now)))

    def close_gripper(self, timeout_s: float = 3.0) -> float:
        """Close by PWM until the closed finger limit (PWM then 0) or an object stops the fingers
        (PWM kept: ``gripper_holding`` is True). Returns the finger position (m)."""
        return self._run_gripper(self.table.gripper.pwm_close, timeout_s)
