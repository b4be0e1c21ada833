"""Mechanics of the emulated servos: a joint's angle over time under the XL430's profiles.

A :class:`Joint` is one degree of freedom (rad, URDF convention) driven by a master servo and
optional shadows; its motion is a :class:`Trajectory`: a trapezoid in time towards a goal, or a
constant-speed PWM run between two stops. Times come from the emulator's clock (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from vinejax.sim.servo import EmulatedServo

RPM_UNIT = 0.229  # Present Velocity / Velocity Limit unit, rev/min
_ACC_UNIT = 214.577  # Profile Acceleration unit in velocity-based mode, rev/min²
PWM_MAX = 885
_NO_LOAD_SPEED = 57.0 * 2 * math.pi / 60  # rad/s at 12 V, full PWM (XL430-W250 spec)
TICKS_PER_RAD = 4096 / (2 * math.pi)


@dataclass
class Trajectory:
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


def trapezoid_times(delta: float, time_based: bool, prof_vel: int, prof_acc: int, vel_limit: int,
                     time_scale: float = 1.0) -> tuple[float, float]:
    """(total time, acceleration time) in s of a move of |delta| rad under the servo's profile,
    divided by ``time_scale`` (an emulator running faster than real time)."""
    T, Ta = _trapezoid_times_real(delta, time_based, prof_vel, prof_acc, vel_limit)
    return T / time_scale, Ta / time_scale


def _trapezoid_times_real(delta: float, time_based: bool, prof_vel: int, prof_acc: int,
                          vel_limit: int) -> tuple[float, float]:
    dist = abs(delta)
    max_speed = max(vel_limit, 1) * RPM_UNIT * 2 * math.pi / 60
    if time_based and prof_vel > 0:
        T = prof_vel / 1000.0
        Ta = min(prof_acc / 1000.0, T / 2)
        # the servo cannot exceed its velocity limit: stretch the move if needed
        if T - Ta > 0 and dist / (T - Ta) > max_speed:
            T = dist / max_speed + Ta
        return T, Ta
    speed = max_speed if (time_based or prof_vel == 0) else min(prof_vel * RPM_UNIT * 2 * math.pi / 60, max_speed)
    if time_based or prof_acc == 0:
        return dist / speed, 0.0
    acc = prof_acc * _ACC_UNIT * 2 * math.pi / 3600
    Ta = speed / acc
    if dist < speed * Ta:  # triangle
        Ta = math.sqrt(dist / acc)
        return 2 * Ta, Ta
    return dist / speed + Ta, Ta


class Joint:
    """A mechanical degree of freedom driven by one master servo and optional shadows."""

    def __init__(self, name: str, theta: float, gravity: float = 0.0, stops: tuple[float, float] | None = None,
                 time_scale: float = 1.0):
        self.name = name
        self.time_scale = time_scale
        self.servos: list[EmulatedServo] = []
        self.traj = Trajectory(theta0=theta, t0=0.0, theta1=theta)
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
        self.traj = Trajectory(theta0=theta, t0=now, theta1=theta)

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
            self.traj = Trajectory(theta0=theta, t0=now, theta1=theta)
            return
        if s.mode == 16:  # PWM
            pwm = s.get("goal_pwm")
            omega = s._frame_sign() * pwm / PWM_MAX * _NO_LOAD_SPEED * self.time_scale
            lo, hi = self.stops if self.stops else (-math.inf, math.inf)
            if self.obstacle is not None and omega < 0:
                lo = max(lo, self.obstacle) if theta >= self.obstacle else lo
            self.traj = Trajectory(theta0=theta, t0=now, omega=omega, lo=lo, hi=hi)
            return
        target = s.goal_theta if s.goal_theta is not None else theta
        T, Ta = trapezoid_times(target - theta, s.time_based, s.get("profile_velocity"),
                                 s.get("profile_acceleration"), s.get("velocity_limit"), self.time_scale)
        self.traj = Trajectory(theta0=theta, t0=now, theta1=target, duration=T, accel=Ta)

    def load(self, now: float, who: EmulatedServo) -> float:
        """Load (0.1 %, joint direction) that servo ``who`` feels."""
        theta, omega, moving = self.state(now)
        if not who.torque:
            return 0.0
        if who.mode == 16:
            pwm = who.get("goal_pwm")
            force = pwm / PWM_MAX * 1000 * who._frame_sign()
            return force if not moving else 0.1 * force
        load = self.gravity * math.sin(theta) + 100.0 * omega / (math.pi * self.time_scale)
        if self.block is not None and who.goal_theta is not None:
            # pushing against the obstacle: PWM = P gain / 128 x position error (XL430 P control)
            wanted, _, _ = self.traj.at(now)
            load += who.get("position_p_gain") / 128 * (wanted - theta) * TICKS_PER_RAD * 1000 / PWM_MAX
        # a shadow whose Homing Offset disagrees with its master pulls against it
        driver = self._driver()
        if driver is not None and driver is not who and who.goal_theta is not None and driver.goal_theta is not None:
            load += 2.0 * (who.goal_theta - driver.goal_theta) * TICKS_PER_RAD
        elif driver is who:
            for other in self.servos:
                if other is not who and other.torque and other.goal_theta is not None and who.goal_theta is not None:
                    load += 2.0 * (who.goal_theta - other.goal_theta) * TICKS_PER_RAD
        return load
