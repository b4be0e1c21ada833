"""``run_sim``: simulated pick-and-place trials (emulated PincherX 150, synthetic trusses in reach).

The arm is the real driver talking to the protocol-level servo emulator (:func:`start_sim_arm`),
its goal guard given the set-up's table plane. An attempt succeeds when the planned grasp lies on
the TRUE peduncle, between two TRUE junctions and clear of them, closing across the stem
(:func:`~vinejax.evaluate.truth.check_grasp_on_truth`), every motion reached its target with no
servo fault, and in 3D (:class:`Judge3D`) no part of the arm went below the table plane along the
goals the emulator received, and the fingertips at the grasp reached under the stem while
staying above the table; a 3D failure is a ``control`` failure. At the end a ``sim_audit`` event
logs the lowest part over every goal the emulator received in the run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.control.log import PickLog, Summary
from vinejax.control.pick_place import ActParams, PickPlace
from vinejax.drivers.safety import TOOL_LINK, GoalGuard, arm_collision
from vinejax.drivers.servos import ServoTable
from vinejax.evaluate.truth import check_grasp_on_truth
from vinejax.features import Grasp2D
from vinejax.sim.arm import start_sim_arm
from vinejax.sim.camera import SimTrussCamera
from vinejax.sim.emulator import ServoChainEmulator
from vinejax.sim.faults import FaultInjector
from vinejax.sim.scenes import Reach, truss_in_reach

#: Joint-space samples checked between two consecutive goals the emulator received.
_PATH_SAMPLES = 8


class Judge3D:
    """Judges an executed attempt in 3D from what the emulator received.

    ``__call__(rec)`` returns ``(ok, reason, figures)``: every goal set the arm's master servos
    received since :meth:`mark` (and ``_PATH_SAMPLES`` joint-space samples between consecutive
    ones) keeps every part of the URDF collision model at or above ``setup.table_height_m``; at
    the ``grasp`` step the fingertips are between the table and the stem's underside
    (``setup.peduncle_z_m - stem_width_mm / 2``).
    """

    def __init__(self, emu: ServoChainEmulator, setup: CameraSetup, table: ServoTable, stem_width_mm: float,
                 mount_radius_m: float):
        self.emu, self.setup, self.table = emu, setup, table
        self.stem_radius_m = 0.5e-3 * float(stem_width_mm)
        model = arm_collision()
        self.model = model
        self._measure = GoalGuard(table, points_fn=model.points, limits=(model.lower, model.upper),
                                  table_z=setup.table_height_m, clearance_m=0.0, mount_radius_m=mount_radius_m)
        self._tool = model.robot.chain(TOOL_LINK)
        self._masters = [s.id for s in table.arm_servos]
        self._start = 0
        self._last: dict[int, int] = {}

    def mark(self) -> None:
        """Start a new attempt: only goals from now on are judged."""
        self._start = len(self.emu.goal_records())

    def goal_sets(self, start: int | None = None) -> np.ndarray:
        """Arm goals ``(M, 5)`` rad received since :meth:`mark` (or since goal-log entry
        ``start``): after each packet that carried Goal Positions, the five masters' latest goals."""
        records = self.emu.goal_records(self._start if start is None else start)
        last = dict(self._last) if start is None else {}
        out = []
        for k, r in enumerate(records):
            if r.servo_id in self._masters:
                last[r.servo_id] = r.ticks
            # the goals of one packet (a Sync Write) share its arrival time: one pose, not five
            packet_done = k + 1 == len(records) or records[k + 1].t != r.t
            if packet_done and len(last) == len(self._masters):
                out.append([last[i] for i in self._masters])
        if start is None:
            self._last = last
        return self.table.ticks_to_rad(np.asarray(out, float).reshape(-1, len(self._masters)))

    def lowest_along(self, goals: np.ndarray) -> tuple[str, float]:
        """``(part, z m)`` of the lowest checked point over ``goals (M, 5)`` and the joint-space
        segments between consecutive ones."""
        s = np.linspace(0.0, 1.0, _PATH_SAMPLES + 1)[1:, None]  # each segment's samples, its goal included
        path = [goals[:1]] + [a + s * (b - a) for a, b in zip(goals[:-1], goals[1:])]
        part, _k, z = self._measure.lowest(np.concatenate(path))
        return part, z

    def audit(self) -> dict[str, Any]:
        """Every goal the emulator received in the run: how many, and the lowest part and its z."""
        goals = self.goal_sets(start=0)
        if not len(goals):
            return {"goals": 0}
        part, z = self.lowest_along(goals)
        return {"goals": int(len(goals)), "lowest_part": part, "lowest_z_m": round(z, 4),
                "table_z_m": self.setup.table_height_m}

    def fingertip_z(self, q: np.ndarray) -> float:
        """Base-frame z (m) of the fingertip centre at arm angles ``q (5,)`` rad."""
        T = np.asarray(self._tool.fk(np.asarray(q, np.float32)[None, :]), float)[0]
        return float(T[2, 3] + self.model.fingertip_beyond_tool_m() * T[2, 0])

    def __call__(self, rec: dict[str, Any]) -> tuple[bool, str, dict[str, Any]]:
        goals = self.goal_sets()
        figures: dict[str, Any] = {"goals_checked": int(len(goals))}
        if len(goals):
            part, z = self.lowest_along(goals)
            figures.update(lowest_part=part, lowest_z_m=round(z, 4))
            if z < self.setup.table_height_m:
                return False, (f"table contact: {part} went to z={z:.4f} m, below the table plane "
                               f"z={self.setup.table_height_m:.3f} m"), figures
        grasp = next((m for m in rec.get("motions", []) if m.get("step") == "grasp" and "target" in m), None)
        if grasp is not None:
            tip = self.fingertip_z(np.asarray(grasp["target"], float))
            underside = self.setup.peduncle_z_m - self.stem_radius_m
            figures.update(fingertip_z_m=round(tip, 4), stem_underside_z_m=round(underside, 4))
            if tip < self.setup.table_height_m:
                return False, f"fingertips at z={tip:.4f} m at the grasp, below the table plane", figures
            if tip >= underside:
                return False, (f"fingertips at z={tip:.4f} m at the grasp do not reach under the stem "
                               f"(underside z={underside:.4f} m)"), figures
        return True, "", figures


def start_pose(table: ServoTable, guard: GoalGuard) -> str:
    """The rest pose the emulated arm starts in: ``sleep`` if it is clear of the table, else ``home``."""
    lowest = guard.lowest(np.asarray(table.poses["sleep"], float)[None, :])[2]
    return "sleep" if lowest >= guard.table_z + guard.clearance_m else "home"


def run_sim(planner: Any, trials: int, *, log: PickLog | None = None, act: ActParams | None = None, seed: int = 0,
            fault_rate: float = 0.0, on_attempt: Callable[[dict[str, Any]], None] | None = None,
            camera_stops_after: int | None = None, reach: Reach | None = None,
            time_scale: float = 5.0) -> Summary:
    """Run ``trials`` simulated attempts (emulated PincherX 150, synthetic trusses in reach).

    Args:
        planner: a :class:`~vinejax.control.planner.Planner`; its set-up is the simulated camera's
            and its table plane the goal guard's.
        trials: number of attempts.
        log: a :class:`~vinejax.control.log.PickLog` (default: in memory).
        act: :class:`~vinejax.control.pick_place.ActParams` (default: 1 s moves).
        seed: trial ``k`` shows the truss of seed ``seed + k``.
        fault_rate: probability of an injected servo fault per attempt.
        camera_stops_after: simulate a camera unplugged after this many frames.
        reach: where trusses are put (default :class:`Reach`).
        time_scale: the emulated servos move this many times faster than real time.

    Returns:
        the run's :class:`~vinejax.control.log.Summary`.

    Raises:
        RunAborted: the camera stopped or the arm did not recover (logged, arm made safe).
    """
    setup = planner.setup
    reach = reach if reach is not None else Reach()
    act = act if act is not None else ActParams(move_s=1.0)
    log = log if log is not None else PickLog(None)
    camera = SimTrussCamera(setup, source=lambda k: truss_in_reach(seed + k, setup, reach),
                            stop_after=camera_stops_after)
    table = ServoTable.load()
    guard = GoalGuard.for_px150(table, table_z=setup.table_height_m)
    with start_sim_arm(time_scale=time_scale, pose=start_pose(table, guard), guard=guard) as (arm, emu):
        injector = FaultInjector(emu, np.random.default_rng([int(seed), 991]), fault_rate,
                                 act.move_s / time_scale)
        judge3d = Judge3D(emu, setup, table, planner.gripper.stem_width_mm, guard.mount_radius_m)

        def before(trial: int) -> None:
            judge3d.mark()
            injector(trial)

        def judge(plan: Any) -> tuple[bool, dict[str, Any]]:
            truss = camera.last_truss
            check = check_grasp_on_truth(plan.grasp or Grasp2D(False), truss.truth)
            return check.ok, {"sim": {"seed": int(truss.seed), "shift_px": truss.truth.extra.get("shift_px"),
                                      "fault": injector.current},
                              "truth": truss.truth.to_json(), "truth_check": check.to_json()}

        def judge_motion(rec: dict[str, Any]) -> tuple[bool, str]:
            ok, reason, figures = judge3d(rec)
            rec.setdefault("sim", {})["3d"] = figures
            return ok, reason

        routine = PickPlace(arm, camera, planner, log=log, act=act, judge=judge, before_attempt=before,
                            judge_motion=judge_motion)
        try:
            summary = routine.run(trials, on_attempt=on_attempt)
        finally:
            injector.cancel()
        routine.rest()
        log.event("sim_audit", **judge3d.audit())
    return summary
