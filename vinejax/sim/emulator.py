"""A byte-exact Protocol 2.0 emulator of a chain of XL430-W250 servos on a pseudo-terminal: the bus.

Each servo is a :class:`~vinejax.sim.servo.EmulatedServo` (its control table); their joints'
mechanics are :mod:`vinejax.sim.physics`.

``ServoChainEmulator.px150()`` builds the PincherX 150's eight servos from
``robots/pincherx150/servos.json``; ``start()`` opens a pty (``os.openpty``) and returns the slave's
path, which the real ``dynamixel_sdk.PortHandler`` opens like a USB serial adapter. A background
thread reads instruction packets from the master side and answers with status packets, only once a
request has been read completely (the SDK flushes its input before each request).

Modelled: the XL430-W250 control table (``vinejax.drivers.xl430``; EEPROM items writable only with
torque off, access / range / limit errors, Profile Velocity up to 32737 ms under the time-based
profile and up to Velocity Limit under the velocity-based one), PING, READ, WRITE, SYNC_READ,
SYNC_WRITE, REBOOT, broadcast, Status Return
Level, Return Delay Time, secondary IDs (a shadow executes packets for its master's ID and never
answers them), drive mode reverse and homing offset, time-based and velocity-based profiles (a
trapezoid in time), present position / velocity / load, PWM mode for the gripper (the finger moves
until its mechanical stop or an object). Faults: hardware error bits with a torque drop (per the
Shutdown register) and the alert bit in every status packet until REBOOT, a servo that stops
answering, corrupted CRCs, a slow bus, replies that arrive late (after the host gave up on
them), something in the way of a joint; shadows without Secondary ID and Status Return Level 1 at
power-on (``px150`` options). Every Goal Position that arrives (also one then refused) is logged
per servo (``goal_log``, ``goals(id)``), every applied write in ``write_log``. Time comes from
``clock`` (default ``time.monotonic``).

Mechanics: servos that share a joint (master + shadow) drive one angle ``theta`` (rad, URDF
convention). A servo mounted mirrored (``mount_sign = -1``) sees ``-theta``; the emulator mounts the
PX150's servos so that a driver that writes the reverse bits of servos.json sees the URDF
direction, and shadows carry a small mounting offset that only Homing Offset calibration removes.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from vinejax.drivers import protocol as P
from vinejax.drivers.servos import ServoTable
from vinejax.sim.physics import Joint, Trajectory
from vinejax.sim.servo import EmulatedServo, GoalLog, GoalRecord

_BOOT_S = 0.08  # time a rebooting servo does not answer


@dataclass
class _Faults:
    bus_delay_s: float = 0.0
    late: dict[int, list[float]] = field(default_factory=dict)  # servo id -> delays of its next replies


class ServoChainEmulator:
    """Servos on one emulated bus. Use ``px150()``; ``start()`` → pty path; ``stop()``.

    Also a context manager: ``with ServoChainEmulator.px150() as emu: port = emu.port``.
    """

    def __init__(self, servos: list[EmulatedServo], joints: dict[str, Joint],
                 clock: Callable[[], float] = time.monotonic):
        #: Time source (s) of the mechanics and every log; inject a manual clock for exact tests.
        self.clock = clock
        self.servos = {s.id: s for s in servos}
        self.joints = joints
        self.goal_log = GoalLog()
        self.write_log: list[tuple[float, int, int, bytes]] = []  # (t, servo id, address, data) applied
        self.packet_counts: Counter[int] = Counter()
        self._faults = _Faults()
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._master_fd: int | None = None
        self._slave_fd: int | None = None
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self.port: str | None = None
        self.errors: list[str] = []  # unexpected exceptions inside the thread (tests assert empty)
        self.boot_s = _BOOT_S  # how long a rebooting servo does not answer (real time)
        self._late_timers: list[threading.Timer] = []
        self._write_lock = threading.Lock()

    # --- construction -----------------------------------------------------------------------
    @classmethod
    def px150(cls, table: ServoTable | None = None, *, pose: str = "sleep",
              shadow_offsets: dict[int, int] | None = None, configured: bool = False,
              time_scale: float = 1.0, unlinked_shadows: bool = False, status_return_level: int = 2,
              clock: Callable[[], float] = time.monotonic) -> "ServoChainEmulator":
        """The PincherX 150 chain as it arrives from the factory: IDs, baud and secondary IDs set,
        everything else at the XL430 defaults; the arm resting in ``pose`` (a name in servos.json).

        ``shadow_offsets``: mounting offset (ticks) of each shadow relative to its master
        (default {3: +7, 5: -11}); only the driver's Homing Offset calibration cancels it.
        ``configured``: the EEPROM as a previous driver session left it (drive and operating
        modes, limits, calibrated shadows), so connecting needs no torque drop.
        ``time_scale``: the mechanics run this many times faster than real time (fast simulations;
        profile registers stay in ms, present velocities read faster accordingly).
        ``unlinked_shadows``: the shadows have no Secondary ID (a replaced servo), so they ignore
        what is sent to their master. ``status_return_level``: Status Return Level (68) of every
        servo at power-on (1: answers PING and READ only). ``clock``: the time source.
        """
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        table = table or ServoTable.load()
        offsets = {3: 7, 5: -11} if shadow_offsets is None else shadow_offsets
        q0 = dict(zip(table.arm_joints, table.poses[pose]))
        gravity = {"shoulder": 250.0, "elbow": 150.0, "wrist_angle": 60.0}
        g = table.gripper
        closed, opened = g.finger_limits_m
        stops = (g.angle_from_finger(closed - 0.0005), g.angle_from_finger(opened + 0.0005))
        joints: dict[str, Joint] = {}
        servos: list[EmulatedServo] = []
        for spec in table.servos:
            if spec.joint not in joints:
                if spec.joint == "gripper":
                    joints[spec.joint] = Joint("gripper", g.angle_from_finger(opened), stops=stops,
                                                time_scale=time_scale)
                else:
                    joints[spec.joint] = Joint(spec.joint, q0.get(spec.joint, 0.0), gravity.get(spec.joint, 0.0),
                                                time_scale=time_scale)
            joint = joints[spec.joint]
            servo = EmulatedServo(spec.id, spec.name, joint, mount_sign=-1 if spec.reverse else 1,
                                  mount_offset=offsets.get(spec.id, 0) if spec.is_shadow else 0)
            servo.set("baud_rate", 3)  # 1 Mbps, as Interbotix ships the arm
            if spec.secondary_id is not None and not unlinked_shadows:
                servo.set("secondary_id", spec.secondary_id)
            servo.set("status_return_level", status_return_level)
            joint.servos.append(servo)
            servos.append(servo)
        for joint in joints.values():  # master first: it drives the joint when torqued
            joint.servos.sort(key=lambda s: s.secondary_id is not None)
        if configured:
            for spec, servo in zip(table.servos, servos):
                servo.set("return_delay_time", table.return_delay_time)
                servo.set("drive_mode", spec.drive_mode)
                servo.set("operating_mode", spec.operating_mode_value)
                linked = spec.secondary_id is not None and not unlinked_shadows
                servo.set("secondary_id", spec.secondary_id if linked else 255)
                servo.set("velocity_limit", table.velocity_limit)
                servo.set("min_position_limit", spec.min_ticks)
                servo.set("max_position_limit", spec.max_ticks)
            for spec, servo in zip(table.servos, servos):
                if spec.is_shadow:
                    master = servo.joint.servos[0]
                    theta = servo.joint.traj.theta1
                    raw = servo.ticks_of(theta) - servo.get("homing_offset")
                    servo.set("homing_offset", int(round(master.ticks_of(theta) - raw)))
        return cls(servos, joints, clock=clock)

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty and start answering; returns the slave device path for PortHandler."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation, no XON/XOFF: bytes are bytes
        self._master_fd, self._slave_fd = master, slave
        self._wake_r, self._wake_w = os.pipe()
        self.port = os.ttyname(slave)
        self._thread = threading.Thread(target=self._serve, name=f"servo-emulator {self.port}", daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        """Stop the thread and close every file descriptor (idempotent)."""
        if self._thread is not None:
            os.write(self._wake_w, b"x")
            self._thread.join(timeout=5)
            self._thread = None
        for t in self._late_timers:
            t.cancel()
            t.join(timeout=1)
        self._late_timers.clear()
        with self._write_lock:
            fd, self._master_fd = self._master_fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass
        for name in ("_slave_fd", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, None)

    def __enter__(self) -> "ServoChainEmulator":
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- the serving thread ------------------------------------------------------------------
    def _serve(self) -> None:
        reader = P.PacketReader()
        master, wake = self._master_fd, self._wake_r
        while True:
            try:
                ready, _, _ = select.select([master, wake], [], [])
            except (OSError, ValueError):
                return
            if wake in ready:
                return
            try:
                data = os.read(master, 4096)
            except OSError:
                return
            if not data:
                continue
            reader.feed(data)
            while True:
                pkt = reader.next_packet()
                if pkt is None:
                    break
                try:
                    with self._lock:
                        replies, delay = self._handle(pkt, self.clock())
                        now_out, later = self._split_late(replies)
                except Exception as e:  # never let a bug kill the bus silently
                    self.errors.append(repr(e))
                    continue
                for late_s, late_pkt in later:
                    t = threading.Timer(late_s, self._write_out, (late_pkt,))
                    t.daemon = True
                    self._late_timers.append(t)
                    t.start()
                if now_out:
                    if delay > 0:
                        time.sleep(delay)
                    if not self._write_out(b"".join(now_out)):
                        return

    def _split_late(self, replies: list[tuple[EmulatedServo, bytes]]
                    ) -> tuple[list[bytes], list[tuple[float, bytes]]]:
        """Replies to send now, and (delay s, reply) of those a late-reply fault holds back."""
        now_out: list[bytes] = []
        later: list[tuple[float, bytes]] = []
        for servo, data in replies:
            pending = self._faults.late.get(servo.id)
            if pending:
                later.append((pending.pop(0), data))
            else:
                now_out.append(data)
        return now_out, later

    def _write_out(self, data: bytes) -> bool:
        with self._write_lock:
            fd = self._master_fd
            if fd is None:
                return False
            try:
                os.write(fd, data)
            except OSError:
                return False
        return True

    def _handle(self, pkt: P.Packet, now: float) -> tuple[list[tuple["EmulatedServo", bytes]], float]:
        """Execute one instruction packet; returns ((servo, status packet) to send, delay before sending)."""
        self.packet_counts[pkt.instruction] += 1
        alive = [s for s in self.servos.values() if not s.silent and now >= s.booting_until]
        own = [s for s in alive if s.id == pkt.dxl_id]
        replies: list[bytes] = []
        repliers: list[EmulatedServo] = []

        def status(s: EmulatedServo, error: int, params: bytes = b"", kind: str = "write") -> None:
            level = s.get("status_return_level")
            if kind == "ping" or level == 2 or (level == 1 and kind == "read"):
                replies.append(self._status(s, error | s.alert(), params))
                repliers.append(s)

        if not pkt.crc_ok:
            for s in own:
                status(s, P.ERR_CRC, kind="ping")
            return list(zip(repliers, replies)), self._delay(repliers)

        inst, prm = pkt.instruction, pkt.params
        if pkt.dxl_id == P.BROADCAST_ID:
            targets = alive
        else:
            targets = [s for s in alive if s.id == pkt.dxl_id or s.secondary_id == pkt.dxl_id]
        if inst == P.PING:
            if pkt.dxl_id == P.BROADCAST_ID:
                for s in sorted(alive, key=lambda s: s.id):
                    status(s, 0, P.le_bytes(s.get("model_number"), 2) + bytes([s.get("firmware_version")]), "ping")
            for s in own:
                status(s, 0, P.le_bytes(s.get("model_number"), 2) + bytes([s.get("firmware_version")]), "ping")
        elif inst == P.READ:
            for s in own:
                if len(prm) != 4:
                    status(s, P.ERR_DATA_LENGTH, kind="read")
                    continue
                err, data = s.read(P.le_value(prm[0:2]), P.le_value(prm[2:4]), now)
                status(s, err, data, "read")
        elif inst == P.WRITE:
            if len(prm) < 3:
                for s in own:
                    status(s, P.ERR_DATA_LENGTH)
            else:
                addr = P.le_value(prm[0:2])
                for s in targets:
                    err = s.write(addr, prm[2:], now, self.goal_log, pkt.dxl_id, inst, self.write_log)
                    if s in own:
                        status(s, err)
        elif inst == P.SYNC_READ and pkt.dxl_id == P.BROADCAST_ID and len(prm) >= 4:
            addr, size = P.le_value(prm[0:2]), P.le_value(prm[2:4])
            for sid in prm[4:]:
                for s in alive:
                    if s.id == sid:
                        err, data = s.read(addr, size, now)
                        status(s, err, data, "read")
        elif inst == P.SYNC_WRITE and pkt.dxl_id == P.BROADCAST_ID and len(prm) >= 4:
            addr, size = P.le_value(prm[0:2]), P.le_value(prm[2:4])
            body = prm[4:]
            step = size + 1
            if size > 0 and len(body) % step == 0:
                for k in range(0, len(body), step):
                    sid, data = body[k], body[k + 1 : k + step]
                    for s in alive:
                        if s.id == sid or s.secondary_id == sid:
                            s.write(addr, data, now, self.goal_log, sid, inst, self.write_log)
        elif inst == P.REBOOT:
            for s in own:
                status(s, 0, kind="ping")
            for s in targets:
                s.reset_ram(now)
                s.booting_until = now + self.boot_s / s.joint.time_scale
        else:
            for s in own:
                status(s, P.ERR_INSTRUCTION)
        return list(zip(repliers, replies)), self._delay(repliers)

    def _status(self, s: EmulatedServo, error: int, params: bytes) -> bytes:
        pkt = P.status_packet(s.id, error, params)
        if s.corrupt_crc_left > 0:
            s.corrupt_crc_left -= 1
            pkt = pkt[:-2] + bytes([pkt[-2] ^ 0xA5, pkt[-1]])
        return pkt

    def _delay(self, repliers: list[EmulatedServo]) -> float:
        if not repliers:
            return 0.0
        return max(s.get("return_delay_time") for s in repliers) * 2e-6 + self._faults.bus_delay_s

    # --- fault injection ---------------------------------------------------------------------
    def inject_hardware_error(self, servo_id: int, bit: int) -> None:
        """Set a Hardware Error Status bit (0 voltage, 2 overheating, 3 encoder, 4 shock, 5 overload).
        If the Shutdown register selects it, torque drops; every status packet then has the alert bit."""
        with self._lock:
            s = self.servos[servo_id]
            now = self.clock()
            s.joint.freeze(now)
            s.table[70] |= 1 << bit
            if bit == P.HW_OVERHEATING:
                s.temperature = max(s.temperature, s.get("temperature_limit") + 3)
            if s.table[70] & s.get("shutdown"):
                s.set("torque_enable", 0)
                s.set("goal_pwm", 0)
            s.joint.replan(now)

    def inject_overload(self, servo_id: int) -> None:
        self.inject_hardware_error(servo_id, P.HW_OVERLOAD)

    def inject_overheating(self, servo_id: int) -> None:
        self.inject_hardware_error(servo_id, P.HW_OVERHEATING)

    def set_silent(self, servo_id: int, silent: bool = True) -> None:
        """A servo that stops answering (and executing), like a loose cable."""
        with self._lock:
            self.servos[servo_id].silent = silent

    def corrupt_crc(self, servo_id: int, count: int = 1) -> None:
        """Corrupt the CRC of the next ``count`` status packets of a servo."""
        with self._lock:
            self.servos[servo_id].corrupt_crc_left = count

    def delay_replies(self, servo_id: int, seconds: float, count: int = 1) -> None:
        """The next ``count`` status packets of a servo arrive ``seconds`` late (the emulator goes
        on answering others meanwhile), as a reply held in a USB adapter's buffer does."""
        with self._lock:
            self._faults.late.setdefault(servo_id, []).extend([float(seconds)] * int(count))

    def set_bus_delay(self, seconds: float) -> None:
        """A slow bus: every reply is sent ``seconds`` late."""
        with self._lock:
            self._faults.bus_delay_s = float(seconds)

    def block_joint(self, joint: str, lo: float | None = None, hi: float | None = None) -> None:
        """Something in the way of an arm joint: it cannot go below ``lo`` / above ``hi`` (rad)
        whatever the goal (the servo then pushes at full load). No arguments: remove it."""
        with self._lock:
            j = self.joints[joint]
            now = self.clock()
            j.freeze(now)
            if lo is None and hi is None:
                j.block = None
            else:
                j.block = (-math.inf if lo is None else float(lo), math.inf if hi is None else float(hi))
            j.replan(now)

    def set_gripper_obstacle(self, finger_m: float | None, table: ServoTable | None = None) -> None:
        """An object between the fingers: closing stops with the finger at ``finger_m`` (m from the
        gripper centre); None removes it."""
        with self._lock:
            joint = self.joints["gripper"]
            if finger_m is None:
                joint.obstacle = None
            else:
                g = (table or ServoTable.load()).gripper
                joint.obstacle = g.angle_from_finger(finger_m)
            joint.replan(self.clock())

    def clear_faults(self) -> None:
        """Remove silent servos, CRC corruption and bus delay (hardware errors need a REBOOT)."""
        with self._lock:
            for s in self.servos.values():
                s.silent = False
                s.corrupt_crc_left = 0
            self._faults.bus_delay_s = 0.0
            self._faults.late.clear()

    # --- inspection (for tests) --------------------------------------------------------------
    def goal_records(self, start: int = 0) -> list[GoalRecord]:
        """The goal log from entry ``start`` on (a copy), in arrival order."""
        with self._lock:
            return list(self.goal_log[start:])

    def goals(self, servo_id: int) -> list[int]:
        """Every Goal Position value (ticks) that reached ``servo_id``, in order."""
        with self._lock:
            return [g.ticks for g in self.goal_log if g.servo_id == servo_id]

    def joint_angle(self, joint: str) -> float:
        """The true angle (rad, URDF convention) of a joint now."""
        with self._lock:
            return self.joints[joint].state(self.clock())[0]

    def register(self, servo_id: int, name: str) -> int:
        """A control-table item of a servo now (signed where the item is)."""
        with self._lock:
            s = self.servos[servo_id]
            s.refresh(self.clock())
            return s.get(name)

    def set_joint_angle(self, joint: str, theta: float) -> None:
        """Put a joint somewhere by hand (torque off), e.g. to start a test from a pose."""
        with self._lock:
            j = self.joints[joint]
            now = self.clock()
            j.traj = Trajectory(theta0=theta, t0=now, theta1=theta)
