"""The pick log: one JSON object per line, one line per attempt (plus a few run events).

An attempt line has ``"event": "attempt"`` and the keys ``trial``, ``time`` (ISO 8601 UTC),
``outcome`` (one of :data:`OUTCOMES`), ``reason``, ``timing_ms``, ``features`` (the features JSON
of ``TrussFeatures.to_json``), ``plan`` (grasp 2D and 3D, tool positions and joint targets per stage, IK errors),
``motions`` (each executed step: target, reached, largest joint error), ``recovery`` and, in
simulation, ``truth`` (the true peduncle and junctions) with ``truth_check``. Other lines are run
events: ``start`` (set-up, mode), ``error`` (a run-level failure with its message),
``interrupted`` (Ctrl-C or SIGTERM: which signal, what the arm was left doing), ``end`` and, in
simulation, ``sim_audit`` (the lowest part of the arm over every goal the emulator received).

:func:`replay` re-reads a log, re-checks every attempt against what the library computes from the
logged data (FK of the joint targets, the grasp re-planned from the logged features, the truth
check) and re-prints the summary.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import subprocess
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

import vinejax
from vinejax.control.planner import TOOL_LINK, features_for_grasp
from vinejax.errors import InputError, VinejaxError
from vinejax.evaluate.truth import check_grasp_on_truth
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry import GripperParams
from vinejax.geometry.plan import plan_grasp_padded
from vinejax.kinematics import load_robot
from vinejax.paths import REPO_ROOT

#: Attempt outcomes: success, or the paper's failure modes.
OUTCOMES = ("success", "vision", "planning", "control", "overload")
#: Outcomes of an attempt judged by the physics cell (``"mode": "physics"``, ``vinejax pick --physics``).
PHYSICS_OUTCOMES = ("success", "slip", "fruit_contact", "collision", "no_grasp", "planning", "vision")


def new_log_path(prefix: str = "pick") -> Path:
    """``<prefix>-YYYYmmdd-HHMMSS.jsonl`` in the current folder, with ``-2``, ``-3`` … added
    until the name is free (an earlier run's log is never appended to or replaced)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = Path(f"{prefix}-{stamp}.jsonl")
    k = 1
    while path.exists():
        k += 1
        path = Path(f"{prefix}-{stamp}-{k}.jsonl")
    return path



def code_version() -> dict[str, Any]:
    """vinejax's version and, in a git checkout, the commit and whether files were modified."""
    out: dict[str, Any] = {"vinejax": vinejax.__version__}
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(REPO_ROOT), *a], capture_output=True,  # noqa: E731
                                        text=True, timeout=5)
        head = run("rev-parse", "HEAD")
        if head.returncode == 0:
            out["commit"] = head.stdout.strip()
            dirty = run("status", "--porcelain", "--untracked-files=no", "--", "vinejax")
            out["modified"] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def now_iso() -> str:
    """Current UTC time, ISO 8601 with milliseconds."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def _clean(v: Any) -> Any:
    """JSON-safe copy: numpy → Python, non-finite floats → None (a log never holds NaN)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


class PickLog:
    """Append-only JSON-lines writer (flushed after every line, so a crash keeps what happened).

    Args:
        path: the log file; None = keep records in memory only (:attr:`records`).
        force: allow replacing an existing file (otherwise InputError).
    """

    def __init__(self, path: str | Path | None = None, *, force: bool = False):
        self.path = None if path is None else Path(path)
        self.records: list[dict[str, Any]] = []
        self._fh: TextIO | None = None
        if self.path is not None:
            if self.path.exists() and not force:
                raise InputError(f"{self.path} exists; choose another --log or pass --force to replace it")
            if not self.path.parent.is_dir():
                raise InputError(f"{self.path.parent}: no such folder for the log")
            self._fh = self.path.open("w")

    def write(self, record: dict[str, Any]) -> dict[str, Any]:
        rec = _clean(record)
        rec.setdefault("time", now_iso())
        self.records.append(rec)
        if self._fh is not None:
            self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
            self._fh.flush()
        return rec

    def event(self, kind: str, **fields: Any) -> dict[str, Any]:
        return self.write({"event": kind, **fields})

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "PickLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path, skipped: list[str] | None = None) -> list[dict[str, Any]]:
    """All records of a pick log.

    A line that is not a JSON object raises :class:`InputError` naming it, unless ``skipped`` is
    given: then it is left out and described there (``"<file>:<line>: ..."``), so the good lines of
    a log whose run was killed mid-write (a torn last line) can still be replayed.
    """
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except FileNotFoundError:
        raise InputError(f"{p}: no such log file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a log file") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file") from None
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            problem = None if isinstance(rec, dict) else "a log line must be a JSON object"
        except json.JSONDecodeError as e:
            problem = f"not a JSON line ({e.msg}{'; torn by a killed run?' if i == len(lines) else ''})"
        if problem is None:
            out.append(rec)
        elif skipped is None:
            raise InputError(f"{p}:{i}: {problem}")
        else:
            skipped.append(f"{p}:{i}: {problem}, skipped")
    return out


def attempts(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r.get("event") == "attempt"]


@dataclass
class Summary:
    """Counts of a run: attempts, successes and failures by mode, and median timings (ms)."""

    counts: Counter = field(default_factory=Counter)
    timing_ms: dict[str, float] = field(default_factory=dict)

    @property
    def attempts(self) -> int:
        return sum(self.counts.values())

    @property
    def success_rate(self) -> float:
        return self.counts["success"] / self.attempts if self.attempts else 0.0

    @classmethod
    def of(cls, records: list[dict[str, Any]]) -> "Summary":
        att = attempts(records)
        counts = Counter({k: 0 for k in OUTCOMES})
        counts.update(r.get("outcome", "?") for r in att)
        stages: dict[str, list[float]] = {}
        for r in att:
            for k, v in (r.get("timing_ms") or {}).items():
                if isinstance(v, (int, float)):
                    stages.setdefault(k, []).append(float(v))
        return cls(counts, {k: float(np.median(v)) for k, v in stages.items()})

    def table(self) -> str:
        """The paper-style table: attempts, successes, failures by mode."""
        cols = ("attempts", "success") + OUTCOMES[1:] + ("success rate",)
        vals = [str(self.attempts), str(self.counts["success"])] + [str(self.counts[k]) for k in OUTCOMES[1:]]
        vals.append(f"{100 * self.success_rate:.1f} %")
        other = sorted(k for k in self.counts if k not in OUTCOMES and self.counts[k])
        w = [max(len(c), len(v)) for c, v in zip(cols, vals)]
        lines = ["  ".join(c.rjust(n) for c, n in zip(cols, w)),
                 "  ".join(v.rjust(n) for v, n in zip(vals, w))]
        if other:
            lines.append("unclassified: " + ", ".join(f"{k} {self.counts[k]}" for k in other))
        keys = [k for k in ("detect", "grasp", "lift", "ik", "plan", "motion", "attempt") if k in self.timing_ms]
        if keys:
            lines.append("median ms: " + ", ".join(f"{k} {self.timing_ms[k]:.1f}" for k in keys))
        return "\n".join(lines)


@dataclass
class ReplayReport:
    """What :func:`replay` found: the summary and one problem per line that did not re-check."""

    summary: Summary
    problems: list[str]
    checked: int
    logged_version: dict[str, Any] | None = None
    version: dict[str, Any] | None = None


def _recheck_attempt(rec: dict[str, Any], chain: Any, gripper: Any, tol_m: float,
                     branch_filter: str = "all") -> list[str]:
    """Problems found re-checking one attempt line (empty = consistent)."""
    out: list[str] = []
    outcome = rec.get("outcome")
    if rec.get("mode") == "physics":   # judged by the physics cell: its own outcomes, no servo log
        return [] if outcome in PHYSICS_OUTCOMES else [
            f"outcome {outcome!r} is not one of {', '.join(PHYSICS_OUTCOMES)}"]
    if outcome not in OUTCOMES:
        return [f"outcome {outcome!r} is not one of {', '.join(OUTCOMES)}"]
    feats = None
    if rec.get("features") is not None:
        try:
            feats = TrussFeatures.from_json(rec["features"])
        except VinejaxError as e:
            out.append(f"features do not parse: {e}")
    plan = rec.get("plan") or {}
    logged_grasp = plan.get("grasp")
    # planning stage: the grasp re-planned from the logged features is the logged grasp
    if feats is not None and feats.status == "ok" and logged_grasp is not None and gripper is not None:
        g = plan_grasp_padded(features_for_grasp(feats, branch_filter), gripper)
        lg = Grasp2D.from_json(logged_grasp)
        if g.found != lg.found:
            out.append(f"re-planned grasp found={g.found}, logged found={lg.found}")
        elif g.found and (np.max(np.abs(g.xy - lg.xy)) > 0.05 or abs(math.remainder(g.angle - lg.angle, math.pi)) > 1e-3):
            out.append(f"re-planned grasp {np.round(g.xy, 2).tolist()} @ {g.angle:.4f} rad != logged "
                       f"{np.round(lg.xy, 2).tolist()} @ {lg.angle:.4f} rad")
    # IK stage: forward kinematics of every joint target lands on its logged tool position
    targets = plan.get("joint_targets") or {}
    positions = plan.get("positions") or {}
    if targets and chain is not None and plan.get("ok"):
        names = [s for s in targets if s in positions]
        q = np.asarray([targets[s] for s in names], np.float32)
        T = np.asarray(chain.fk(q), float)
        err = np.linalg.norm(T[:, :3, 3] - np.asarray([positions[s] for s in names], float), axis=1)
        for s, e in zip(names, err):
            if e > tol_m:
                out.append(f"FK of the {s} target is {e * 1000:.1f} mm from its logged position")
    # sim: the truth check recomputed from the logged truth agrees with the log
    if rec.get("truth") is not None and rec.get("truth_check") is not None and logged_grasp is not None:
        truth = TrussFeatures.from_json(rec["truth"])
        chk = check_grasp_on_truth(Grasp2D.from_json(logged_grasp), truth,
                                   **(rec["truth_check"].get("tolerances") or {}))
        if chk.ok != bool(rec["truth_check"].get("ok")):
            out.append(f"truth check now {chk.ok} ({chk.reason}), logged {rec['truth_check'].get('ok')}")
    # outcome consistent with what was logged
    motions = rec.get("motions") or []
    if outcome == "success":
        if not plan.get("ok"):
            out.append("success without a complete plan")
        if any(not m.get("ok", False) for m in motions):
            out.append("success with a failed motion")
        if rec.get("truth_check") is not None and not rec["truth_check"].get("ok"):
            out.append("success although the grasp missed the true peduncle")
    return out


def replay(path: str | Path, *, check: bool = True) -> ReplayReport:
    """Re-read a pick log, re-check each attempt (see module doc) and summarise it.

    Raises:
        InputError: a missing or malformed file, or one without attempts.
    """
    skipped: list[str] = []
    records = read_log(path, skipped)
    att = attempts(records)
    if not att:
        raise InputError(f"{path}: no attempt records in this log" + (f" ({skipped[0]})" if skipped else ""))
    chain = gripper = None
    tol = 0.004
    branch_filter = "all"
    problems = list(skipped)
    start = next((r for r in records if r.get("event") == "start"), {})
    if check:
        chain = load_robot().chain(TOOL_LINK)
        gripper = GripperParams.default()
        if start.get("gripper"):
            try:
                gripper = GripperParams(**start["gripper"])
            except (TypeError, ValueError, VinejaxError) as e:
                problems.append(f"the start record's gripper is not a gripper ({e}); grasps not re-planned")
                gripper = None
        try:
            tol = float(start.get("ik_pos_tol_m", tol)) + 1e-3
        except (TypeError, ValueError):
            problems.append(f"ik_pos_tol_m {start.get('ik_pos_tol_m')!r} is not a number; 3 mm used")
            tol = 0.004
        branch_filter = str(start.get("branch_filter", "all"))
    for k, rec in enumerate(att, 1):
        name = f"trial {rec['trial']}" if isinstance(rec.get("trial"), int) else f"attempt {k} (no trial number)"
        try:
            found = _recheck_attempt(rec, chain, gripper, tol, branch_filter) if check else []
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, VinejaxError) as e:
            found = [f"malformed attempt record ({type(e).__name__}: {e})"]
        problems.extend(f"{name}: {p}" for p in found)
    return ReplayReport(Summary.of(records), problems, len(att), start.get("version"), code_version())


def format_attempt(rec: dict[str, Any]) -> str:
    """One line per attempt for the console: trial, outcome, grasp, time, reason."""
    plan = rec.get("plan") or {}
    g = plan.get("grasp") or {}
    where = ""
    xy, angle = g.get("xy"), g.get("angle")
    if g.get("found") and isinstance(xy, list) and len(xy) == 2 and isinstance(angle, (int, float)):
        where = f"grasp ({xy[0]:.0f}, {xy[1]:.0f}) px {math.degrees(angle):+.0f} deg"
        pose = plan.get("pose")
        if pose:
            p = pose["position"]
            where += f" -> ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
    t = (rec.get("timing_ms") or {}).get("plan")
    ms = f" plan {t:.0f} ms" if isinstance(t, (int, float)) else ""
    reason = f"  [{rec.get('reason')}]" if rec.get("reason") else ""
    trial = rec.get("trial")
    return f"trial {str(trial if trial is not None else '?'):>3}  {str(rec.get('outcome', '?')):<8}  {where}{ms}{reason}"
