"""A byte-exact Protocol 2.0 emulator of a chain of XL430-W250 servos on a pseudo-terminal.

``ServoChainEmulator.px150()`` builds the PincherX 150's eight servos from
``robots/pincherx150/servos.json``; ``start()`` opens a pty (``os.openpty``) and returns the slave's
path, which the real ``dynamixel_sdk.PortHandler`` opens like a USB serial adapter. A background
thread reads instruction packets from the master side and answers with status packets, only once a
request has been read completely (the SDK flushes its input before each request).

Modelled: the XL430-W250 control table (``vinejax.drivers.xl430``; EEPROM items writable only with
torque off, access / range / limit errors, Profile Velocity up to 32737 ms under the time-based
profile and up to Velocity Limit under the velocity-based one), PING, READ, WRITE, SYNC_READ, SYNC_WRITE, REBOOT, broadcast, Status Return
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
from vinejax.drivers.xl430 import (
    ITEM_AT,
    ITEMS,
    ITEMS_BY_ADDRESS,
    MAX_TIME_PROFILE_MS,
    OPERATING_MODES,
    TABLE_SIZE,
    Item,
)

_RPM_UNIT = 0.229  # Present Velocity / Velocity Limit unit, rev/min
_ACC_UNIT = 214.577  # Profile Acceleration unit in velocity-based mode, rev/min²
_PWM_MAX = 885
_NO_LOAD_SPEED = 57.0 * 2 * math.pi / 60  # rad/s at 12 V, full PWM (XL430-W250 spec)
_TICKS = 4096
_K = _TICKS / (2 * math.pi)  # ticks per rad
_BOOT_S = 0.08  # time a rebooting servo does not answer


# --------------------------------------------------------------------------------------------
# Motion of one joint over time
# --------------------------------------------------------------------------------------------


@dataclass
class _Trajectory:
    """theta(t) of a joint: a trapezoid in time from theta0 to theta1, or a constant-speed PWM run
    between two stops. Times in seconds (time.monotonic), angles in rad."""

    theta0: float
    t0: float
    theta1: float | None = None  # profile target (None for PWM)
    duration: float = 0.0
    accel: float = 0.0
    omega: float = 0.0  # PWM speed, rad/s (signed)
    lo: float = -math.inf
    hi: float = math.inf

    def at(self, t: float) -> tuple[float, float, bool]:
        """(theta, dtheta/dt, still moving) at time t."""
        tau = max(0.0, t - self.t0)
        if self.theta1 is None:  # PWM run
            theta = self.theta0 + self.omega * tau
            if theta <= self.lo and self.omega <= 0:
                return self.lo, 0.0, False
            if theta >= self.hi and self.omega >= 0:
                return self.hi, 0.0, False
            return theta, self.omega, self.omega != 0.0
        delta = self.theta1 - self.theta0
        T, Ta = self.duration, self.accel
        if tau >= T or delta == 0.0:
            return self.theta1, 0.0, False
        v = delta / (T - Ta)
        if Ta > 0 and tau < Ta:
            return self.theta0 + 0.5 * v / Ta * tau * tau, v * tau / Ta, True
        if tau < T - Ta:
            return self.theta0 + 0.5 * v * Ta + v * (tau - Ta), v, True
        rest = T - tau
        return self.theta1 - 0.5 * v / Ta * rest * rest, v * rest / Ta, True


def _trapezoid_times(delta: float, time_based: bool, prof_vel: int, prof_acc: int, vel_limit: int,
                     time_scale: float = 1.0) -> tuple[float, float]:
    """(total time, acceleration time) in s of a move of |delta| rad under the servo's profile,
    divided by ``time_scale`` (an emulator running faster than real time)."""
    T, Ta = _trapezoid_times_real(delta, time_based, prof_vel, prof_acc, vel_limit)
    return T / time_scale, Ta / time_scale


def _trapezoid_times_real(delta: float, time_based: bool, prof_vel: int, prof_acc: int, vel_limit: int) -> tuple[float, float]:
    dist = abs(delta)
    max_speed = max(vel_limit, 1) * _RPM_UNIT * 2 * math.pi / 60
    if time_based and prof_vel > 0:
        T = prof_vel / 1000.0
        Ta = min(prof_acc / 1000.0, T / 2)
        # the servo cannot exceed its velocity limit: stretch the move if needed
        if T - Ta > 0 and dist / (T - Ta) > max_speed:
            T = dist / max_speed + Ta
        return T, Ta
    speed = max_speed if (time_based or prof_vel == 0) else min(prof_vel * _RPM_UNIT * 2 * math.pi / 60, max_speed)
    if time_based or prof_acc == 0:
        return dist / speed, 0.0
    acc = prof_acc * _ACC_UNIT * 2 * math.pi / 3600
    Ta = speed / acc
    if dist < speed * Ta:  # triangle
        Ta = math.sqrt(dist / acc)
        return 2 * Ta, Ta
    return dist / speed + Ta, Ta


# --------------------------------------------------------------------------------------------
# One servo
# --------------------------------------------------------------------------------------------


class EmulatedServo:
    """An XL430-W250: its control table bytes, its mounting on a joint and its fault state."""

    def __init__(self, servo_id: int, name: str, joint: "_Joint", mount_sign: int = 1, mount_offset: int = 0):
        self.name = name
        self.joint = joint
        self.mount_sign = mount_sign
        self.mount_offset = mount_offset
        self.table = bytearray(TABLE_SIZE)
        for it in ITEMS_BY_ADDRESS:
            self._put(it, it.default)
        self._put(ITEMS["id"], servo_id)
        self.goal_theta: float | None = None
        self.silent = False
        self.corrupt_crc_left = 0
        self.booting_until = 0.0
        self.temperature = 30

    # --- raw register access ----------------------------------------------------------------
    def _put(self, item: Item, value: int) -> None:
        self.table[item.addr : item.addr + item.size] = P.le_bytes(value, item.size)

    def get(self, name: str) -> int:
        it = ITEMS[name]
        return P.le_value(self.table[it.addr : it.addr + it.size], signed=it.signed)

    def set(self, name: str, value: int) -> None:
        self._put(ITEMS[name], value)

    @property
    def id(self) -> int:
        return self.table[7]

    @property
    def secondary_id(self) -> int | None:
        s = self.table[12]
        return None if s > 252 else s

    @property
    def reverse(self) -> bool:
        return bool(self.table[10] & 0x01)

    @property
    def time_based(self) -> bool:
        return bool(self.table[10] & 0x04)

    @property
    def torque(self) -> bool:
        return bool(self.table[64])

    @property
    def mode(self) -> int:
        return self.table[11]

    # --- angle <-> register frame ------------------------------------------------------------
    def _frame_sign(self) -> int:
        """Sign from joint angle to this servo's register values (mounting x reverse bit)."""
        return self.mount_sign * (-1 if self.reverse else 1)

    def ticks_of(self, theta: float) -> float:
        """Present Position value (float ticks) when the joint is at ``theta``."""
        native = 2048 + self.mount_sign * theta * _K + self.mount_offset
        frame = (4096 - native) if self.reverse else native
        return frame + self.get("homing_offset")

    def theta_of(self, ticks: int) -> float:
        """Joint angle at which this servo would read ``ticks``."""
        frame = ticks - self.get("homing_offset")
        native = (4096 - frame) if self.reverse else frame
        return (native - 2048 - self.mount_offset) / (self.mount_sign * _K)

    # --- dynamic registers ------------------------------------------------------------------
    def refresh(self, now: float) -> None:
        """Write the present values (position, velocity, load, ...) into the table."""
        theta, omega, moving = self.joint.state(now)
        sign = self._frame_sign()
        ticks = self.ticks_of(theta)
        self.set("present_position", int(round(ticks)))
        self.set("position_trajectory", int(round(ticks)))
        vel = int(round(sign * omega * 60 / (2 * math.pi) / _RPM_UNIT))
        self.set("present_velocity", vel)
        self.set("velocity_trajectory", vel)
        load = int(max(-1000, min(1000, round(sign * self.joint.load(now, self)))))
        self.set("present_load", load)
        if self.mode == 16:
            self.set("present_pwm", self.get("goal_pwm") if self.torque else 0)
        else:
            self.set("present_pwm", int(round(load * _PWM_MAX / 1000)))
        self.set("moving", 1 if moving else 0)
        in_position = abs(self.get("goal_position") - ticks) <= self.get("moving_threshold")
        self.set("moving_status", (0x01 if in_position else 0) | (0x02 if moving else 0))
        self.set("realtime_tick", int(now * 1000) % 32768)
        self.set("present_temperature", self.temperature)

    def alert(self) -> int:
        return P.ALERT_BIT if self.table[70] else 0

    # --- instructions ------------------------------------------------------------------------
    def read(self, addr: int, size: int, now: float) -> tuple[int, bytes]:
        if size < 1 or addr + size > TABLE_SIZE:
            return P.ERR_DATA_RANGE, b""
        self.refresh(now)
        return 0, bytes(self.table[addr : addr + size])

    def write(self, addr: int, data: bytes, now: float, log: "GoalLog", addressed: int, inst: int,
              write_log: list | None = None) -> int:
        """Apply a write; returns the status error number (0 = done). All or nothing."""
        end = addr + len(data)
        if not data or end > TABLE_SIZE:
            return P.ERR_DATA_RANGE
        updates: list[tuple[Item, int]] = []
        a = addr
        while a < end:
            it = ITEM_AT.get(a)
            if it is None:
                return P.ERR_ACCESS  # reserved address or the middle of an item
            if a + it.size > end:
                return P.ERR_DATA_LENGTH
            if not it.writable or (it.eeprom and self.torque):
                return P.ERR_ACCESS
            value = P.le_value(data[a - addr : a - addr + it.size], signed=it.signed)
            updates.append((it, value))
            a += it.size
        for it, value in updates:
            if it.name == "goal_position":
                log.append(GoalRecord(now, self.id, addressed, value, inst))
            lo, hi = it.lo, it.hi
            if it.name == "goal_position":
                lo, hi = self.get("min_position_limit"), self.get("max_position_limit")
            elif it.name == "goal_pwm":
                hi = self.get("pwm_limit")
                lo = -hi
            elif it.name == "profile_velocity":
                # time-based: a move time in ms up to 32737; velocity-based: up to Velocity Limit
                hi = MAX_TIME_PROFILE_MS if self.time_based else self.get("velocity_limit")
            elif it.name == "profile_acceleration" and self.time_based:
                hi = MAX_TIME_PROFILE_MS
            elif it.name == "operating_mode" and value not in OPERATING_MODES.values():
                return P.ERR_DATA_LIMIT
            if not lo <= value <= hi:
                return P.ERR_DATA_LIMIT
        for it, value in updates:
            self._apply(it, value, now)
        if write_log is not None:
            write_log.append((now, self.id, addr, bytes(data)))
        return 0

    def _apply(self, it: Item, value: int, now: float) -> None:
        old = self.get(it.name)
        if it.name == "torque_enable":
            if value and self.table[70] & self.get("shutdown"):
                return  # a shut-down servo keeps its torque off until REBOOT
            self._put(it, value)
            if value and not old:
                # Goal Position takes the present position so enabling torque never jumps
                theta, _, _ = self.joint.state(now)
                self.set("goal_position", int(round(self.ticks_of(theta))))
                self.goal_theta = theta
                self.set("goal_pwm", 0)
            self.joint.replan(now)
            return
        self._put(it, value)
        if it.name == "operating_mode" and value != old:
            # changing the operating mode resets profile values and gains
            for name in ("profile_acceleration", "profile_velocity", "position_p_gain", "position_i_gain",
                         "position_d_gain", "goal_pwm"):
                self.set(name, ITEMS[name].default)
        elif it.name == "goal_position":
            self.goal_theta = self.theta_of(value)
            self.joint.replan(now)
        elif it.name == "goal_pwm":
            self.joint.replan(now)

    def reset_ram(self, now: float) -> None:
        """What a REBOOT does: RAM back to defaults, hardware error cleared."""
        self.joint.freeze(now)
        for it in ITEMS_BY_ADDRESS:
            if not it.eeprom:
                self._put(it, it.default)
        self.goal_theta = None
        self.temperature = 30
        self.joint.replan(now)


# --------------------------------------------------------------------------------------------
# One joint (several servos may drive it)
# --------------------------------------------------------------------------------------------


class _Joint:
    """A mechanical degree of freedom driven by one master servo and optional shadows."""

    def __init__(self, name: str, theta: float, gravity: float = 0.0, stops: tuple[float, float] | None = None,
                 time_scale: float = 1.0):
        self.name = name
        self.time_scale = time_scale
        self.servos: list[EmulatedServo] = []
        self.traj = _Trajectory(theta0=theta, t0=0.0, theta1=theta)
        self.gravity = gravity  # load in 0.1 % at sin(theta) = 1
        self.stops = stops  # mechanical stops (rad), e.g. of the gripper
        self.obstacle: float | None = None  # an object between the fingers (rad where they stop)
        self.block: tuple[float, float] | None = None  # something in the way of the arm (rad)

    def state(self, now: float) -> tuple[float, float, bool]:
        theta, omega, moving = self.traj.at(now)
        if self.block is not None and not self.block[0] <= theta <= self.block[1]:
            return min(max(theta, self.block[0]), self.block[1]), 0.0, moving
        return theta, omega, moving

    def freeze(self, now: float) -> None:
        theta, _, _ = self.state(now)
        self.traj = _Trajectory(theta0=theta, t0=now, theta1=theta)

    def _driver(self) -> EmulatedServo | None:
        for s in self.servos:  # master first
            if s.torque and s.table[70] & s.get("shutdown") == 0:
                return s
        return None

    def replan(self, now: float) -> None:
        """Start the motion the torqued servo (master first) asks for, from where the joint is."""
        theta, _, _ = self.state(now)
        s = self._driver()
        if s is None:
            self.traj = _Trajectory(theta0=theta, t0=now, theta1=theta)
            return
        if s.mode == 16:  # PWM
            pwm = s.get("goal_pwm")
            omega = s._frame_sign() * pwm / _PWM_MAX * _NO_LOAD_SPEED * self.time_scale
            lo, hi = self.stops if self.stops else (-math.inf, math.inf)
            if self.obstacle is not None and omega < 0:
                lo = max(lo, self.obstacle) if theta >= self.obstacle else lo
            self.traj = _Trajectory(theta0=theta, t0=now, omega=omega, lo=lo, hi=hi)
            return
        target = s.goal_theta if s.goal_theta is not None else theta
        T, Ta = _trapezoid_times(target - theta, s.time_based, s.get("profile_velocity"),
                                 s.get("profile_acceleration"), s.get("velocity_limit"), self.time_scale)
        self.traj = _Trajectory(theta0=theta, t0=now, theta1=target, duration=T, accel=Ta)

    def load(self, now: float, who: EmulatedServo) -> float:
        """Load (0.1 %, joint direction) that servo ``who`` feels."""
        theta, omega, moving = self.state(now)
        if not who.torque:
            return 0.0
        if who.mode == 16:
            pwm = who.get("goal_pwm")
            force = pwm / _PWM_MAX * 1000 * who._frame_sign()
            return force if not moving else 0.1 * force
        load = self.gravity * math.sin(theta) + 100.0 * omega / (math.pi * self.time_scale)
        if self.block is not None and who.goal_theta is not None:
            # pushing against the obstacle: PWM = P gain / 128 x position error (XL430 P control)
            wanted, _, _ = self.traj.at(now)
            load += who.get("position_p_gain") / 128 * (wanted - theta) * _K * 1000 / _PWM_MAX
        # a shadow whose Homing Offset disagrees with its master pulls against it
        driver = self._driver()
        if driver is not None and driver is not who and who.goal_theta is not None and driver.goal_theta is not None:
            load += 2.0 * (who.goal_theta - driver.goal_theta) * _K
        elif driver is who:
            for other in self.servos:
                if other is not who and other.torque and other.goal_theta is not None and who.goal_theta is not None:
                    load += 2.0 * (who.goal_theta - other.goal_theta) * _K
        return load


# --------------------------------------------------------------------------------------------
# The chain on a pty
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GoalRecord:
    """One Goal Position that reached a servo: time (s, monotonic), the servo that executed it,
    the ID the packet addressed (differs for a shadow), the value (ticks) and the instruction."""

    t: float
    servo_id: int
    addressed_id: int
    ticks: int
    instruction: int


class GoalLog(list):
    """Every Goal Position received, in arrival order (a list of GoalRecord)."""


@dataclass
class _Faults:
    bus_delay_s: float = 0.0
    late: dict[int, list[float]] = field(default_factory=dict)  # servo id -> delays of its next replies


class ServoChainEmulator:
    """Servos on one emulated bus. Use ``px150()``; ``start()`` → pty path; ``stop()``.

    Also a context manager: ``with ServoChainEmulator.px150() as emu: port = emu.port``.
    """

    def __init__(self, servos: list[EmulatedServo], joints: dict[str, _Joint],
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
        joints: dict[str, _Joint] = {}
        servos: list[EmulatedServo] = []
        for spec in table.servos:
            if spec.joint not in joints:
                if spec.joint == "gripper":
                    joints[spec.joint] = _Joint("gripper", g.angle_from_finger(opened), stops=stops,
                                                time_scale=time_scale)
                else:
                    joints[spec.joint] = _Joint(spec.joint, q0.get(spec.joint, 0.0), gravity.get(spec.joint, 0.0),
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

    def _split_late(self, replies: list[tuple["EmulatedServo", bytes]]) -> tuple[list[bytes], list[tuple[float, bytes]]]:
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
            j.traj = _Trajectory(theta0=theta, t0=now, theta1=theta)
