"""One emulated XL430-W250: its control-table bytes, its mounting on a joint, its fault state."""

from __future__ import annotations

import math
from dataclasses import dataclass

from vinejax.drivers import protocol as P
from vinejax.drivers.xl430 import (
    ITEM_AT,
    ITEMS,
    ITEMS_BY_ADDRESS,
    MAX_TIME_PROFILE_MS,
    OPERATING_MODES,
    TABLE_SIZE,
    Item,
)
from vinejax.sim.physics import PWM_MAX, RPM_UNIT, TICKS_PER_RAD, Joint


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


class EmulatedServo:
    """An XL430-W250: its control table bytes, its mounting on a joint and its fault state."""

    def __init__(self, servo_id: int, name: str, joint: Joint, mount_sign: int = 1, mount_offset: int = 0):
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
        native = 2048 + self.mount_sign * theta * TICKS_PER_RAD + self.mount_offset
        frame = (4096 - native) if self.reverse else native
        return frame + self.get("homing_offset")

    def theta_of(self, ticks: int) -> float:
        """Joint angle at which this servo would read ``ticks``."""
        frame = ticks - self.get("homing_offset")
        native = (4096 - frame) if self.reverse else frame
        return (native - 2048 - self.mount_offset) / (self.mount_sign * TICKS_PER_RAD)

    # --- dynamic registers ------------------------------------------------------------------
    def refresh(self, now: float) -> None:
        """Write the present values (position, velocity, load, ...) into the table."""
        theta, omega, moving = self.joint.state(now)
        sign = self._frame_sign()
        ticks = self.ticks_of(theta)
        self.set("present_position", int(round(ticks)))
        self.set("position_trajectory", int(round(ticks)))
        vel = int(round(sign * omega * 60 / (2 * math.pi) / RPM_UNIT))
        self.set("present_velocity", vel)
        self.set("velocity_trajectory", vel)
        load = int(max(-1000, min(1000, round(sign * self.joint.load(now, self)))))
        self.set("present_load", load)
        if self.mode == 16:
            self.set("present_pwm", self.get("goal_pwm") if self.torque else 0)
        else:
            self.set("present_pwm", int(round(load * PWM_MAX / 1000)))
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

    def write(self, addr: int, data: bytes, now: float, log: GoalLog, addressed: int, inst: int,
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
