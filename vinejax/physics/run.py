"""``vinejax pick --physics``: the Planner on rendered synthetic trusses, its plan executed in MuJoCo.

Per trial: a synthetic truss (``vinejax.synth``) is moved in the image into the arm's reach and
clear of its base; its truth becomes MuJoCo bodies (:func:`~vinejax.physics.truss.truss_body`);
the camera's depth is ray-cast from that scene; the Planner plans on the rendered RGB image and
that depth; the plan's joint targets run in MuJoCo (:func:`~vinejax.physics.pick.execute`).

Grasp rules (``--rule``):
``ours``: the Planner as configured (20 gripper variants, clearance from tomatoes and pedicels);
``paper``: the paper's rule: stem-aligned, fully open, blind to clearance (the candidate on the
peduncle between two junctions, ``L`` from them, nearest the centre of mass, whatever the fingers
meet; no fruit check in 3D); the tool height above the stem is the same as ours, so only the
choice differs.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.control.log import PHYSICS_OUTCOMES
from vinejax.control.pick_place import grasp_finger_m
from vinejax.control.planner import MotionParams, Planner
from vinejax.drivers.safety import fingertip_beyond_tool_m
from vinejax.errors import InputError
from vinejax.geometry import GripperParams
from vinejax.physics import require_mujoco
from vinejax.physics.cell import Cell
from vinejax.physics.pick import execute
from vinejax.physics.truss import pixel_points, truss_body
from vinejax.synth import generate_truss, shift_truss

RULES = ("ours", "paper")
#: Outcomes of an attempt: the physics ones, and the Planner's when nothing was executed.
ATTEMPT_OUTCOMES = PHYSICS_OUTCOMES   # one list: the pick log's replay checks against it too
#: The paper's pick-and-place success on hardware (simple and realistic trusses), for reference.
PAPER_HARDWARE = {"simple": 0.92, "realistic": 0.83}


def paper_gripper(gripper: Any = None) -> Any:
    """The paper's grasp rule as grasp-core parameters: one stem-aligned, fully open variant, and
    a clearance test that sees no tomato (a fingertip depth of 1 µm) and, with the pedicels left
    out of the features (:func:`plan_paper`), nothing at all."""
    g = gripper if gripper is not None else GripperParams.default()
    return g.with_(angle_step_deg=0.0, position_error_mm=g.opening_mm, finger_depth_mm=1e-3,
                   max_penetration_mm=1000.0)


def make_planner(rule: str, setup: CameraSetup, gripper: Any = None) -> Any:
    """The Planner of a grasp rule (:data:`RULES`); ``gripper`` replaces the grasp core's
    parameters of ``ours`` (the tool height above the stem stays that of the default gripper)."""
    if rule not in RULES:
        raise InputError(f"--rule must be one of {', '.join(RULES)}, got {rule!r}")
    ours = GripperParams.default()
    up = fingertip_beyond_tool_m() - 1e-3 * (ours.stem_width_mm / 2 + ours.finger_depth_mm)
    # the cell's ray-cast depth sees the stem's upper surface
    if rule == "ours":
        if gripper is None:
            return Planner(setup=setup, motion=MotionParams(stem_depth_is_top=True, fruit_check_tries=5))
        return Planner(setup=setup, gripper=gripper,
                       motion=MotionParams(tool_above_stem_m=up, stem_depth_is_top=True, fruit_check_tries=5))
    return Planner(setup=setup, gripper=paper_gripper(ours),
                   motion=MotionParams(tool_above_stem_m=up, stem_depth_is_top=True, fruit_check_tries=0))


def plan_with_rule(planner: Any, rule: str, rgb: np.ndarray, depth: np.ndarray | None) -> Any:
    """Plan one image with a rule's Planner (``paper``: the detected pedicels are not looked at)."""
    if rule == "ours":
        return planner.plan(rgb, depth)
    features = planner.detect(rgb)
    if features.status == "ok":
        features = replace(features, branches=[])
    return planner.plan_features(features, depth)


# -- trusses in reach -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Placement:
    """Where trusses are put (base frame, m).

    Attributes:
        com_radius_m: the truss's centre of mass lies this far from the base axis.
        min_x_m: smallest x of the centre of mass (in front of the arm).
        base_clear_m: half-sizes ``(x, y)`` of the box around the base axis no part of the truss enters.
        margin_px: smallest distance of the truss from the image border.
        tries: shifts tried per truss.
    """

    com_radius_m: tuple[float, float] = (0.13, 0.21)
    min_x_m: float = 0.07
    base_clear_m: tuple[float, float] = (0.075, 0.065)
    margin_px: int = 12
    tries: int = 80




def truss_for_trial(seed: int, setup: CameraSetup, placement: Placement = Placement(),
                    max_draws: int = 20) -> Any:
    """A synthetic truss at the set-up's scale, moved into reach and clear of the arm's base.

    Draws sub-seeds ``seed * 1000 + k`` until one fits; deterministic per ``seed``.

    Raises:
        InputError: no draw fits.
    """
    intr = setup.intrinsics
    ppm = setup.px_per_mm()   # at the principal point on the peduncle plane
    table = setup.table_height_m
    for sub in range(max_draws):
        truss = generate_truss(int(seed) * 1000 + sub, width=intr.width, height=intr.height, px_per_mm=ppm)
        t = truss.truth
        occupied = np.asarray(truss.stem_mask) | np.asarray(truss.tomato_mask)
        ys, xs = np.nonzero(occupied)
        lo = np.array([xs.min(), ys.min()]) - placement.margin_px
        hi = np.array([xs.max(), ys.max()]) + placement.margin_px
        com = np.asarray(t.com, float)
        # outline points of the truss (tomato rims, stem) to keep off the base
        ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        rims = (np.asarray(t.centers)[:, None, :] + np.asarray(t.radii)[:, None, None]
                * np.stack([np.cos(ang), np.sin(ang)], 1)[None]).reshape(-1, 2)
        outline = np.concatenate([rims, np.asarray(t.peduncle, float)] + [np.asarray(b, float) for b in t.branches])
        rng = np.random.default_rng([int(seed), sub, 13])
        for _ in range(placement.tries):
            r = rng.uniform(*placement.com_radius_m)
            phi = rng.uniform(-math.pi / 2, math.pi / 2)
            target = np.array([r * math.cos(phi), r * math.sin(phi), table + 0.03])
            if target[0] < placement.min_x_m:
                continue
            px, depth = setup.project(target)
            if not depth > 0:
                continue
            dx, dy = (int(v) for v in np.round(px - com))
            if np.any(lo + (dx, dy) < 0) or hi[0] + dx >= intr.width or hi[1] + dy >= intr.height:
                continue
            pts = pixel_points(setup, outline + (dx, dy), np.full(len(outline), table + 0.03))
            bx, by = placement.base_clear_m
            if np.any((np.abs(pts[:, 0]) < bx) & (np.abs(pts[:, 1]) < by)):
                continue
            placed = shift_truss(truss, dx, dy)
            placed.truth.extra["draw"] = sub
            return placed
    raise InputError(f"physics: no synthetic truss for seed {seed} fits the arm's reach")


# -- one attempt ------------------------------------------------------------------------------------
def attempt(seed: int, rules: dict[str, Any], setup: CameraSetup, *, timing: Any = None,
            view: Path | None = None, placement: Placement = Placement()) -> list[dict[str, Any]]:
    """Every planner of ``rules`` (name → ``(rule, Planner)``) on the truss of ``seed``, each in a
    fresh copy of the same scene; one record per name (``rule`` holds the name)."""
    import time

    truss = truss_for_trial(seed, setup, placement)
    body = truss_body(truss.truth, setup)
    cell = Cell(body, setup)
    cell.reset()
    depth = cell.depth_image(np.asarray(truss.stem_mask) | np.asarray(truss.tomato_mask))
    out = []
    for name, (rule, planner) in rules.items():
        rec: dict[str, Any] = {"event": "attempt", "mode": "physics", "trial": int(seed), "rule": name,
                               "seed": int(truss.seed), "shift_px": truss.truth.extra.get("shift_px"),
                               "truss": {"tomatoes": int(len(body.radii)), "mass_kg": round(body.mass_kg, 4),
                                         "radii_mm": [round(float(r) * 1000, 1) for r in body.radii]}}
        t0 = time.perf_counter()
        plan = plan_with_rule(planner, rule, truss.image, depth)
        rec["timing_ms"] = {k: round(float(v), 2) for k, v in plan.timing_ms.items()}
        rec["plan"] = plan.to_json()
        if not plan.ok:
            rec.update(outcome=plan.failure, reason=plan.reason)
            out.append(rec)
            continue
        cell.reset()
        frames = _FrameStrip(cell, view, f"trial{int(seed):04d}_{name}") if view is not None else None
        res = execute(cell, plan.targets, grasp_finger_m(plan.grasp), timing,
                      frames=frames.grab if frames is not None else None)
        if frames is not None:
            rec["view"] = frames.save()
        rec.update(outcome=res.outcome, reason=res.reason, physics=res.to_json())
        rec["timing_ms"]["physics"] = round((time.perf_counter() - t0) * 1e3 - sum(
            v for k, v in plan.timing_ms.items() if k == "total"), 1)
        out.append(rec)
    return out


class _FrameStrip:
    """Frames from the cell's side camera at the end of every step, written as one PNG strip."""

    unavailable: str | None = None  # why offscreen rendering failed here (once per process)

    def __init__(self, cell: Any, folder: Path, name: str, size: tuple[int, int] = (320, 240)):
        self.cell, self.folder, self.name, self.size = cell, Path(folder), name, size
        self.images: list[tuple[str, np.ndarray]] = []
        self.renderer = None
        if _FrameStrip.unavailable is None:
            try:
                self.renderer = cell.mj.Renderer(cell.model, size[1], size[0])
            except Exception as e:  # no GL context on this machine
                _FrameStrip.unavailable = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"

    def grab(self, step: str, cell: Any) -> None:
        if self.renderer is None:
            return
        self.renderer.update_scene(cell.data, camera="side")
        self.images.append((step, self.renderer.render().copy()))

    def save(self) -> str | None:
        import cv2

        if self.renderer is None or not self.images:
            return None
        tiles = []
        for step, img in self.images:
            tile = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
            cv2.putText(tile, step, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        path = self.folder / f"{self.name}.png"
        cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
        self.renderer.close()
        return str(path)


# -- a run ------------------------------------------------------------------------------------------
def prepare_view(view: str | Path | None) -> Path | None:
    """The ``--view`` folder (created; existing frames are not overwritten: InputError), with
    EGL as the default offscreen GL where no display is set. Call before MuJoCo is imported."""
    if view is None:
        return None
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    folder = Path(view)
    if folder.exists() and any(folder.glob("trial*.png")):
        raise InputError(f"{folder} already holds frames; choose another --view folder")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def run_physics(trials: int, *, rules: tuple[str, ...] = ("ours",), seed: int = 0,
                setup: CameraSetup | None = None, log: Any = None, view: str | Path | None = None,
                timing: Any = None, on_attempt: Callable[[dict[str, Any]], None] | None = None,
                warm: bool = True, planners: dict[str, Any] | None = None) -> dict[str, Counter]:
    """Run ``trials`` trusses (seeds ``seed .. seed + trials - 1``) with each rule; returns the
    outcome counts per rule. Records go to ``log`` (a ``PickLog``) and ``on_attempt``.
    ``planners`` (name → ``(rule, Planner)``) replaces ``rules`` with named variants.

    Raises:
        InputError: bad arguments, or mujoco missing (the message says how to install it).
    """
    if trials < 1:
        raise InputError(f"--trials must be at least 1, got {trials}")
    folder = prepare_view(view)
    require_mujoco()
    setup = setup if setup is not None else CameraSetup.load()
    named = planners if planners is not None else {r: (r, make_planner(r, setup)) for r in rules}
    rules = tuple(named)
    if warm:
        for _, p in named.values():
            p.warmup()
    if log is not None:
        log.event("start", mode="physics", trials=trials, rules=list(rules), seed=seed)
    counts: dict[str, Counter] = {r: Counter() for r in rules}
    for k in range(trials):
        for rec in attempt(seed + k, named, setup, timing=timing, view=folder):
            counts[rec["rule"]][rec["outcome"]] += 1
            if log is not None:
                log.write(rec)
            if on_attempt is not None:
                on_attempt(rec)
    if folder is not None and _FrameStrip.unavailable is not None:
        msg = f"no frames written: MuJoCo's offscreen renderer is not available here ({_FrameStrip.unavailable})"
        if log is not None:
            log.event("view", message=msg)
        counts["_view_unavailable"] = Counter({msg: 1})
    if log is not None:
        log.event("end", counts={r: dict(c) for r, c in counts.items() if not r.startswith("_")})
    return counts


def outcome_table(counts: dict[str, Counter], trials: int) -> str:
    """The outcome counts side by side, one column per rule, with shares."""
    rules = [r for r in counts if not r.startswith("_")]
    lines = [f"{'outcome':16s}" + "".join(f"{r:>18s}" for r in rules)]
    for o in ATTEMPT_OUTCOMES:
        if not any(counts[r].get(o) for r in rules) and o in ("vision", "planning"):
            continue
        lines.append(f"{o:16s}" + "".join(f"{counts[r].get(o, 0):>9d} ({100 * counts[r].get(o, 0) / trials:4.0f} %)"
                                           for r in rules))
    lines.append(f"{'trusses':16s}" + "".join(f"{trials:>18d}" for _ in rules))
    return "\n".join(lines)


def format_record(rec: dict[str, Any]) -> str:
    """One line per attempt."""
    phys = rec.get("physics") or {}
    lift = phys.get("lift_m")
    lift_s = f" lift {lift * 100:.1f} cm" if isinstance(lift, (int, float)) else ""
    carried = f" (carried: {phys['carried']})" if phys.get("carried") and phys["carried"] != rec["outcome"] else ""
    return f"trial {rec['trial']:4d} {rec['rule']:5s} {rec['outcome']:13s}{lift_s}{carried}  {rec.get('reason', '')}"


__all__ = ["ATTEMPT_OUTCOMES", "PAPER_HARDWARE", "Placement", "RULES", "attempt", "format_record",
           "make_planner", "outcome_table", "paper_gripper", "plan_with_rule",
           "prepare_view", "run_physics", "truss_for_trial"]
