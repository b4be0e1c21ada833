"""``vinejax demo``: the whole pipeline on a built-in synthetic truss, end to end.

image → features (vision) → grasp (JAX core) → 3D grasp pose (calibration) → joint angles (IK),
printed as a short summary and drawn in the paper's style (tomatoes, centre of mass, peduncle,
junctions, feasible grasp candidates, the chosen grasp) with a caption strip of joint angles.

    vinejax demo                    # writes ./vinejax-demo/ (or a fresh vinejax-demo-N/)
    vinejax demo --out results --seed 5 --force
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.control.planner import Planner, features_for_grasp, grasp_candidates
from vinejax.errors import InputError
from vinejax.sim.scenes import default_scene
from vinejax.vision.plot import draw_features

#: Files the demo writes into its output folder.
OUTPUTS = ("demo.png", "features.json", "plan.json")
DEFAULT_DIR = "vinejax-demo"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo", help="end to end on a built-in synthetic truss: image -> features -> grasp -> joint angles",
        description="Detect a built-in synthetic truss, plan its caging grasp, lift it to the robot "
                    "base frame and solve IK; print a summary and write the annotated picture, the "
                    "features JSON and the plan JSON.")
    p.add_argument("--out", metavar="DIR", help=f"output folder (default: a fresh ./{DEFAULT_DIR}[-N])")
    p.add_argument("--seed", type=int, default=None, help="which synthetic truss (default: the built-in one)")
    p.add_argument("--setup", metavar="CALIB.json", help="camera set-up (default calib/default.json)")
    p.add_argument("--force", action="store_true", help="replace existing outputs in --out")
    p.set_defaults(func=run_demo)


def output_dir(out: str | Path | None, force: bool) -> Path:
    """The folder to write into: ``out`` (refusing to replace outputs there unless ``force``) or
    the first of ``vinejax-demo``, ``vinejax-demo-2``, ... that holds none of :data:`OUTPUTS`."""
    if out is not None:
        d = Path(out)
        if d.exists() and not d.is_dir():
            raise InputError(f"{d} exists and is not a folder")
        taken = [n for n in OUTPUTS if (d / n).exists()]
        if taken and not force:
            raise InputError(f"{d} already holds {', '.join(taken)}; pass --force to replace them")
        return d
    d, k = Path(DEFAULT_DIR), 1
    while d.exists() and any((d / n).exists() for n in OUTPUTS):
        k += 1
        d = Path(f"{DEFAULT_DIR}-{k}")
    return d


@dataclass
class DemoResult:
    """What :func:`run` computed: the plan (warm call), the cold call's ms, the image, the truth."""

    plan: Any
    cold_ms: float
    image: np.ndarray
    annotated: np.ndarray
    truss: Any


def run(seed: int | None = None, setup_path: str | Path | None = None) -> DemoResult:
    """Plan the built-in truss (or the one of ``seed``): a cold call, then a warm one (reported)."""
    import time

    setup = CameraSetup.load(setup_path)
    frame, truss = default_scene(setup, seed)
    planner = Planner(setup=setup)
    t0 = time.perf_counter()
    planner.plan(frame.rgb, frame.depth_m)
    cold = (time.perf_counter() - t0) * 1e3
    plan = planner.plan(frame.rgb, frame.depth_m)
    return DemoResult(plan, cold, frame.rgb, annotate(frame.rgb, plan, planner), truss)


def annotate(rgb: np.ndarray, plan: Any, planner: Any) -> np.ndarray:
    """The paper-style picture: the features and the chosen grasp as ``vinejax.vision.plot`` draws
    them, the grasp core's feasible candidates as black closing segments, and a caption strip with
    the joint angles.

    Returns:
        RGB uint8 ``(H + strip, W, 3)``.
    """
    feats = plan.features
    img = np.ascontiguousarray(rgb, np.uint8)
    if feats is not None:
        segments = None
        if feats.status == "ok":
            xy, angle = grasp_candidates(features_for_grasp(feats, planner.branch_filter), planner.gripper)
            half = 0.5 * planner.gripper.opening_mm * feats.px_per_mm
            d = half * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            segments = np.stack([xy - d, xy + d], axis=1)  # (C, 2, 2) px
        img = draw_features(img, feats, candidates=segments)
    return np.vstack([img, caption(plan, img.shape[1])])


def caption(plan: Any, width: int) -> np.ndarray:
    """A white strip with the grasp and the joint angles per stage (rad and deg)."""
    lines = caption_lines(plan)
    strip = np.full((14 + 24 * len(lines), width, 3), 255, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(strip, text, (10, 28 + 24 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def caption_lines(plan: Any) -> list[str]:
    if not plan.ok and not plan.targets:
        return [f"no grasp: {plan.reason}"]
    g = plan.grasp
    p = plan.pose.position
    out = [f"grasp ({g.xy[0]:.0f}, {g.xy[1]:.0f}) px, closing {math.degrees(g.angle):+.1f} deg -> "
           f"base ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, wrist roll {math.degrees(plan.roll):+.1f} deg"]
    for stage, q in plan.targets.items():
        out.append(f"{stage:<9} q = [" + ", ".join(f"{v:+.3f}" for v in q) + "] rad  (["
                   + ", ".join(f"{math.degrees(v):+.1f}" for v in q) + "] deg)")
    return out


def summary(res: DemoResult) -> str:
    """The printed summary: tomatoes, CoM, junctions, grasp, base-frame pose, joint angles, errors, ms."""
    plan = res.plan
    f = plan.features
    ppm = f.px_per_mm
    origin = "built-in synthetic truss" if getattr(res.truss, "layout", None) is None else "synthetic truss"
    lines = [f"truss: {origin} (seed {res.truss.seed}), {f.image_size or res.image.shape[1::-1]} px, "
             f"{ppm:.3f} px/mm; vision status {f.status}"]
    radii_mm = ", ".join(f"{r / ppm:.1f}" for r in f.radii)
    lines.append(f"tomatoes: {len(f.radii)} (true {len(res.truss.truth.radii)}), radii mm [{radii_mm}]")
    if f.com is not None:
        lines.append(f"centre of mass: ({f.com[0]:.1f}, {f.com[1]:.1f}) px")
    lines.append(f"junctions: {len(f.junctions)} (true {len(res.truss.truth.junctions)}) "
                 + " ".join(f"({j[0]:.0f}, {j[1]:.0f})" for j in f.junctions))
    if plan.grasp is not None and plan.grasp.found:
        g = plan.grasp
        lines.append(f"grasp: ({g.xy[0]:.1f}, {g.xy[1]:.1f}) px, closing direction {math.degrees(g.angle):+.1f} deg")
    if plan.pose is not None:
        p = plan.pose.position
        lines.append(f"grasp pose (base frame): ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, closing angle "
                     f"{math.degrees(plan.pose.closing_angle):+.1f} deg, "
                     f"wrist roll {math.degrees(plan.roll):+.1f} deg, height from {plan.depth_source}")
    if plan.targets:
        names = ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
        lines.append("joint targets     " + " ".join(f"{n:>12}" for n in names) + "   IK pos / rot error")
        for stage, q in plan.targets.items():
            err = f"{plan.ik_pos_err_m[stage] * 1e3:.3f} mm / {math.degrees(plan.ik_rot_err_rad[stage]):.3f} deg"
            lines.append(f"  {stage:<9} rad " + " ".join(f"{v:>+12.4f}" for v in q) + f"   {err}")
            lines.append(f"  {'':<9} deg " + " ".join(f"{math.degrees(v):>+12.2f}" for v in q))
    if not plan.ok:
        lines.append(f"NO PLAN ({plan.failure}): {plan.reason}")
    t = plan.timing_ms
    stages = " + ".join(f"{k} {t[k]:.1f}" for k in ("detect", "grasp", "lift", "ik") if k in t)
    lines.append(f"time (warm): {stages} = {t.get('total', float('nan')):.1f} ms; "
                 f"first (cold) call {res.cold_ms:.0f} ms")
    return "\n".join(lines)


def write_outputs(res: DemoResult, out_dir: Path) -> list[Path]:
    """Write :data:`OUTPUTS` into ``out_dir`` (created if needed); returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, feats, planj = (out_dir / n for n in OUTPUTS)
    if not cv2.imwrite(str(png), cv2.cvtColor(res.annotated, cv2.COLOR_RGB2BGR)):
        raise InputError(f"{png}: could not write the picture")
    res.plan.features.save(feats)
    planj.write_text(json.dumps(res.plan.to_json(), indent=1))
    return [png, feats, planj]


def run_demo(args: argparse.Namespace) -> int:
    out_dir = output_dir(args.out, args.force)
    res = run(args.seed, args.setup)
    print(summary(res))
    for p in write_outputs(res, out_dir):
        print(f"wrote {p}")
    return 0 if res.plan.ok else 1
