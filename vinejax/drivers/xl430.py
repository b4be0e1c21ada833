"""The XL430-W250 control table (Protocol 2.0): addresses, sizes, ranges, modes and units.

The one description of the servo's registers, read by the arm driver and the servo emulator.
"""

from __future__ import annotations

from dataclasses import dataclass

MODEL_NUMBER = 1060

@dataclass(frozen=True)
class Item:
    """One control-table item: address, size (bytes), whether it lives in EEPROM (writable only
    with torque off) and is writable, factory default, accepted range ``lo..hi``, signedness."""

    addr: int
    size: int
    name: str
    eeprom: bool
    writable: bool
    default: int
    lo: int = 0
    hi: int = 0
    signed: bool = False


#: Every item of the XL430-W250 control table, by address.
ITEMS_BY_ADDRESS: tuple[Item, ...] = (
    Item(0, 2, "model_number", True, False, 1060),
    Item(2, 4, "model_information", True, False, 0),
    Item(6, 1, "firmware_version", True, False, 46),
    Item(7, 1, "id", True, True, 1, 0, 252),
    Item(8, 1, "baud_rate", True, True, 1, 0, 7),
    Item(9, 1, "return_delay_time", True, True, 250, 0, 254),
    Item(10, 1, "drive_mode", True, True, 0, 0, 13),
    Item(11, 1, "operating_mode", True, True, 3, 0, 16),
    Item(12, 1, "secondary_id", True, True, 255, 0, 255),
    Item(13, 1, "protocol_type", True, True, 2, 1, 2),
    Item(20, 4, "homing_offset", True, True, 0, -1044479, 1044479, True),
    Item(24, 4, "moving_threshold", True, True, 10, 0, 1023),
    Item(31, 1, "temperature_limit", True, True, 72, 0, 100),
    Item(32, 2, "max_voltage_limit", True, True, 140, 60, 140),
    Item(34, 2, "min_voltage_limit", True, True, 60, 60, 140),
    Item(36, 2, "pwm_limit", True, True, 885, 0, 885),
    Item(44, 4, "velocity_limit", True, True, 265, 0, 1023),
    Item(48, 4, "max_position_limit", True, True, 4095, 0, 4095),
    Item(52, 4, "min_position_limit", True, True, 0, 0, 4095),
    Item(63, 1, "shutdown", True, True, 0x34, 0, 255),
    Item(64, 1, "torque_enable", False, True, 0, 0, 1),
    Item(65, 1, "led", False, True, 0, 0, 1),
    Item(68, 1, "status_return_level", False, True, 2, 0, 2),
    Item(69, 1, "registered_instruction", False, False, 0),
    Item(70, 1, "hardware_error_status", False, False, 0),
    Item(76, 2, "velocity_i_gain", False, True, 1000, 0, 16383),
    Item(78, 2, "velocity_p_gain", False, True, 100, 0, 16383),
    Item(80, 2, "position_d_gain", False, True, 4000, 0, 16383),
    Item(82, 2, "position_i_gain", False, True, 0, 0, 16383),
    Item(84, 2, "position_p_gain", False, True, 640, 0, 16383),
    Item(88, 2, "feedforward_2nd_gain", False, True, 0, 0, 16383),
    Item(90, 2, "feedforward_1st_gain", False, True, 0, 0, 16383),
    Item(98, 1, "bus_watchdog", False, True, 0, 0, 127),
    Item(100, 2, "goal_pwm", False, True, 0, -885, 885, True),
    Item(104, 4, "goal_velocity", False, True, 0, -265, 265, True),
    Item(108, 4, "profile_acceleration", False, True, 0, 0, 32767),
    Item(112, 4, "profile_velocity", False, True, 0, 0, 32767),
    Item(116, 4, "goal_position", False, True, 2048, 0, 4095, True),
    Item(120, 2, "realtime_tick", False, False, 0),
    Item(122, 1, "moving", False, False, 0),
    Item(123, 1, "moving_status", False, False, 0),
    Item(124, 2, "present_pwm", False, False, 0, signed=True),
    Item(126, 2, "present_load", False, False, 0, signed=True),
    Item(128, 4, "present_velocity", False, False, 0, signed=True),
    Item(132, 4, "present_position", False, False, 2048, signed=True),
    Item(136, 4, "velocity_trajectory", False, False, 0, signed=True),
    Item(140, 4, "position_trajectory", False, False, 0, signed=True),
    Item(144, 2, "present_input_voltage", False, False, 120),
    Item(146, 1, "present_temperature", False, False, 30),
)
ITEMS = {it.name: it for it in ITEMS_BY_ADDRESS}
ITEM_AT = {it.addr: it for it in ITEMS_BY_ADDRESS}
#: Bytes of the control table (the last item ends at 146).
TABLE_SIZE = 147


def _addr(name: str) -> int:
    return ITEMS[name].addr


ADDR_RETURN_DELAY = _addr("return_delay_time")
ADDR_DRIVE_MODE = _addr("drive_mode")
ADDR_OPERATING_MODE = _addr("operating_mode")
ADDR_SECONDARY_ID = _addr("secondary_id")
ADDR_HOMING_OFFSET = _addr("homing_offset")
ADDR_VELOCITY_LIMIT = _addr("velocity_limit")
ADDR_MAX_POSITION = _addr("max_position_limit")
ADDR_MIN_POSITION = _addr("min_position_limit")
ADDR_TORQUE_ENABLE = _addr("torque_enable")
ADDR_STATUS_RETURN_LEVEL = _addr("status_return_level")
ADDR_HARDWARE_ERROR = _addr("hardware_error_status")
ADDR_GOAL_PWM = _addr("goal_pwm")
ADDR_PROFILE_ACCELERATION = _addr("profile_acceleration")
ADDR_PROFILE_VELOCITY = _addr("profile_velocity")
ADDR_GOAL_POSITION = _addr("goal_position")
ADDR_MOVING_STATUS = _addr("moving_status")
ADDR_PRESENT_LOAD = _addr("present_load")
ADDR_PRESENT_VELOCITY = _addr("present_velocity")
ADDR_PRESENT_POSITION = _addr("present_position")
ADDR_PRESENT_VOLTAGE = _addr("present_input_voltage")

#: Operating Mode values of the XL430-W250 (address 11).
OPERATING_MODES = {"velocity": 1, "position": 3, "extended_position": 4, "pwm": 16}
#: Drive Mode bits (address 10).
DRIVE_REVERSE = 0x01
DRIVE_TIME_BASED = 0x04
#: Status Return Level (address 68): 0 answers PING only, 1 PING and READ, 2 every instruction.
STATUS_RETURN_ALL = 2
#: Profile Velocity / Acceleration under the time-based profile: milliseconds, at most this.
MAX_TIME_PROFILE_MS = 32737
#: Units: Present Velocity / Velocity Limit in rev/min, Present Load in 0.1 %.
RPM_UNIT = 0.229
LOAD_UNIT = 0.001
