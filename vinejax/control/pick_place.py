"""The sense-plan-act pick-and-place routine (the paper's experiment), one logged attempt at a time.

    sense: camera frame → plan: Planner (detect → grasp → 3D pose → IK for 5 targets)
    act:   pre-grasp → open → grasp → close (caging) → lift → place → release → pre-place → home

Each attempt ends with an outcome: ``success`` or the paper's failure mode — ``vision`` (no usable
features or camera frame; in simulation also a grasp off the true peduncle), ``planning`` (no
grasp, or a target out of reach or refused by the driver's limit check before anything moved),
``control`` (a motion did not reach its target within tolerance, or the bus stopped answering) or
``overload`` (a servo reported a hardware error). After ``control`` / ``overload`` the arm is
recovered (reboot the faulted servos, open, home) before the next attempt. Ctrl-C (SIGINT) or
SIGTERM stops the run leaving the arm holding its pose (torque on) when it holds a truss, else
moving it to sleep (holding where it is when the guard refuses the sleep pose); it is never left
limp in mid-air, and an ``interrupted`` event is logged.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from vinejax.control.log import PickLog, Summary, code_version
from vinejax.control.planner import STAGES, Planner, PlanResult
from vinejax.errors import CameraError, DriverError, InputError, LimitError, ServoFault

#: Executed steps, in order: (name, kind) with kind "move" (a joint target of the plan),
#: "open" / "close" (gripper) or "home".
SEQUENCE = (("pre_grasp", "move"), ("open", "open"), ("grasp", "move"), ("close", "close"),
            ("lift", "move"), ("place", "move"), ("release", "open"), ("pre_place", "move"),
            ("home", "home"))


#: Inner fingertip distance = 2 * (finger position - FINGER_INNER_OFFSET_M): with the fingers at
#: their open limit (0.037 m) the pads are 35 mm apart (the open width of the paper's gripper).
FINGER_INNER_OFFSET_M = 0.0195


def grasp_finger_m(grasp: Any) -> float | None:
    """Finger position (m) that opens the pads to the opening the grasp core chose
    (``grasp.opening_mm``), or None (fully open) when the grasp does not say."""
    opening_mm = getattr(grasp, "opening_mm", None)
    if opening_mm is None or not math.isfinite(float(opening_mm)):
        return None
    return FINGER_INNER_OFFSET_M + float(opening_mm) / 2000.0


@dataclass(frozen=True)
class ActParams:
    """Motion timing and the reach tolerance.

    Attributes:
        move_s: duration of each arm move, s.
        tol_rad: a move counts as reached when every joint is within this of its target, rad.
    """

    move_s: float = 1.5
    tol_rad: float = 0.05


def is_hardware_fault(e: ServoFault) -> bool:
    """Whether a ServoFault is a servo hardware error (its Hardware Error Status is non-zero: the
    paper's "overload" failure) rather than a communication error (no or corrupt status packet)."""
    return e.hardware_bits != 0


class RunAborted(Exception):
    """The run cannot go on (camera gone, arm does not recover); the message says why."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived during a run; handled exactly like Ctrl-C (a KeyboardInterrupt)."""


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signal.Signals(signum).name}")


@contextmanager
def _sigterm_as_interrupt():
    """While a run goes on, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt)."""
    try:
        old = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: signals cannot be handled here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def _no_sigint():
    """Defer Ctrl-C and SIGTERM while the arm is being made safe (a second Ctrl-C must not leave
    it limp); a signal that arrived meanwhile is re-raised (KeyboardInterrupt / Terminated) when
    the block ends."""
    pending: list[int] = []
    try:
        old = {s: signal.signal(s, lambda signum, _f: pending.append(signum)) for s in _STOP_SIGNALS}
    except ValueError:  # not the main thread: nothing to defer
        yield
        return
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    if pending:
        if pending[0] == signal.SIGTERM:
            raise Terminated("signal SIGTERM (deferred while the arm was made safe)")
        raise KeyboardInterrupt


class PickPlace:
    """Runs pick-and-place attempts with a given arm, camera and planner, logging each one.

    Args:
        arm: a connected ``PincherArm`` (or anything with its interface).
        camera: ``RealSenseCamera`` / ``SimTrussCamera`` (``get_frame() -> Frame``).
        planner: a :class:`Planner` (warmed up or not).
        log: where attempt records go (default: in memory).
        act: motion timing and tolerance.
        judge: ``(PlanResult) -> (ok, record dict)`` run after a complete plan; in simulation the
            check against the synthetic truth. A failed judgement makes the outcome ``vision``.
        before_attempt: ``(trial) -> None`` called before each attempt (simulation: fault injection).
        judge_motion: ``(attempt record) -> (ok, reason)`` run after a sequence that completed; in
            simulation the 3D check (table contact, fingertip heights). A failed judgement makes
            the outcome ``control``.
    """

    def __init__(self, arm: Any, camera: Any, planner: Planner, *, log: PickLog | None = None,
                 act: ActParams | None = None,
                 judge: Callable[[PlanResult], tuple[bool, dict[str, Any]]] | None = None,
                 before_attempt: Callable[[int], None] | None = None,
                 judge_motion: Callable[[dict[str, Any]], tuple[bool, str]] | None = None):
        self.arm, self.camera, self.planner = arm, camera, planner
        self.log = log if log is not None else PickLog(None)
        self.act = act if act is not None else ActParams()
        self.judge = judge
        self.before_attempt = before_attempt
        self.judge_motion = judge_motion
        self.safe_state = ""  # what the last make-safe step left the arm doing
        self.holding = False  # gripper closed on a truss (between "close" and "release")

    # -- one attempt ------------------------------------------------------------------------
    def attempt(self, trial: int) -> dict[str, Any]:
        """Sense, plan and act once; returns (and logs) the attempt record.

        Raises:
            RunAborted: the camera stopped, or the arm could not be recovered (the record is logged
                first and the arm made safe).
            KeyboardInterrupt: after making the arm safe and logging an ``interrupted`` event.
        """
        rec: dict[str, Any] = {"event": "attempt", "trial": trial, "outcome": None, "reason": "",
                               "timing_ms": {}, "features": None, "plan": None, "motions": [],
                               "recovery": None}
        t_start = time.perf_counter()
        try:
            if self.before_attempt is not None:
                self.before_attempt(trial)
            try:
                frame = self.camera.get_frame()
            except CameraError as e:
                rec.update(outcome="vision", reason=f"camera: {e}")
                self._finish(rec, t_start)
                self._make_safe()
                raise RunAborted(f"camera stopped: {e}") from None
            t0 = time.perf_counter()
            try:
                plan = self.planner.plan(frame.rgb, frame.depth_m)
            except InputError as e:
                rec.update(outcome="vision", reason=f"unusable image: {e}")
                return self._finish(rec, t_start)
            rec["timing_ms"].update({k: v for k, v in plan.timing_ms.items() if k != "total"})
            rec["timing_ms"]["plan"] = (time.perf_counter() - t0) * 1e3
            rec["features"] = None if plan.features is None else plan.features.to_json()
            rec["plan"] = plan.to_json()
            judged_ok, judgement = True, None
            if self.judge is not None:
                judged_ok, judgement = self.judge(plan)
                rec.update(judgement)
            if not plan.ok:
                rec.update(outcome=plan.failure, reason=plan.reason)
                return self._finish(rec, t_start)
            t0 = time.perf_counter()
            outcome, reason = self._execute(plan, rec["motions"])
            rec["timing_ms"]["motion"] = (time.perf_counter() - t0) * 1e3
            if outcome == "success" and self.judge_motion is not None:
                moved_ok, why = self.judge_motion(rec)
                if not moved_ok:
                    outcome, reason = "control", why
            if outcome in ("control", "overload") or (outcome == "planning" and reason.startswith("refused")):
                rec["recovery"] = self.recover()
            if outcome == "success" and not judged_ok:
                outcome = "vision"
                reason = (judgement or {}).get("truth_check", {}).get("reason", "judged a miss")
                reason = f"grasp missed the true peduncle: {reason}"
            rec.update(outcome=outcome, reason=reason)
            self._finish(rec, t_start)
            if rec["recovery"] is not None and not rec["recovery"]["ok"]:
                self._make_safe()
                raise RunAborted(f"the arm did not recover after trial {trial}: {rec['recovery']['error']}")
            return rec
        except KeyboardInterrupt as e:
            left = self._interrupt_safe_quiet()  # a second signal waits until the arm is safe
            self.log.event("interrupted", trial=trial, arm=left, motions=rec["motions"],
                           outcome_so_far=rec["outcome"],
                           signal="SIGTERM" if isinstance(e, Terminated) else "SIGINT")
            raise

    def _finish(self, rec: dict[str, Any], t_start: float) -> dict[str, Any]:
        rec["timing_ms"]["attempt"] = (time.perf_counter() - t_start) * 1e3
        return self.log.write(rec)

    def _execute(self, plan: PlanResult, motions: list[dict[str, Any]]) -> tuple[str, str]:
        """Run :data:`SEQUENCE`; returns (outcome, reason). Appends one record per step."""
        for name, kind in SEQUENCE:
            step: dict[str, Any] = {"step": name, "ok": False}
            motions.append(step)
            t0 = time.perf_counter()
            try:
                if kind == "move":
                    target = np.asarray(plan.targets[name], float)
                    step["target"] = target
                    reached = bool(self.arm.move(target, duration_s=self.act.move_s, wait=True))
                    err = self._joint_error(target)
                    step.update(reached=reached, max_err_rad=err)
                    step["ok"] = reached and err <= self.act.tol_rad
                elif kind == "open":
                    if name == "open":  # before the grasp: only as wide as the planner assumed
                        step["finger_m"] = grasp_finger_m(plan.grasp)
                        self.arm.open_gripper(finger_m=step["finger_m"])
                    else:
                        self.arm.open_gripper()
                    self.holding = False
                    step["ok"] = True
                elif kind == "close":
                    self.holding = True  # from the moment the fingers close on the stem
                    self.arm.close_gripper()
                    step["ok"] = True
                else:
                    reached = self.arm.home(duration_s=self.act.move_s)
                    step["ok"] = reached is not False
            except ServoFault as e:
                step.update(error=str(e), servo_id=e.servo_id, joint=e.joint)
                if is_hardware_fault(e):
                    return "overload", f"servo fault at {name}: {e}"
                return "control", f"bus error at {name}: {e}"
            except LimitError as e:
                step["error"] = str(e)
                return "planning", f"refused by the driver at {name} (nothing sent): {e}"
            except DriverError as e:
                step["error"] = str(e)
                return "control", f"bus error at {name}: {e}"
            finally:
                step["ms"] = (time.perf_counter() - t0) * 1e3
            if not step["ok"]:
                return "control", (f"{name}: target not reached (largest joint error "
                                   f"{step.get('max_err_rad', float('nan')):.3f} rad > {self.act.tol_rad} rad)")
        return "success", ""

    def _joint_error(self, target: np.ndarray) -> float:
        state = self.arm.read_state()
        return float(np.max(np.abs(np.asarray(state.position, float) - target)))

    # -- safety -----------------------------------------------------------------------------
    def recover(self, tries: int = 3, pause_s: float = 0.5) -> dict[str, Any]:
        """Reboot faulted servos, open the gripper, go home; retried (a servo that stopped
        answering for a moment). Returns ``{"ok", "steps", "error"}``."""
        steps: list[str] = []
        error = ""
        for k in range(tries):
            try:
                for name, fn in (("reboot", self.arm.reboot_faulted), ("open", self.arm.open_gripper),
                                 ("home", self.arm.home)):
                    fn()
                    steps.append(name)
                self.holding = False
                return {"ok": True, "steps": steps, "error": ""}
            except DriverError as e:
                error = str(e)
                steps.append(f"failed: {e}")
                time.sleep(pause_s)
        return {"ok": False, "steps": steps, "error": error}

    def _make_safe(self) -> str:
        """Leave the arm at rest: sleep pose, or holding where it is while it holds a truss or
        when the goal guard refuses the sleep pose (torque stays on). Returns what was done (also
        in :attr:`safe_state`); a Ctrl-C / SIGTERM meanwhile is re-raised afterwards."""
        with _no_sigint():
            self.safe_state = self._rest_or_hold()
        return self.safe_state

    def _rest_or_hold(self) -> str:
        try:
            if self.holding:
                return self._hold()
            self.arm.sleep()
            return "sleep"
        except LimitError as e:
            return f"holding its pose: the sleep pose is refused ({e})"
        except DriverError as e:
            return f"could not move to sleep ({e})"

    def rest(self) -> str:
        """After a run: move to sleep, or keep holding where the guard refuses it."""
        return self._make_safe()

    def _hold(self) -> str:
        state = self.arm.read_state()
        self.arm.move(np.asarray(state.position, float), duration_s=0.3, wait=True)
        return "holding the truss at its current pose (torque on)"

    def _interrupt_safe_quiet(self) -> str:
        """:meth:`_interrupt_safe`, a signal meanwhile absorbed (one is being handled already)."""
        try:
            return self._interrupt_safe()
        except KeyboardInterrupt:
            return self.safe_state

    def _interrupt_safe(self) -> str:
        """Ctrl-C: stop where it is if holding a truss, otherwise go to sleep."""
        return self._make_safe()

    # -- a run ------------------------------------------------------------------------------
    def prepare(self) -> None:
        """Before the first attempt: open the gripper and go home."""
        self.arm.open_gripper()
        self.arm.home()

    def run(self, trials: int, *, on_attempt: Callable[[dict[str, Any]], None] | None = None) -> Summary:
        """Run ``trials`` attempts; returns the summary of the attempts made (see :class:`Summary`).

        Raises:
            RunAborted: the run had to stop (logged, arm made safe).
        """
        if trials < 1:
            raise InputError(f"--trials must be at least 1, got {trials}")
        with _sigterm_as_interrupt():
            return self._run(trials, on_attempt)

    def _run(self, trials: int, on_attempt: Callable[[dict[str, Any]], None] | None) -> Summary:
        self.log.event("start", trials=trials, version=code_version(), gripper=asdict(self.planner.gripper),
                       ik_pos_tol_m=self.planner.motion.ik_pos_tol_m, stages=list(STAGES),
                       branch_filter=getattr(self.planner, "branch_filter", "all"),
                       joint_names=list(self.planner.joint_names),
                       T_base_cam=self.planner.setup.T_base_cam, px_per_mm=self.planner.px_per_mm)
        try:
            self.prepare()
        except KeyboardInterrupt as e:
            left = self._interrupt_safe_quiet()
            self.log.event("interrupted", trial=None, arm=left, motions=[], outcome_so_far=None,
                           signal="SIGTERM" if isinstance(e, Terminated) else "SIGINT")
            raise
        except DriverError as e:
            self.log.event("error", message=f"arm did not go home: {e}")
            self._make_safe()
            raise RunAborted(f"the arm did not go home: {e}") from None
        try:
            for trial in range(trials):
                rec = self.attempt(trial)
                if on_attempt is not None:
                    on_attempt(rec)
        except RunAborted as e:
            self.log.event("error", message=str(e))
            raise
        summary = Summary.of(self.log.records)
        self.log.event("end", counts=dict(summary.counts))
        return summary
