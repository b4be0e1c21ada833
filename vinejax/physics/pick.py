"""The pick-and-place sequence executed in MuJoCo, judged from contacts and poses.

    result = execute(cell, plan_targets, finger_m=0.03)
    result.outcome      # "success" | "slip" | "fruit_contact" | "collision" | "no_grasp"

The steps and their timing are those of the real routine (``vinejax.control.pick_place``): the
arm starts at home with the gripper open; pre-grasp → open (to the planned width) → grasp →
close → lift → place → release, each arm move a time-based profile of ``move_s`` with a quarter
of it accelerating (stretched when a joint would pass the velocity limit, as the driver does),
the gripper driven by PWM (closing: kept on once the fingers stall on the stem).

Outcome, first match wins:
``collision``: before the close, an arm part touched the table, a non-finger part touched the
truss, or a finger touched a tomato during the move to the pre-grasp;
``fruit_contact``: a finger touched a tomato while descending onto the stem or closing;
``no_grasp``: after the close the two fingers do not both hold the stem;
``success``: the grasped stem rose by at least ``lift_min_m`` at the end of the lift and both
fingers still hold the stem at the end of the place move;
``slip``: held after the close but not lifted that far, or lost before the end of the place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinejax.errors import InputError
from vinejax.physics.arm import ARM, STEM
from vinejax.physics.cell import CLASS_NAMES, Cell

OUTCOMES = ("success", "slip", "fruit_contact", "collision", "no_grasp")
#: Steps executed, in order (name, kind), as in the real routine up to the release.
STEPS = (("pre_grasp", "move"), ("open", "open"), ("grasp", "move"), ("close", "close"),
         ("lift", "move"), ("place", "move"), ("release", "release"))


@dataclass(frozen=True)
class Timing:
    """Timing of the simulated routine (s) and the judging thresholds.

    Attributes:
        move_s: duration of each arm move (the real routine's 1.5 s).
        accel_fraction: share of a move spent accelerating (the driver's 0.25).
        velocity_limit: joint speed limit, rad/s (Velocity_Limit 131 × 0.229 rpm).
        settle_s: time the truss settles on the table before the first move.
        wait_s: longest wait after a move's profile for the joints to come to rest.
        tol_rad: a move is reached within this (the driver's wait tolerance).
        gripper_timeout_s: longest open/close.
        release_s: time the gripper opens at the release.
        control_dt: how often goals are updated and contacts read.
        contact_min_n: contacts weaker than this do not count.
        lift_min_m: smallest rise of the grasped stem that counts as lifted.
        trace_dt: sampling of the height trace in the record.
        stop_when_decided: end the attempt after the close when a collision or a fruit contact
            has decided it (``carried`` is then ``""``); else the whole sequence runs.
    """

    move_s: float = 1.5
    accel_fraction: float = 0.25
    velocity_limit: float = 131 * 0.229 * 2 * math.pi / 60
    settle_s: float = 0.5
    wait_s: float = 0.5
    tol_rad: float = 0.02
    gripper_timeout_s: float = 2.0
    release_s: float = 0.8
    control_dt: float = 0.004
    contact_min_n: float = 0.2
    lift_min_m: float = 0.05
    trace_dt: float = 0.05
    stop_when_decided: bool = False


def profile(q0: np.ndarray, q1: np.ndarray, duration: float, accel_fraction: float,
            velocity_limit: float) -> tuple[float, Any]:
    """Time-based trapezoidal profile from ``q0`` to ``q1`` (5,): ``(duration, t -> q(t))``; the
    duration is stretched when the peak speed would pass ``velocity_limit``."""
    dq = np.asarray(q1, float) - np.asarray(q0, float)
    a = accel_fraction
    peak = float(np.max(np.abs(dq))) / (duration * (1 - a)) if duration > 0 else math.inf
    if peak > velocity_limit:
        duration = float(np.max(np.abs(dq))) / (velocity_limit * (1 - a)) * 1.02
    ta = a * duration
    v = 1.0 / (duration - ta)

    def at(t: float) -> np.ndarray:
        if t <= 0:
            s = 0.0
        elif t >= duration:
            s = 1.0
        elif t < ta:
            s = 0.5 * v * t * t / ta
        elif t <= duration - ta:
            s = v * (t - ta / 2)
        else:
            s = 1.0 - 0.5 * v * (duration - t) ** 2 / ta
        return q0 + s * dq

    return duration, at


@dataclass
class PhysicsResult:
    """One simulated attempt.

    Attributes:
        outcome: one of :data:`OUTCOMES`; ``reason`` one line saying why.
        steps: per step: name, start/end time (s), largest joint error at its end (rad), finger
            position (m).
        contacts: per step, per contact kind (``"finger-tomato"``, ``"arm-table"``, ...): largest
            normal force (N), first time (s) and the geoms involved.
        trace: ``{"t", "tool_z", "truss_com_z", "grasped_z", "finger_m", "grip_stem_n"}`` lists
            sampled every ``trace_dt`` (m, N).
        lift_m: rise of the grasped stem at the end of the lift (m, NaN without a grasp).
        sim_s / wall_s: simulated and wall-clock time of the attempt.
        carried: what happened to the truss after the close, whatever touched it before
            (``success``, ``slip`` or ``no_grasp``): the whole sequence always runs.
    """

    outcome: str
    reason: str
    steps: list[dict[str, Any]] = field(default_factory=list)
    contacts: dict[str, dict[str, Any]] = field(default_factory=dict)
    trace: dict[str, list[float]] = field(default_factory=dict)
    lift_m: float = float("nan")
    sim_s: float = 0.0
    wall_s: float = 0.0
    carried: str = ""

    def to_json(self) -> dict[str, Any]:
        def r(v: float, k: int = 4) -> float | None:
            return None if not math.isfinite(v) else round(float(v), k)

        return {"outcome": self.outcome, "reason": self.reason, "carried": self.carried, "steps": self.steps,
                "contacts": self.contacts, "lift_m": r(self.lift_m),
                "trace": {k: [r(x, 4) for x in v] for k, v in self.trace.items()},
                "sim_s": r(self.sim_s, 3), "wall_s": r(self.wall_s, 3),
                "realtime_factor": r(self.sim_s / self.wall_s, 2) if self.wall_s > 0 else None}


class _Run:
    """State of one execution: stepping, contact bookkeeping, the trace."""

    def __init__(self, cell: Cell, timing: Timing):
        self.cell, self.tm = cell, timing
        self.n_ctrl = max(1, int(round(timing.control_dt / cell.model.opt.timestep)))
        self.step_name = "settle"
        self.contacts: dict[str, dict[str, Any]] = {}
        self.stem_hold = [False, False]   # each finger touches the stem now
        self.grip_stem_n = 0.0
        self.grasped_geom = -1
        self.grasped_body = -1
        self.grasped_local = np.zeros(3)
        self.trace: dict[str, list[float]] = {k: [] for k in ("t", "tool_z", "truss_com_z", "grasped_z",
                                                               "finger_m", "grip_stem_n")}
        self._next_trace = 0.0

    def advance(self) -> None:
        """One control period: step the physics, read the contacts, sample the trace."""
        c = self.cell
        c.step(self.n_ctrl)
        hold = [False, False]
        grip = 0.0
        for a, b, ga, gb, f in c.contacts():
            if f < self.tm.contact_min_n:
                continue
            finger = int(c.geom_finger[ga]) if a == ARM else -1
            kind_a = "finger" if finger >= 0 else "arm"
            kind = f"{kind_a}-{CLASS_NAMES[b]}"
            rec = self.contacts.setdefault(self.step_name, {}).setdefault(
                kind, {"max_n": 0.0, "first_s": round(c.time, 3), "geoms": []})
            rec["max_n"] = round(max(rec["max_n"], f), 3)
            if len(rec["geoms"]) < 6:   # names only while the record still takes them (hot loop)
                pair = f"{c.geom_name(ga)}|{c.geom_name(gb)}"
                if pair not in rec["geoms"]:
                    rec["geoms"].append(pair)
            if finger >= 0 and b == STEM:
                hold[finger] = True
                grip += f
        self.stem_hold = hold
        self.grip_stem_n = grip
        if c.time >= self._next_trace:
            self._next_trace = c.time + self.tm.trace_dt
            tr = self.trace
            tr["t"].append(c.time)
            tr["tool_z"].append(float(c.tool_position()[2]))
            tr["truss_com_z"].append(float(c.truss_com()[2]))
            tr["grasped_z"].append(self.grasped_z())
            tr["finger_m"].append(c.finger_m())
            tr["grip_stem_n"].append(grip)

    def grab_point(self) -> None:
        """Fix the stem point the fingers close on: the point of the stem capsule nearest the
        tool, kept in that capsule's body frame (its height is tracked from then on)."""
        c = self.cell
        g = _nearest_stem_geom(c)
        self.grasped_geom = g
        if g < 0:
            return
        d = c.data
        tool = c.tool_position()
        # the capsule's axis is its geom z; project the tool point on the segment
        centre, axis = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
        half = float(c.model.geom_size[g][1])
        p = centre + np.clip(float((tool - centre) @ axis), -half, half) * axis
        b = c.model.geom_bodyid[g]
        R = d.xmat[b].reshape(3, 3)
        self.grasped_body = int(b)
        self.grasped_local = R.T @ (p - d.xpos[b])

    def grasped_z(self) -> float:
        if self.grasped_geom < 0:
            return float("nan")
        d = self.cell.data
        b = self.grasped_body
        return float((d.xpos[b] + d.xmat[b].reshape(3, 3) @ self.grasped_local)[2])

    def had(self, steps: tuple[str, ...], kind: str) -> dict[str, Any] | None:
        for s in steps:
            rec = self.contacts.get(s, {}).get(kind)
            if rec is not None:
                return {"step": s, **rec}
        return None

    # -- actions ----------------------------------------------------------------------------
    def hold(self, seconds: float, q: np.ndarray | None = None, force: float | None = None) -> None:
        c = self.cell
        if q is not None or force is not None:
            c.goal(c.data.ctrl[c.arm_act] if q is None else q, force)
        t_end = c.time + seconds
        while c.time < t_end - 1e-9:
            self.advance()

    def move(self, target: np.ndarray) -> float:
        """Arm move to ``target`` (5,) rad; returns the largest joint error at its end (rad)."""
        c, tm = self.cell, self.tm
        q0 = np.array(c.data.ctrl[c.arm_act])
        duration, at = profile(q0, target, tm.move_s, tm.accel_fraction, tm.velocity_limit)
        t0 = c.time
        while c.time - t0 < duration:
            c.goal(at(c.time - t0 + tm.control_dt))
            self.advance()
        c.goal(target)
        t_wait = c.time + tm.wait_s
        while c.time < t_wait:
            self.advance()
            if (np.max(np.abs(c.arm_q() - target)) <= tm.tol_rad
                    and np.max(np.abs(c.data.qvel[c.arm_qvel])) < 0.02):
                break
        return float(np.max(np.abs(c.arm_q() - target)))

    def gripper_to(self, finger_m: float) -> None:
        """Open or close by PWM until the fingers reach ``finger_m`` (m), then PWM 0."""
        c, tm = self.cell, self.tm
        f = c.dyn.gripper_force_n
        t_end = c.time + tm.gripper_timeout_s
        sign = 1.0 if finger_m > c.finger_m() else -1.0
        c.goal(c.data.ctrl[c.arm_act], sign * f)
        while c.time < t_end and sign * (finger_m - c.finger_m()) > 2e-4:
            self.advance()
        c.goal(c.data.ctrl[c.arm_act], 0.0)
        self.hold(0.1)

    def close(self) -> None:
        """Close by PWM until the fingers stop (on the stem, or at their limit); PWM stays on."""
        c, tm = self.cell, self.tm
        c.goal(c.data.ctrl[c.arm_act], -c.dyn.gripper_force_n)
        t0 = c.time
        still = 0.0
        while c.time - t0 < tm.gripper_timeout_s:
            self.advance()
            moving = abs(c.finger_speed()) > 1e-3
            still = 0.0 if moving or c.time - t0 < 0.1 else still + tm.control_dt
            if still >= 0.15:
                break


def execute(cell: Cell, targets: dict[str, Any], finger_m: float | None = None,
            timing: Timing | None = None, frames: Any = None) -> PhysicsResult:
    """Run the sequence of :data:`STEPS` in ``cell`` and classify the attempt.

    Args:
        cell: a fresh :class:`Cell` with the truss (its state is advanced).
        targets: joint targets ``(5,)`` rad for ``pre_grasp``, ``grasp``, ``lift``, ``place``.
        finger_m: finger position (m) to open to before the grasp (None: fully open, 0.037).
        timing: step timing and thresholds.
        frames: optional ``(step name, cell) -> None`` called at the end of every step (views).

    Raises:
        InputError: a missing or non-finite target.
    """
    import time

    tm = timing if timing is not None else Timing()
    for k in ("pre_grasp", "grasp", "lift", "place"):
        q = np.asarray(targets.get(k, np.full(5, np.nan)), float)
        if q.shape != (5,) or not np.all(np.isfinite(q)):
            raise InputError(f"physics: joint target {k!r} must be 5 finite angles, got {targets.get(k)!r}")
    t_wall = time.perf_counter()
    run = _Run(cell, tm)
    open_m = 0.037 if finger_m is None else float(np.clip(finger_m, 0.015, 0.037))
    run.hold(tm.settle_s, q=np.zeros(5), force=0.0)
    if frames is not None:
        frames("start", cell)
    steps: list[dict[str, Any]] = []
    lift_rise = float("nan")
    z_grasped0 = float("nan")
    held_after_close = held_after_lift = held_after_place = False
    for name, kind in STEPS:
        run.step_name = name
        rec: dict[str, Any] = {"step": name, "t0": round(cell.time, 3)}
        if kind == "move":
            rec["max_err_rad"] = round(run.move(np.asarray(targets[name], float)), 4)
        elif kind == "open":
            run.gripper_to(open_m)
        elif kind == "close":
            run.grab_point()
            z_grasped0 = run.grasped_z()
            run.close()
        else:
            run.hold(tm.release_s, force=cell.dyn.gripper_force_n)
        rec.update(t1=round(cell.time, 3), finger_m=round(cell.finger_m(), 5),
                   tool=[round(float(v), 4) for v in cell.tool_position()],
                   holds_stem=all(run.stem_hold), grip_stem_n=round(run.grip_stem_n, 3))
        steps.append(rec)
        if frames is not None:
            frames(name, cell)
        if name == "close":
            held_after_close = all(run.stem_hold)
        elif name == "lift":
            held_after_lift = all(run.stem_hold)
            lift_rise = run.grasped_z() - z_grasped0
        elif name == "place":
            held_after_place = all(run.stem_hold)
        if name == "close" and tm.stop_when_decided and _judge_before_lift(run) is not None:
            break
    decided = _judge_before_lift(run)
    carried, carried_reason = _judge_after(held_after_close, held_after_lift, held_after_place, lift_rise, tm)
    if decided is not None and len(steps) < len(STEPS):
        carried = ""
    outcome, reason = decided or (carried, carried_reason)
    return PhysicsResult(outcome, reason, steps, run.contacts, run.trace, lift_rise, cell.time,
                         time.perf_counter() - t_wall, carried)


def _nearest_stem_geom(cell: Cell) -> int:
    """The stem geom whose centre is nearest the tool point (what the fingers close on)."""
    if cell.truss is None:
        return -1
    ids = [cell.model.geom(n).id for n in cell.truss.stem_geoms]
    d = np.linalg.norm(cell.data.geom_xpos[ids] - cell.tool_position(), axis=1)
    return int(ids[int(np.argmin(d))])


def _judge_before_lift(run: _Run) -> tuple[str, str] | None:
    before = ("pre_grasp", "open", "grasp")
    for kind, what in (("arm-table", "an arm link touched the table"),
                       ("finger-table", "a finger touched the table"),
                       ("arm-tomato", "an arm link touched a tomato"),
                       ("arm-stem", "an arm link touched the stem")):
        hit = run.had(before, kind)
        if hit is not None:
            return "collision", f"{what} during {hit['step']} ({hit['max_n']:.2f} N)"
    hit = run.had(("pre_grasp", "open"), "finger-tomato")
    if hit is not None:
        return "collision", f"a finger touched a tomato during {hit['step']} ({hit['max_n']:.2f} N)"
    hit = run.had(("grasp", "close"), "finger-tomato")
    if hit is not None:
        return "fruit_contact", f"a finger touched a tomato during {hit['step']} ({hit['max_n']:.2f} N)"
    return None


def _judge_after(held_close: bool, held_lift: bool, held_place: bool, rise: float,
                 tm: Timing) -> tuple[str, str]:
    if not held_close:
        return "no_grasp", "after closing, the fingers do not both hold the stem"
    if held_lift and held_place and rise >= tm.lift_min_m:
        return "success", f"stem lifted {rise * 100:.1f} cm and held through the place"
    if not held_lift:
        return "slip", f"the stem left the fingers during the lift (rose {rise * 100:.1f} cm)"
    if rise < tm.lift_min_m:
        return "slip", f"held, but the grasped stem rose only {rise * 100:.1f} cm (< {tm.lift_min_m * 100:.0f} cm)"
    return "slip", "the stem left the fingers on the way to the place"


__all__ = ["OUTCOMES", "PhysicsResult", "STEPS", "Timing", "execute", "profile"]
