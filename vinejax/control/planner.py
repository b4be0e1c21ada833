"""The planner a control loop builds once: image (+ depth) → features → grasp → 3D pose → joint targets.

    planner = Planner()                 # PincherX 150, calib/default.json, gripper.json
    planner.warmup()                    # compile every JAX function once
    result = planner.plan(rgb, depth)   # PlanResult: features, grasp, pose, joint targets, ms per stage

Every JAX call sees the same shapes from one call to the next (IK is solved for the five motion
targets as one batch of 5), so after :meth:`Planner.warmup` nothing recompiles.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from vinejax import polyline
from vinejax.camera_model import CameraSetup
from vinejax.drivers.safety import TOOL_LINK, fingertip_beyond_tool_m
from vinejax.errors import InputError, LimitError
from vinejax.features import Grasp2D, TrussFeatures, choose_planned
from vinejax.geometry import GripperParams, pack_features, plan_batch
from vinejax.geometry.gripper import fruit_penetration_3d
from vinejax.geometry.lift import lift_grasp, roll_for_closing_angle
from vinejax.geometry.plan import GRASP_CANDIDATES, GRASP_PAD, plan_grasp_padded, warm_grasp_core
from vinejax.geometry.toy import random_truss
from vinejax.kinematics import load_robot, solve_ik
from vinejax.synth import generate_truss
from vinejax.vision import detect

#: The motion targets a plan gives joint angles for, in the order they are executed.
STAGES = ("pre_grasp", "grasp", "lift", "place", "pre_place")
#: Seed of the synthetic truss :meth:`Planner.warmup` plans on when given no image.
WARMUP_SEED = 3


@dataclass(frozen=True)
class MotionParams:
    """Where the truss goes and how the tool approaches (metres, base frame).

    Attributes:
        approach_m: height of the pre-grasp above the grasp (straight down onto the stem).
        place_m: where the grasped peduncle is put down, ``(3,)``: base-frame x, y and the height
            above the table plane; beside the belt, in reach.
        retreat_m: height of the pre-place pose above the place pose.
        depth_window_px: half-size of the window where the depth of the grasp pixel is read.
        height_range_m: accepted grasp heights above the table from depth; outside, the set-up's
            nominal peduncle height is used instead (a depth hole or an outlier).
        ik_pos_tol_m / ik_rot_tol_rad: a target counts as reachable within these IK errors.
        tool_above_stem_m: height of the tool point above the peduncle's centre line at the
            grasp; None = derived from the gripper so that the fingertips reach exactly
            ``finger_depth_mm`` below the stem's underside, the depth the grasp core's clearance
            test assumes (fingertip offset from the URDF − stem_width/2 − finger_depth = 7.4 mm).
        stem_depth_is_top: the depth image shows the stem's upper surface (a camera that sees
            surfaces, as the physics cell's ray-cast one), so the stem's centre line is half a
            stem width below the reading; False: the reading is the centre line (the emulated
            camera of ``vinejax.sim`` serves the peduncle plane itself).
        fruit_check_tries: how many grasps the fruit check in 3D may try
            (:meth:`Planner.clear_of_fruit`); 0 = none (the grasp core's 2D verdict stands);
            1 (default) checks the chosen grasp and flags it, with no re-plan: each re-plan is
            a grasp-core call (~10 ms, doubling the control loop's plan stage) and rarely finds a
            grasp clear in 3D among trusses whose stem lies below the fruit tops; the physics
            check runs 5.
        fruit_margin_m: clearance the fruit check keeps around every tomato ball: the arm's
            positioning error (the PincherX 150's rated repeatability, 5 mm; the simulated arm
            misses its grasp targets by 3-4 mm under its own weight) plus the detection's.
    """

    approach_m: float = 0.06
    place_m: tuple[float, float, float] = (0.12, -0.17, 0.06)
    retreat_m: float = 0.06
    depth_window_px: int = 4
    height_range_m: tuple[float, float] = (0.005, 0.15)
    ik_pos_tol_m: float = 0.002
    ik_rot_tol_rad: float = 0.035
    tool_above_stem_m: float | None = None
    stem_depth_is_top: bool = False
    fruit_check_tries: int = 1
    fruit_margin_m: float = 0.005


@dataclass
class PlanResult:
    """What :meth:`Planner.plan` found for one image.

    Attributes:
        ok: a grasp was found and every target is reachable.
        failure: ``""`` when ok, else the paper's failure mode: ``"vision"`` (no usable features) or
            ``"planning"`` (no grasp, or a target out of reach).
        reason: one line saying why it failed (``""`` when ok).
        features: the detected features (with ``grasp`` set once planned).
        grasp: the 2D grasp (pixels, closing angle in rad), or None before planning.
        pose: the lifted 3D grasp (``GraspPose``: base frame, m), or None.
        targets: joint targets per stage of :data:`STAGES`, each ``(5,)`` rad (waist, shoulder,
            elbow, wrist_angle, wrist_rotate); empty unless IK ran.
        positions: tool position per stage, ``(3,)`` m, base frame.
        roll: wrist roll of the tool for the grasp, rad.
        ik_pos_err_m / ik_rot_err_rad: IK residual per stage.
        depth_source: ``"depth"`` (height from the depth image) or ``"nominal"`` (set-up height).
        timing_ms: wall time per stage: ``detect``, ``grasp``, ``lift``, ``ik``, ``total``.
    """

    ok: bool
    failure: str
    reason: str
    features: TrussFeatures | None
    grasp: Grasp2D | None = None
    pose: Any = None
    targets: dict[str, np.ndarray] = field(default_factory=dict)
    positions: dict[str, np.ndarray] = field(default_factory=dict)
    roll: float = 0.0
    ik_pos_err_m: dict[str, float] = field(default_factory=dict)
    ik_rot_err_rad: dict[str, float] = field(default_factory=dict)
    depth_source: str = "nominal"
    timing_ms: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form (the pick log's ``plan`` record)."""
        pose = None
        if self.pose is not None:
            pose = {"position": _l(self.pose.position), "closing_angle": float(self.pose.closing_angle),
                    "pre_grasp": _l(self.pose.pre_grasp), "lift": _l(self.pose.lift)}
        return {
            "ok": self.ok, "failure": self.failure, "reason": self.reason,
            "grasp": None if self.grasp is None else self.grasp.to_json(),
            "pose": pose,
            "roll": float(self.roll),
            "depth_source": self.depth_source,
            "positions": {k: _l(v) for k, v in self.positions.items()},
            "joint_targets": {k: _l(v) for k, v in self.targets.items()},
            "ik_pos_err_m": {k: float(v) for k, v in self.ik_pos_err_m.items()},
            "ik_rot_err_rad": {k: float(v) for k, v in self.ik_rot_err_rad.items()},
            "timing_ms": {k: round(float(v), 3) for k, v in self.timing_ms.items()},
        }


def _l(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, float).reshape(-1)]


#: Which detected stem branches the grasp's clearance test sees: ``"all"`` (every non-peduncle
#: branch the vision reports) or ``"attached"`` (only branches with an end on the peduncle:
#: pedicels; calyx sepals lying on a tomato are left to the tomato discs). The planner uses
#: "attached": in 50 simulated picks, "all" let sepals block every candidate in 15 (70 %
#: success), "attached" gave 96 % with the grasp on the true peduncle.
BRANCH_FILTERS = ("all", "attached")


def attached_branches(features: TrussFeatures, tol_mm: float = 3.0) -> list[np.ndarray]:
    """The branches (each ``(M, 2)`` px) with an end within ``tol_mm`` of the peduncle polyline."""
    ped = np.asarray(features.peduncle, float)
    if len(ped) < 2:
        return []
    tol = tol_mm * float(features.px_per_mm)
    branches = [np.asarray(b, float) for b in features.branches]
    kept = [b for b in branches if len(b)]
    if not kept:
        return []
    # both ends of every branch against the peduncle in one call (one call per branch cost ~0.25 ms)
    near = polyline.within(ped, np.concatenate([b[[0, -1]] for b in kept]), tol).reshape(-1, 2)
    return [b for b, ok in zip(kept, near[:, 0] | near[:, 1]) if ok]


def features_for_grasp(features: TrussFeatures, branch_filter: str = "all") -> TrussFeatures:
    """The features the grasp core plans on, with the branches selected by ``branch_filter``."""
    if branch_filter == "all":
        return features
    if branch_filter == "attached":
        return replace(features, branches=attached_branches(features))
    raise InputError(f"branch filter must be one of {', '.join(BRANCH_FILTERS)}, got {branch_filter!r}")


def grasp_candidates(features: TrussFeatures, gripper: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The feasible grasp candidates of a truss (for drawing): ``(xy (M, 2) px, angle (M,) rad)``."""
    g = gripper if gripper is not None else GripperParams.default()
    res = plan_batch(pack_features([features], min_sizes=GRASP_PAD, n_candidates=GRASP_CANDIDATES), g)
    ok = np.asarray(res.feasible[0], bool)
    return np.asarray(res.cand_xy[0], float)[ok], np.asarray(res.cand_angle[0], float)[ok]


class Planner:
    """Detect, plan the grasp, lift it to 3D and solve IK for the five motion targets.

    Args:
        robot: a ``vinejax.kinematics.Robot`` (default: the PincherX 150 URDF).
        setup: camera set-up (default ``calib/default.json``).
        gripper: ``GripperParams`` (default ``robots/pincherx150/gripper.json``).
        motion: approach, place and tolerance parameters.
        px_per_mm: image scale for the vision; default from the set-up at the peduncle height.
        vision_params: passed to ``vinejax.vision.detect``.
        branch_filter: which detected branches the clearance test sees (:data:`BRANCH_FILTERS`).
    """

    def __init__(self, robot: Any = None, setup: CameraSetup | None = None, gripper: Any = None, *,
                 motion: MotionParams | None = None, px_per_mm: float | None = None,
                 vision_params: Any = None, branch_filter: str = "attached"):
        if branch_filter not in BRANCH_FILTERS:
            raise InputError(f"branch filter must be one of {', '.join(BRANCH_FILTERS)}, got {branch_filter!r}")
        self.branch_filter = branch_filter
        self.robot = robot if robot is not None else load_robot()
        self.chain = self.robot.chain(TOOL_LINK)
        self.joint_names = tuple(self.chain.joint_names)
        self.setup = setup if setup is not None else CameraSetup.load()
        self.gripper = gripper if gripper is not None else GripperParams.default()
        self.motion = motion if motion is not None else MotionParams()
        self.px_per_mm = float(px_per_mm) if px_per_mm is not None else self.setup.px_per_mm()
        self.vision_params = vision_params
        #: Fingertip reach past the tool point (m), from the URDF's finger geometry.
        self.fingertip_beyond_tool_m = fingertip_beyond_tool_m()
        place = np.asarray(self.motion.place_m, float)
        if place.shape != (3,) or not np.all(np.isfinite(place)):
            raise InputError(f"place position must be a finite (x, y, z) in metres, got {self.motion.place_m!r}")
        place = place + np.array([0.0, 0.0, self.setup.table_height_m])  # place_m z is above the table
        self._place = place
        self._pre_place = place + np.array([0.0, 0.0, self.motion.retreat_m])
        self.warm = False

    # -- stages -----------------------------------------------------------------------------
    def detect(self, rgb: np.ndarray) -> TrussFeatures:
        """Vision: ``rgb`` RGB uint8 ``(H, W, 3)`` → features (status ``ok`` or a reason)."""
        return detect(rgb, self.px_per_mm, params=self.vision_params)

    def grasp_depth(self, depth: np.ndarray | None, xy: np.ndarray) -> float | None:
        """Depth (m) at the grasp pixel: the near end (10th percentile) of the valid depths in a
        small window, since the stem is the nearest surface there; None without valid depth."""
        if depth is None:
            return None
        d = np.asarray(depth)
        r = int(self.motion.depth_window_px)
        x, y = int(round(float(xy[0]))), int(round(float(xy[1])))
        win = d[max(0, y - r): y + r + 1, max(0, x - r): x + r + 1]
        valid = win[np.isfinite(win) & (win > 0)]
        if valid.size == 0:
            return None
        return float(np.percentile(valid, 10))

    def plan(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> PlanResult:
        """Plan one pick from an image (and optionally its aligned depth, metres).

        Args:
            rgb: RGB uint8 ``(H, W, 3)``, the set-up's image size.
            depth: float ``(H, W)`` depth in metres aligned to ``rgb`` (0 = unknown), or None.

        Returns:
            :class:`PlanResult` (never raises for a truss it cannot grasp: ``ok`` is False and
            ``failure`` says which stage).

        Raises:
            ImageError / InputError: an unusable image or depth (wrong shape, dtype).
        """
        rgb = np.asarray(rgb)
        intr = self.setup.intrinsics
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"plan: need an RGB uint8 (H, W, 3) image, got {rgb.dtype} {rgb.shape}")
        if depth is not None and np.shape(depth) != rgb.shape[:2]:
            raise InputError(f"plan: depth {np.shape(depth)} does not match the image {rgb.shape[:2]}")
        if rgb.shape[:2] != (intr.height, intr.width):
            raise InputError(f"plan: image is {rgb.shape[1]}x{rgb.shape[0]} but the camera set-up is "
                             f"{intr.width}x{intr.height}")
        t0 = time.perf_counter()
        features = self.detect(rgb)
        t1 = time.perf_counter()
        result = self.plan_features(features, depth)
        result.timing_ms = {"detect": (t1 - t0) * 1e3, **result.timing_ms}
        result.timing_ms["total"] = (time.perf_counter() - t0) * 1e3
        return result

    def plan_features(self, features: TrussFeatures, depth: np.ndarray | None = None) -> PlanResult:
        """Plan from features already detected (grasp → lift → IK); see :meth:`plan`."""
        timing: dict[str, float] = {}
        t0 = time.perf_counter()
        multi = bool(features.trusses)
        features = choose_planned(features, lambda t: plan_grasp_padded(features_for_grasp(t, self.branch_filter), self.gripper))
        if features.status != "ok":
            return PlanResult(False, "vision", f"vision: {features.status}", features, timing_ms=timing)
        seen = features_for_grasp(features, self.branch_filter)   # once: the fruit check needs it too
        # a multi-truss record's chosen truss was planned on these very features just now
        grasp = features.grasp if multi and features.grasp is not None else plan_grasp_padded(seen, self.gripper)
        timing["grasp"] = (time.perf_counter() - t0) * 1e3
        features.grasp = grasp
        if not grasp.found:
            return PlanResult(False, "planning", f"no grasp: {grasp.reason or 'no feasible candidate'}",
                              features, grasp, timing_ms=timing)
        t0 = time.perf_counter()
        try:
            pose, source = self._lift(grasp, depth)
            if self.motion.fruit_check_tries > 0:
                grasp, pose, source = self.clear_of_fruit(seen, depth, grasp, pose, source)
                features.grasp = grasp
        except (LimitError, InputError) as e:
            timing["lift"] = (time.perf_counter() - t0) * 1e3
            return PlanResult(False, "planning", f"lift: {e}", features, grasp, timing_ms=timing)
        timing["lift"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        result = self._solve_targets(features, grasp, pose)
        timing["ik"] = (time.perf_counter() - t0) * 1e3
        result.timing_ms = timing
        result.depth_source = source
        return result

    def _lift(self, grasp: Grasp2D, depth: np.ndarray | None) -> tuple[Any, str]:
        """The 3D tool pose of a 2D grasp (stem height from the depth at the grasp, else the
        set-up's nominal peduncle height) and where the height came from (``"depth"`` or
        ``"nominal"``). Raises LimitError / InputError from :func:`lift_grasp`."""
        depth_at = self.grasp_depth(depth, grasp.xy)
        if depth_at is not None:
            pose = lift_grasp(grasp, self.setup, depth_m=depth_at, approach_m=self.motion.approach_m)
            h = float(pose.position[2]) - self.setup.table_height_m
            lo, hi = self.motion.height_range_m
            if lo <= h <= hi:
                return self._raise_to_finger_depth(pose, "depth"), "depth"
        pose = lift_grasp(grasp, self.setup, grasp_height_m=self.setup.peduncle_z_m,
                          approach_m=self.motion.approach_m)
        return self._raise_to_finger_depth(pose, "nominal"), "nominal"

    def _raise_to_finger_depth(self, pose: Any, source: str = "nominal") -> Any:
        """Shift the lifted grasp (pre-grasp and lift too) up from the stem's centre line so the
        fingertips end ``finger_depth_mm`` below the stem's underside, as the clearance test
        assumed. A depth reading (``source == "depth"``) is taken as the stem's upper
        surface where ``motion.stem_depth_is_top`` says so (the centre line is then half a stem
        width below it), else as its centre line; the nominal peduncle height is the centre line."""
        g = self.gripper
        up = self.motion.tool_above_stem_m
        if up is None:
            up = self.fingertip_beyond_tool_m - 1e-3 * (g.stem_width_mm / 2 + g.finger_depth_mm)
        if source == "depth" and self.motion.stem_depth_is_top:
            up -= 1e-3 * g.stem_width_mm / 2
        dz = np.array([0.0, 0.0, up])
        pose.extra["tool_above_stem_m"] = float(up)
        return replace(pose, position=pose.position + dz, pre_grasp=pose.pre_grasp + dz,
                       lift=pose.lift + dz)

    def tomato_balls(self, features: TrussFeatures) -> tuple[np.ndarray, np.ndarray]:
        """The detected tomatoes as balls resting on the table: centres ``(N, 3)`` m (base frame,
        where each circle centre's viewing ray meets ``table + radius``) and radii ``(N,)`` m."""
        ppm = float(features.px_per_mm)
        radii = np.asarray(features.radii, float).reshape(-1) / ppm / 1000.0
        if radii.size == 0:
            return np.zeros((0, 3)), radii
        xy = np.asarray(features.centers, float).reshape(-1, 2)
        pts, t = self.setup.pixel_to_plane_depth(xy, self.setup.table_height_m + radii)
        if not np.all(np.isfinite(t)):
            raise InputError("plan: a tomato centre is not in front of the camera")
        return np.asarray(pts, float), radii

    def fruit_penetration(self, grasp: Grasp2D, pose: Any, balls: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """``(N,)`` m: how deep each tomato ball reaches into the volume the open fingers sweep
        at this pose (:func:`~vinejax.geometry.gripper.fruit_penetration_3d`; > 0 = contact)."""
        opening = grasp.opening_mm if grasp.opening_mm is not None else self.gripper.opening_mm
        g = self.gripper.with_(tomato_margin_mm=1e3 * self.motion.fruit_margin_m)
        return fruit_penetration_3d(pose.position, float(pose.closing_angle), float(opening), balls[0],
                                    balls[1], g, self.fingertip_beyond_tool_m)

    def clear_of_fruit(self, features: TrussFeatures, depth: np.ndarray | None, grasp: Grasp2D,
                       pose: Any, source: str) -> tuple[Grasp2D, Any, str]:
        """The grasp whose fingers, at the tool height chosen for it, miss every tomato in 3D.

        The grasp core's 2D test takes every tomato's top at the stem's underside; where the stem
        runs lower (between or beside fruit) the fingers meet fruit it called clear. So each
        grasp is checked in 3D (:meth:`fruit_penetration`: the fingers' descent and closing
        sweep against the detected tomatoes as balls on the table, grown by
        ``motion.fruit_margin_m``, at the height the fingertips reach); while it touches fruit, the core plans again with ``finger_depth_mm``
        raised to what that grasp showed is needed (and the margin as its
        ``tomato_margin_mm``): the fingertips' depth below the top of the
        highest tomato they met, or the depth at which a tomato in the gap between the fingers
        reaches the finger footprints (its 2D disc grows with the depth). Up to
        ``motion.fruit_check_tries`` grasps; the first clear one is kept, else the least
        penetrating, with ``extra["clear"] = False``. ``extra`` gets ``fruit_clear`` (bool),
        ``fruit_penetration_mm`` and ``fruit_finger_depth_mm`` (the depth the core planned with).
        """
        balls = self.tomato_balls(features)
        g = self.gripper
        depth_mm = float(g.finger_depth_mm)
        margin_mm = max(float(g.tomato_margin_mm), 1e3 * self.motion.fruit_margin_m)
        tried: list[tuple[float, Grasp2D, Any, str, float]] = []
        tries = int(self.motion.fruit_check_tries)
        for attempt in range(tries):
            pen = self.fruit_penetration(grasp, pose, balls)
            worst = float(pen.max()) if pen.size else -math.inf
            tried.append((worst, grasp, pose, source, depth_mm))
            if worst <= 0 or attempt == tries - 1:
                break                      # clear, or no try left to check a re-plan
            need = self._depth_needed(grasp, pose, balls, pen > 0)
            depth_mm = max(depth_mm + 0.5, need)
            nxt = plan_grasp_padded(features, g.with_(finger_depth_mm=depth_mm, tomato_margin_mm=margin_mm))
            if not nxt.found or not nxt.extra.get("clear", True):
                break                      # nothing the 2D test calls clear at that depth
            grasp = nxt
            pose, source = self._lift(grasp, depth)
        clear = [t for t in tried if t[0] <= 0]
        worst, grasp, pose, source, used = clear[0] if clear else min(tried, key=lambda t: t[0])
        extra = dict(grasp.extra)
        extra.update(fruit_clear=worst <= 0, fruit_penetration_mm=round(max(worst, 0.0) * 1e3, 2),
                     fruit_finger_depth_mm=round(used, 2))
        if worst > 0:
            extra["clear"] = False
        return replace(grasp, extra=extra), pose, source

    def _depth_needed(self, grasp: Grasp2D, pose: Any, balls: tuple[np.ndarray, np.ndarray],
                      hit: np.ndarray) -> float:
        """The ``finger_depth_mm`` at which the core's 2D discs of the tomatoes ``hit`` (bool
        ``(N,)``) reach the finger footprints of this grasp (mm)."""
        g = self.gripper
        centers, radii = balls[0][hit], balls[1][hit]
        tip = float(pose.position[2]) - self.fingertip_beyond_tool_m
        below_top = centers[:, 2] + radii - tip                          # m, true depth below each top
        a = float(pose.closing_angle)
        across = np.array([math.cos(a), math.sin(a)])
        d = centers[:, :2] - pose.position[:2]
        u = np.abs(d @ np.array([-across[1], across[0]]))
        v = np.abs(d @ across)
        opening = grasp.opening_mm if grasp.opening_mm is not None else g.opening_mm
        inner, outer = 0.5e-3 * opening, 1e-3 * (0.5 * opening + g.finger_thickness_mm)
        du = np.maximum(u - 0.5e-3 * g.finger_width_mm, 0.0)
        dv = np.maximum(np.maximum(inner - v, v - outer), 0.0)
        m = self.motion.fruit_margin_m
        reach = np.clip(np.hypot(du, dv) - m, 0.0, radii)               # disc radius needed
        disc_depth = radii - np.sqrt(np.maximum(radii ** 2 - reach ** 2, 0.0))
        return float(1e3 * np.max(np.maximum(below_top + m, disc_depth))) + 0.5

    def _solve_targets(self, features: TrussFeatures, grasp: Grasp2D, pose: Any) -> PlanResult:
        positions = np.stack([np.asarray(pose.pre_grasp, float), np.asarray(pose.position, float),
                              np.asarray(pose.lift, float), self._place, self._pre_place])
        try:
            sol = stage_targets(self.chain, positions, float(pose.closing_angle), self.motion)
        except InputError as e:
            return PlanResult(False, "planning", f"lift: {e}", features, grasp, pose)
        out = PlanResult(True, "", "", features, grasp, pose,
                         targets={s: sol.q[i] for i, s in enumerate(STAGES)},
                         positions={s: positions[i] for i, s in enumerate(STAGES)},
                         roll=sol.roll,
                         ik_pos_err_m={s: float(sol.pos_err_m[i]) for i, s in enumerate(STAGES)},
                         ik_rot_err_rad={s: float(sol.rot_err_rad[i]) for i, s in enumerate(STAGES)})
        if not sol.ok.all():
            out.ok, out.failure, out.reason = False, "planning", sol.unreachable()
        return out

    def warmup(self, rgb: np.ndarray | None = None, depth: np.ndarray | None = None) -> float:
        """Compile everything once, so that no later :meth:`plan` compiles; returns the cold
        first call's wall time in ms.

        Runs IK on a batch with an out-of-reach target too (the solver's second pass compiles
        only when a first pass fails), and plans with and without depth.

        Args:
            rgb / depth: an image to plan on (default: a synthetic truss at the set-up's image
                size and scale, with the table plane's depth).
        """
        if rgb is None:
            intr = self.setup.intrinsics
            rgb = generate_truss(WARMUP_SEED, width=intr.width, height=intr.height, px_per_mm=self.px_per_mm).image
            depth = self.setup.plane_depth(self.setup.table_height_m)
        t0 = time.perf_counter()
        self.plan(rgb, depth)
        cold = (time.perf_counter() - t0) * 1e3
        warm_grasp_core(random_truss(0), self.gripper)   # any truss: the padded shapes are fixed
        self._compile_ik()
        self.plan(rgb, None)
        self.warm = True
        return cold

    def _compile_ik(self) -> None:
        """Both IK passes at the batch size of :data:`STAGES` (one target out of reach)."""
        n = len(STAGES)
        pos = np.tile(np.array([[0.2, 0.0, 0.1]], np.float32), (n, 1))
        pos[-1] = (0.6, 0.0, 0.1)
        solve_ik(self.chain, pos, np.full(n, math.pi / 2, np.float32), np.zeros(n, np.float32))


@dataclass(frozen=True)
class StageTargets:
    """IK of the :data:`STAGES`' tool points: ``q`` (5, 5) rad (stage × joint), ``pos_err_m`` (5,) m,
    ``rot_err_rad`` (5,) rad, ``ok`` (5,) bool (within the IK tolerances, finite joints), the
    wrist ``roll`` (rad) and the ``positions`` (5, 3) m solved for."""

    q: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    ok: np.ndarray
    roll: float
    positions: np.ndarray

    def unreachable(self) -> str:
        """Why not every stage is reachable (the failure reason of a plan)."""
        gx, gy = float(self.positions[1, 0]), float(self.positions[1, 1])
        bad = [s for s, ok in zip(STAGES, self.ok) if not ok]
        return (f"unreachable: no IK solution for {', '.join(bad)} (grasp at x={gx:.3f}, y={gy:.3f} m, "
                f"{math.hypot(gx, gy):.3f} m from the base axis; best error "
                f"{max(self.pos_err_m[~self.ok]) * 1000:.1f} mm)")


def stage_targets(chain: Any, positions: Any, closing_angle: float, motion: MotionParams) -> StageTargets:
    """Joint targets of the five :data:`STAGES`: tool points ``positions`` (5, 3) m in the base
    frame (pre-grasp, grasp, lift, place, pre-place), the tool pointing down and the wrist roll
    that closes the fingers along ``closing_angle`` (rad, base frame, about z) at the grasp point.
    What :class:`Planner` runs after lifting a grasp, and ``vinejax.physics.targets`` for a grasp
    given in the base frame.

    Raises:
        InputError: a position is not finite (nothing is solved).
    """
    positions = np.asarray(positions, float)
    if positions.shape != (len(STAGES), 3):
        raise InputError(f"stage positions must have shape ({len(STAGES)}, 3), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise InputError("non-finite grasp position")
    gx, gy = float(positions[1, 0]), float(positions[1, 1])
    roll = float(roll_for_closing_angle(float(closing_angle), math.atan2(gy, gx)))
    n = len(positions)
    res = solve_ik(chain, positions.astype(np.float32), np.full(n, math.pi / 2, np.float32),
                   np.full(n, roll, np.float32))
    q = np.asarray(res.q, float)
    pos_err = np.asarray(res.pos_err_m, float)
    rot_err = np.asarray(res.rot_err_rad, float)
    ok = (pos_err <= motion.ik_pos_tol_m) & (rot_err <= motion.ik_rot_tol_rad) & np.all(np.isfinite(q), axis=1)
    return StageTargets(q, pos_err, rot_err, ok, roll, positions)


__all__ = ["BRANCH_FILTERS", "attached_branches", "features_for_grasp", "GRASP_CANDIDATES", "GRASP_PAD", "MotionParams", "PlanResult", "Planner", "STAGES", "StageTargets", "TOOL_LINK",
           "plan_grasp_padded", "stage_targets", "warm_grasp_core"]
