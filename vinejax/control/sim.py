"""The simulated world of ``vinejax pick --sim``: synthetic trusses in reach, emulated servos, a truth check.

Each trial shows a new synthetic truss (engineer SYNTH's generator at the set-up's image scale),
moved in the image so that the point of its TRUE peduncle nearest the truss's centre of mass lies
in the part of the view the PincherX 150 reaches from above (a ring around the base axis). The
arm is the real driver talking to the protocol-level servo emulator (``start_sim_arm``).

A sim attempt succeeds when the planned grasp lies on the TRUE peduncle, between two TRUE
junctions and clear of them, closing across the stem (:func:`check_grasp_on_truth`), and every
motion reached its target with no servo fault.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from vinejax import polyline
from vinejax.camera_model import CameraSetup
from vinejax.drivers.camera import Frame, SimTrussCamera, nominal_px_per_mm, plane_depth_at
from vinejax.errors import InputError
from vinejax.features import Grasp2D, TrussFeatures

#: Seed of the demo's and warm-up's default truss.
DEFAULT_SEED = 3


@dataclass(frozen=True)
class Reach:
    """Where trusses are put: distances from the base's z axis (m) and the image margin (px).

    From above (pitch pi/2) the PincherX 150 reaches its tool to about 0.29 m from the base axis at
    the peduncle height and 0.26 m at the pre-grasp 6 cm higher (IK of the URDF); the ring keeps
    the stem around the expected grasp inside that.

    Attributes:
        target_m: the peduncle point nearest the CoM is placed at a radius drawn from this range.
        stem_m: the peduncle within ``stem_span_mm`` of that point stays within this range.
        stem_span_mm: arc length on either side of the target point that must be in reach.
        margin_px: smallest distance of the truss (stem or tomato pixels) from the image border.
        min_x_m: smallest base-frame x of the target (in front of the arm, not beside it).
    """

    target_m: tuple[float, float] = (0.12, 0.20)
    stem_m: tuple[float, float] = (0.09, 0.25)
    stem_span_mm: float = 40.0
    margin_px: int = 12
    min_x_m: float = 0.08


def project_on_polyline(poly: np.ndarray, p: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Nearest point of a polyline to ``p``.

    Args:
        poly: ``(K, 2)`` px, K ≥ 2.
        p: ``(2,)`` px.

    Returns:
        ``(distance px, arc length px at the foot, unit tangent (2,) there)``.
    """
    pr = polyline.project(poly, p)
    return float(pr.distance[0]), float(pr.s[0]), pr.tangent[0]


@dataclass
class TruthCheck:
    """Result of :func:`check_grasp_on_truth` (distances in mm)."""

    ok: bool
    reason: str
    off_stem_mm: float = float("nan")
    junction_clearance_mm: float = float("nan")
    angle_err_deg: float = float("nan")
    tolerances: dict[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "reason": self.reason, "tolerances": self.tolerances,
                **{k: (None if not math.isfinite(v) else round(v, 3))
                   for k, v in (("off_stem_mm", self.off_stem_mm),
                                ("junction_clearance_mm", self.junction_clearance_mm),
                                ("angle_err_deg", self.angle_err_deg))}}


#: Largest angle between the closing direction and the true stem normal that still closes the
#: fingers across the stem (the grasp core tilts its approach by up to 45 deg to clear obstacles).
ANGLE_TOL_DEG = 45.0


def check_grasp_on_truth(grasp: Grasp2D, truth: TrussFeatures, *, stem_tol_mm: float = 3.0,
                         junction_clear_mm: float = 4.0, angle_tol_deg: float = ANGLE_TOL_DEG) -> TruthCheck:
    """Does a 2D grasp lie on the true peduncle, between two true junctions, closing across it?

    Args:
        grasp: the planned grasp (pixels; ``angle`` = closing direction, rad).
        truth: the synthetic truth (peduncle polyline and junctions, px; ``px_per_mm``).
        stem_tol_mm: largest distance of the grasp centre from the true peduncle.
        junction_clear_mm: smallest arc-length distance from every true junction (half a finger).
        angle_tol_deg: largest deviation of the closing direction from the stem's normal.
    """
    tols = {"stem_tol_mm": stem_tol_mm, "junction_clear_mm": junction_clear_mm, "angle_tol_deg": angle_tol_deg}
    if not grasp.found:
        return TruthCheck(False, "no grasp", tolerances=tols)
    ppm = float(truth.px_per_mm)
    poly = np.asarray(truth.peduncle, float)
    junc = np.asarray(truth.junctions, float)
    if len(poly) < 2 or len(junc) < 2:
        return TruthCheck(False, "truth has fewer than two junctions", tolerances=tols)
    dist, s, tangent = project_on_polyline(poly, np.asarray(grasp.xy, float))
    s_j = np.sort([project_on_polyline(poly, j)[1] for j in junc])
    clear = float(np.min(np.abs(s_j - s))) / ppm
    closing = np.array([math.cos(grasp.angle), math.sin(grasp.angle)])
    # angle between the closing direction and the stem normal = asin|closing · tangent|
    err = math.degrees(math.asin(min(1.0, abs(float(closing @ tangent)))))
    out = TruthCheck(True, "", dist / ppm, clear, err, tols)
    if dist / ppm > stem_tol_mm:
        out.ok, out.reason = False, f"grasp {dist / ppm:.1f} mm off the true peduncle"
    elif not (s_j[0] < s < s_j[-1]):
        out.ok, out.reason = False, "grasp not between two true junctions"
    elif clear < junction_clear_mm:
        out.ok, out.reason = False, f"grasp {clear:.1f} mm from a true junction"
    elif err > angle_tol_deg:
        out.ok, out.reason = False, f"closing direction {err:.0f} deg off the stem normal"
    return out


def _base_xy(setup: CameraSetup, xy: np.ndarray, height_m: float) -> np.ndarray:
    """Base-frame point ``(3,)`` seen at pixel ``xy`` on the plane ``z = height_m``."""
    intr = setup.intrinsics
    d = plane_depth_at(setup, xy, height_m)
    p_cam = np.array([(xy[0] - intr.cx) / intr.fx * d, (xy[1] - intr.cy) / intr.fy * d, d])
    return setup.T_base_cam[:3, :3] @ p_cam + setup.T_base_cam[:3, 3]


def _shift_truss(truss: Any, dx: int, dy: int) -> Any:
    """The truss moved by whole pixels (``np.roll``: only belt pixels wrap round; truth shifted too)."""
    off = np.array([dx, dy], float)

    def roll(a: np.ndarray) -> np.ndarray:
        return np.roll(np.roll(a, dy, axis=0), dx, axis=1)

    t = truss.truth
    truth = replace(t, centers=t.centers + off, peduncle=t.peduncle + off, junctions=t.junctions + off,
                    ends=t.ends + off, branches=[b + off for b in t.branches],
                    extra={**t.extra, "shift_px": [dx, dy]})
    return replace(truss, image=roll(truss.image), stem_mask=roll(truss.stem_mask),
                   tomato_mask=roll(truss.tomato_mask), truth=truth)


def place_in_reach(truss: Any, setup: CameraSetup, rng: np.random.Generator, reach: Reach = Reach(),
                   tries: int = 60, anchor: np.ndarray | None = None) -> Any | None:
    """Move a synthetic truss in the image so that its grasp region is in the arm's reach.

    Args:
        anchor: the pixel ``(2,)`` to bring into the reach ring (default: the point of the true
            peduncle nearest the true centre of mass); the true peduncle within
            ``reach.stem_span_mm`` of its foot on the peduncle must be in reach too.

    Returns:
        the moved ``SynthTruss`` (truth in the new pixels), or None if no tried position fits.
    """
    h_ped = float(setup.extra.get("peduncle_height_m", 0.0))
    intr = setup.intrinsics
    occupied = np.asarray(truss.stem_mask) | np.asarray(truss.tomato_mask)
    ys, xs = np.nonzero(occupied)
    if xs.size == 0:
        return None
    lo = np.array([xs.min(), ys.min()]) - reach.margin_px
    hi = np.array([xs.max(), ys.max()]) + reach.margin_px
    poly = np.asarray(truss.truth.peduncle, float)
    com = truss.truth.com
    if len(poly) < 2 or com is None:
        return None
    _, s_star, _ = project_on_polyline(poly, com if anchor is None else np.asarray(anchor, float))
    span = reach.stem_span_mm * truss.px_per_mm
    near = poly[np.abs(polyline.cumulative_length(poly) - s_star) <= span]
    anchor = polyline.point_at(poly, s_star)
    # pixels -> base: sample target points in the reach ring, map them to pixels (camera looks down)
    T_cam_base = np.linalg.inv(setup.T_base_cam)
    for _ in range(tries):
        r = rng.uniform(*reach.target_m)
        phi = rng.uniform(-math.pi / 2, math.pi / 2)
        target = np.array([r * math.cos(phi), r * math.sin(phi), h_ped])
        if target[0] < reach.min_x_m:
            continue
        pc = T_cam_base[:3, :3] @ target + T_cam_base[:3, 3]
        if pc[2] <= 0:
            continue
        px = np.array([intr.fx * pc[0] / pc[2] + intr.cx, intr.fy * pc[1] / pc[2] + intr.cy])
        dx, dy = (int(v) for v in np.round(px - anchor))
        if np.any(lo + (dx, dy) < 0) or hi[0] + dx >= intr.width or hi[1] + dy >= intr.height:
            continue
        radii = [np.hypot(*_base_xy(setup, p + (dx, dy), h_ped)[:2]) for p in near]
        if min(radii) < reach.stem_m[0] or max(radii) > reach.stem_m[1]:
            continue
        return _shift_truss(truss, dx, dy)
    return None


def true_grasp(truss: Any, gripper: Any = None) -> Grasp2D | None:
    """The grasp planned on the truss's TRUE features, if it passes the truth check, else None
    (the sim shows only trusses a perfect vision front-end could get right)."""
    from vinejax.control.planner import plan_grasp_padded

    g = plan_grasp_padded(truss.truth, gripper)
    return g if g.found and check_grasp_on_truth(g, truss.truth).ok else None


def truss_in_reach(seed: int, setup: CameraSetup, reach: Reach = Reach(), *,
                   require_graspable: bool = True, max_draws: int = 40) -> Any:
    """A synthetic truss for trial ``seed`` at the set-up's scale, placed in reach (deterministic).

    Draws sub-seeds ``seed * 1000 + k`` until a truss fits the reachable part of the view and, with
    ``require_graspable``, its true features admit a grasp (:func:`true_grasp`); that grasp is then
    the point placed in the reach ring (else the peduncle point nearest the centre of mass). The
    number of rejected draws is kept in ``truth.extra["rejected_draws"]``.

    Raises:
        InputError: no draw fits.
    """
    from vinejax.synth import generate_truss

    intr = setup.intrinsics
    ppm = nominal_px_per_mm(setup)
    for sub in range(max_draws):
        s = int(seed) * 1000 + sub
        truss = generate_truss(s, width=intr.width, height=intr.height, px_per_mm=ppm)
        anchor = None
        if require_graspable:
            g = true_grasp(truss)
            if g is None:
                continue
            anchor = g.xy
        placed = place_in_reach(truss, setup, np.random.default_rng([int(seed), sub, 77]), reach,
                                anchor=anchor)
        if placed is None:
            continue
        placed.truth.extra["rejected_draws"] = sub
        return placed
    raise InputError(f"sim: no synthetic truss for seed {seed} fits the arm's reach")


#: The demo's built-in truss (``DEFAULT_SEED`` rendered and placed for ``calib/default.json``),
#: stored so that the demo does not change when the generator does: ``<stem>.png`` (RGB image),
#: ``<stem>_mask.png`` (1 = stem, 2 = tomato) and ``<stem>.json`` (truth features and origin).
DEMO_TRUSS = Path(__file__).resolve().parent.parent / "data" / "demo_truss"


@dataclass
class StoredTruss:
    """A synthetic truss read back from files (the fields of ``SynthTruss`` the sim uses)."""

    image: np.ndarray
    px_per_mm: float
    truth: TrussFeatures
    stem_mask: np.ndarray
    tomato_mask: np.ndarray
    seed: int


def save_truss(truss: Any, stem: str | Path) -> list[Path]:
    """Write a truss as ``<stem>.png``, ``<stem>_mask.png`` and ``<stem>.json`` (refuses to overwrite)."""
    import cv2

    stem = Path(stem)
    paths = [stem.with_suffix(".png"), stem.with_name(stem.name + "_mask.png"), stem.with_suffix(".json")]
    for p in paths:
        if p.exists():
            raise InputError(f"{p} exists; not overwriting")
    mask = np.zeros(truss.stem_mask.shape, np.uint8)
    mask[truss.tomato_mask] = 2
    mask[truss.stem_mask] = 1
    cv2.imwrite(str(paths[0]), cv2.cvtColor(truss.image, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(paths[1]), mask)
    paths[2].write_text(json.dumps({"seed": int(truss.seed), "px_per_mm": float(truss.px_per_mm),
                                    "truth": truss.truth.to_json()}, indent=1))
    return paths


def load_truss(stem: str | Path = DEMO_TRUSS) -> StoredTruss:
    """Read a truss written by :func:`save_truss` (default: the demo's built-in truss)."""
    import cv2

    stem = Path(stem)
    img = cv2.imread(str(stem.with_suffix(".png")), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(stem.with_name(stem.name + "_mask.png")), cv2.IMREAD_UNCHANGED)
    try:
        meta = json.loads(stem.with_suffix(".json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        meta = None
    if img is None or mask is None or meta is None:
        raise InputError(f"{stem}: stored truss missing or unreadable (.png, _mask.png, .json)")
    return StoredTruss(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), float(meta["px_per_mm"]),
                       TrussFeatures.from_json(meta["truth"]), mask == 1, mask == 2, int(meta["seed"]))


def default_scene(setup: CameraSetup | None = None, seed: int | None = None) -> tuple[Frame, Any]:
    """The demo's / warm-up's scene ``(frame, truss)``: the built-in truss (``seed`` None, when
    its image fits the set-up) or the sim truss of ``seed``, with the simulated depth."""
    setup = setup if setup is not None else CameraSetup.load()
    truss = None
    if seed is None:
        stored = load_truss()
        if stored.image.shape[:2] == (setup.intrinsics.height, setup.intrinsics.width):
            truss = stored
    if truss is None:
        truss = truss_in_reach(DEFAULT_SEED if seed is None else int(seed), setup)
    cam = SimTrussCamera(setup, source=lambda k: truss)
    return cam.get_frame(), truss


class FaultInjector:
    """Injects an occasional servo fault into the emulator while an attempt's motions run.

    With probability ``rate`` per attempt, one of: an overload or overheating shutdown of a random
    arm servo, or a servo that stops answering for a moment (a loose cable), fired after a random
    delay within the first moves. :attr:`current` describes the fault planned for this attempt.
    """

    KINDS = ("overload", "overheating", "silent")

    def __init__(self, emu: Any, rng: np.random.Generator, rate: float, move_s: float,
                 servo_ids: tuple[int, ...] = (1, 2, 4, 6, 7)):
        self.emu, self.rng, self.rate, self.move_s = emu, rng, float(rate), float(move_s)
        self.servo_ids = servo_ids
        self.current: dict[str, Any] | None = None
        self._timers: list[threading.Timer] = []

    def __call__(self, trial: int) -> None:
        self.cancel()
        self.current = None
        if self.rate <= 0 or self.rng.random() >= self.rate:
            return
        kind = str(self.rng.choice(self.KINDS))
        servo = int(self.rng.choice(self.servo_ids))
        delay = float(self.rng.uniform(0.05, 3.0 * self.move_s))
        self.current = {"kind": kind, "servo_id": servo, "delay_s": round(delay, 3)}
        self._later(delay, self._fire, kind, servo)

    def _later(self, delay: float, fn: Callable[..., None], *args: Any) -> None:
        t = threading.Timer(delay, fn, args)
        t.daemon = True
        self._timers.append(t)
        t.start()

    def _fire(self, kind: str, servo: int) -> None:
        if kind == "overload":
            self.emu.inject_overload(servo)
        elif kind == "overheating":
            self.emu.inject_overheating(servo)
        else:
            self.emu.set_silent(servo, True)
            self._later(0.4, self.emu.set_silent, servo, False)

    def cancel(self) -> None:
        for t in self._timers:
            t.cancel()
        self._timers.clear()


def run_sim(planner: Any, trials: int, *, log: Any = None, act: Any = None, seed: int = 0,
            fault_rate: float = 0.0, on_attempt: Callable[[dict[str, Any]], None] | None = None,
            camera_stops_after: int | None = None, reach: Reach = Reach(),
            time_scale: float = 5.0) -> Any:
    """Run ``trials`` simulated attempts (emulated PincherX 150, synthetic trusses in reach).

    Args:
        planner: a :class:`~vinejax.control.planner.Planner` (its set-up is the simulated camera's).
        trials: number of attempts.
        log: a :class:`~vinejax.control.log.PickLog` (default: in memory).
        act: :class:`~vinejax.control.pick_place.ActParams` (default: 1 s moves).
        seed: trial ``k`` shows the truss of seed ``seed + k``.
        fault_rate: probability of an injected servo fault per attempt.
        camera_stops_after: simulate a camera unplugged after this many frames.
        reach: where trusses are placed.
        time_scale: the emulated servos move this many times faster than real time.

    Returns:
        the run's :class:`~vinejax.control.log.Summary`.

    Raises:
        RunAborted: the camera stopped or the arm did not recover (logged, arm made safe).
    """
    from vinejax.control.log import PickLog
    from vinejax.control.pick_place import ActParams, PickPlace
    from vinejax.drivers.sim import start_sim_arm

    setup = planner.setup
    act = act if act is not None else ActParams(move_s=1.0)
    log = log if log is not None else PickLog(None)
    camera = SimTrussCamera(setup, source=lambda k: truss_in_reach(seed + k, setup, reach),
                            stop_after=camera_stops_after)
    with start_sim_arm(time_scale=time_scale) as (arm, emu):
        injector = FaultInjector(emu, np.random.default_rng([int(seed), 991]), fault_rate,
                                 act.move_s / time_scale)

        def judge(plan: Any) -> tuple[bool, dict[str, Any]]:
            truss = camera.last_truss
            check = check_grasp_on_truth(plan.grasp or Grasp2D(False), truss.truth)
            return check.ok, {"sim": {"seed": int(truss.seed), "shift_px": truss.truth.extra.get("shift_px"),
                                      "fault": injector.current},
                              "truth": truss.truth.to_json(), "truth_check": check.to_json()}

        routine = PickPlace(arm, camera, planner, log=log, act=act, judge=judge, before_attempt=injector)
        try:
            summary = routine.run(trials, on_attempt=on_attempt)
        finally:
            injector.cancel()
        arm.sleep()
    return summary


__all__ = ["DEFAULT_SEED", "DEMO_TRUSS", "StoredTruss", "load_truss", "save_truss", "FaultInjector", "run_sim", "Reach", "TruthCheck", "check_grasp_on_truth", "default_scene",
           "place_in_reach", "project_on_polyline", "true_grasp", "truss_in_reach"]
