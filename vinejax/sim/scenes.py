"""Scenes of the simulated world: synthetic trusses placed in the arm's reach, the demo's stored truss.

A trial's truss is a synthetic truss (``vinejax.synth``) at the set-up's image scale, moved in
the image so that its grasp region lies in the part of the view the PincherX 150 reaches from
above (a ring around the base axis on the peduncle plane).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vinejax import polyline
from vinejax.camera_model import CameraSetup
from vinejax.drivers.realsense import Frame
from vinejax.errors import InputError
from vinejax.evaluate.truth import (
    check_grasp_on_truth,
    project_on_polyline,
)
from vinejax.features import Grasp2D, TrussFeatures
from vinejax.geometry.plan import plan_grasp_padded
from vinejax.sim.camera import SimTrussCamera
from vinejax.synth import generate_truss, shift_truss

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
    h_ped = setup.peduncle_z_m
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
    for _ in range(tries):
        r = rng.uniform(*reach.target_m)
        phi = rng.uniform(-math.pi / 2, math.pi / 2)
        target = np.array([r * math.cos(phi), r * math.sin(phi), h_ped])
        if target[0] < reach.min_x_m:
            continue
        px, depth = setup.project(target)
        if not depth > 0:
            continue
        dx, dy = (int(v) for v in np.round(px - anchor))
        if np.any(lo + (dx, dy) < 0) or hi[0] + dx >= intr.width or hi[1] + dy >= intr.height:
            continue
        radii = np.hypot(*setup.pixel_to_plane(near + (dx, dy), h_ped)[:, :2].T)
        if not np.all(np.isfinite(radii)):
            continue
        if min(radii) < reach.stem_m[0] or max(radii) > reach.stem_m[1]:
            continue
        return shift_truss(truss, dx, dy)
    return None


def true_grasp(truss: Any, gripper: Any = None) -> Grasp2D | None:
    """The grasp planned on the truss's TRUE features, if it passes the truth check, else None
    (the sim shows only trusses a perfect vision front-end could get right)."""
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
    intr = setup.intrinsics
    ppm = setup.px_per_mm()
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
