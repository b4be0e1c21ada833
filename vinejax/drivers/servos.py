"""The PincherX 150 servo table (`robots/pincherx150/servos.json`) as typed data.

Conventions: a servo position in ticks maps to a joint angle by ``rad = (ticks - 2048) * 2π / 4096``
for every servo. A servo with the reverse bit set in Drive Mode turns the other way by itself, so
the driver never negates angles: the reverse bit is the mechanical mounting, written once at
connect. The gripper servo angle maps to the finger position (metres from the gripper centre to
one finger) through Interbotix's horn-and-arm linkage.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vinejax.drivers.xl430 import DRIVE_REVERSE, DRIVE_TIME_BASED, OPERATING_MODES
from vinejax.errors import RobotModelError
from vinejax.paths import PX150_DIR

SERVOS_JSON = PX150_DIR / "servos.json"


@dataclass(frozen=True)
class ServoSpec:
    """One servo of the chain.

    ``reverse`` is drive-mode bit 0; ``secondary_id`` is set on shadows (they execute packets sent
    to their master's ID and never answer them); ``min_ticks``/``max_ticks`` are the position limits
    written to the servo's EEPROM.
    """

    name: str
    id: int
    joint: str
    reverse: bool
    secondary_id: int | None
    min_ticks: int
    max_ticks: int
    operating_mode: str

    @property
    def is_shadow(self) -> bool:
        return self.secondary_id is not None

    @property
    def drive_mode(self) -> int:
        """The Drive Mode register value the driver writes: reverse bit + time-based profile."""
        return (DRIVE_REVERSE if self.reverse else 0) | DRIVE_TIME_BASED

    @property
    def operating_mode_value(self) -> int:
        return OPERATING_MODES[self.operating_mode]


@dataclass(frozen=True)
class GripperSpec:
    """Gripper linkage and PWM settings. Lengths in metres, PWM in units of 0.113 %."""

    horn_radius_m: float
    arm_length_m: float
    finger_limits_m: tuple[float, float]
    pwm_open: int
    pwm_close: int
    pwm_limit: int

    def finger_from_angle(self, angle_rad: float) -> float:
        """Finger position (m from the gripper centre) for a gripper servo angle (rad)."""
        r, arm = self.horn_radius_m, self.arm_length_m
        a1 = r * math.sin(angle_rad)
        c2 = r * r - a1 * a1
        return a1 + math.sqrt(max(arm * arm - c2, 0.0))

    def angle_from_finger(self, finger_m: float) -> float:
        """Gripper servo angle (rad) that puts a finger at ``finger_m`` (the exact inverse of
        :meth:`finger_from_angle` on [-π/2, π/2]: sin θ = (x² + r² − L²) / (2 r x))."""
        r, arm = self.horn_radius_m, self.arm_length_m
        x = float(finger_m)
        s = (x * x + r * r - arm * arm) / (2.0 * r * x)
        return math.asin(min(1.0, max(-1.0, s)))


@dataclass(frozen=True)
class ServoTable:
    """All servos of the arm, the arm joint order, named poses and the gripper."""

    model_number: int
    baud: int
    zero_ticks: int
    ticks_per_turn: int
    return_delay_time: int
    velocity_limit: int
    servos: tuple[ServoSpec, ...]
    arm_joints: tuple[str, ...]
    poses: dict[str, tuple[float, ...]]
    gripper: GripperSpec
    source: str = ""

    # --- look-ups -----------------------------------------------------------------------------
    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(s.id for s in self.servos)

    def by_id(self, servo_id: int) -> ServoSpec:
        for s in self.servos:
            if s.id == servo_id:
                return s
        raise KeyError(servo_id)

    def master(self, joint: str) -> ServoSpec:
        """The servo that answers for ``joint`` (not a shadow)."""
        for s in self.servos:
            if s.joint == joint and not s.is_shadow:
                return s
        raise KeyError(joint)

    @property
    def masters(self) -> tuple[ServoSpec, ...]:
        return tuple(s for s in self.servos if not s.is_shadow)

    @property
    def shadows(self) -> tuple[ServoSpec, ...]:
        return tuple(s for s in self.servos if s.is_shadow)

    @property
    def arm_servos(self) -> tuple[ServoSpec, ...]:
        """The master servos of the arm joints, in ``arm_joints`` order."""
        return tuple(self.master(j) for j in self.arm_joints)

    @property
    def gripper_servo(self) -> ServoSpec:
        return self.master("gripper")

    def joint_of(self, servo_id: int) -> str:
        """Name of the servo (e.g. ``shoulder_shadow``), for messages."""
        try:
            return self.by_id(servo_id).name
        except KeyError:
            return "unknown"

    # --- units ----------------------------------------------------------------------------------
    def ticks_to_rad(self, ticks):
        """Joint angle (rad) of servo ticks; works on scalars and arrays."""
        return (np.asarray(ticks, dtype=np.float64) - self.zero_ticks) * (2.0 * np.pi / self.ticks_per_turn)

    def rad_to_ticks(self, rad):
        """Servo ticks (rounded to the nearest integer) of a joint angle (rad)."""
        t = np.rint(np.asarray(rad, dtype=np.float64) * (self.ticks_per_turn / (2.0 * np.pi)) + self.zero_ticks)
        return t.astype(np.int64)

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.ticks_per_turn

    def arm_limits_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower (5,), upper (5,)) joint limits in rad from the servos' position limits."""
        lo = self.ticks_to_rad([s.min_ticks for s in self.arm_servos])
        hi = self.ticks_to_rad([s.max_ticks for s in self.arm_servos])
        return lo, hi

    # --- loading -------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> "ServoTable":
        """Read a servo table (default: ``robots/pincherx150/servos.json``). RobotModelError if bad."""
        path = Path(path) if path is not None else SERVOS_JSON
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise RobotModelError(f"servo table not found: {path}") from None
        except json.JSONDecodeError as e:
            raise RobotModelError(f"servo table {path} is not valid JSON: {e}") from None
        try:
            servos = tuple(
                ServoSpec(
                    name=str(s["name"]),
                    id=int(s["id"]),
                    joint=str(s["joint"]),
                    reverse=bool(int(s["drive_mode"]) & DRIVE_REVERSE),
                    secondary_id=None if s.get("secondary_id") is None else int(s["secondary_id"]),
                    min_ticks=int(s["min_ticks"]),
                    max_ticks=int(s["max_ticks"]),
                    operating_mode=str(s["operating_mode"]),
                )
                for s in data["servos"]
            )
            g = data["gripper"]
            table = cls(
                model_number=int(data["model_number"]),
                baud=int(data["baud"]),
                zero_ticks=int(data["zero_ticks"]),
                ticks_per_turn=int(data["ticks_per_turn"]),
                return_delay_time=int(data["return_delay_time"]),
                velocity_limit=int(data["velocity_limit"]),
                servos=servos,
                arm_joints=tuple(data["arm_joints"]),
                poses={k: tuple(float(x) for x in v) for k, v in data["poses"].items()},
                gripper=GripperSpec(
                    horn_radius_m=float(g["horn_radius_m"]),
                    arm_length_m=float(g["arm_length_m"]),
                    finger_limits_m=(float(g["finger_limits_m"][0]), float(g["finger_limits_m"][1])),
                    pwm_open=int(g["pwm_open"]),
                    pwm_close=int(g["pwm_close"]),
                    pwm_limit=int(g["pwm_limit"]),
                ),
                source=str(path),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise RobotModelError(f"servo table {path} is malformed: {e!r}") from None
        table._validate()
        return table

    def _validate(self) -> None:
        ids = [s.id for s in self.servos]
        if len(set(ids)) != len(ids) or not all(0 <= i <= 252 for i in ids):
            raise RobotModelError(f"servo table {self.source}: IDs must be unique and in 0..252, got {ids}")
        for s in self.servos:
            if s.operating_mode not in OPERATING_MODES:
                raise RobotModelError(f"servo {s.id}: unknown operating mode {s.operating_mode!r}")
            if not 0 <= s.min_ticks < s.max_ticks <= self.ticks_per_turn - 1:
                raise RobotModelError(f"servo {s.id}: bad position limits {s.min_ticks}..{s.max_ticks}")
            if s.is_shadow:
                master = self.master(s.joint)
                if s.secondary_id != master.id:
                    raise RobotModelError(f"shadow {s.id} must have its master's ID {master.id} as secondary ID")
        for j in self.arm_joints:
            try:
                self.master(j)
            except KeyError:
                raise RobotModelError(f"arm joint {j!r} has no servo in {self.source}") from None
        for name, q in self.poses.items():
            if len(q) != len(self.arm_joints):
                raise RobotModelError(f"pose {name!r} has {len(q)} values, the arm has {len(self.arm_joints)} joints")
