"""One synthetic truss image with its ground truth: :func:`generate_truss`."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.labelme import features_to_labelme
from vinejax.synth.layout import TrussLayout, random_layout
from vinejax.synth.render import LIGHTS, PALETTES, Look, render, render_belt
from vinejax.synth.surfaces import BACKGROUNDS, crate_walls

#: Image scale range drawn when ``px_per_mm`` is not given, px/mm.
PX_PER_MM_RANGE = (1.3, 2.2)
#: Number of tomatoes drawn when ``n_tomatoes`` is not given (inclusive).
N_TOMATOES_RANGE = (3, 10)
#: Smallest distance (px) from anything drawn to the image border.
MARGIN_PX = 16


@dataclass
class SynthTruss:
    """A rendered synthetic truss.

    Attributes:
        image: RGB uint8 ``(H, W, 3)``.
        px_per_mm: image scale, px/mm.
        truth: ground truth in original px (centres, radii, peduncle polyline from its free end,
            junctions ordered along it, both peduncle ends, branches = pedicel polylines).
        stem_mask: bool ``(H, W)``, peduncle, pedicels and calyx sepals (before blur).
        tomato_mask: bool ``(H, W)``, visible tomato pixels (not covered by stem).
        layout: the truss geometry in px (ellipse axes, sepals, widths) for tests and debugging.
        seed: the seed it was generated from.
    """

    image: np.ndarray
    px_per_mm: float
    truth: TrussFeatures
    stem_mask: np.ndarray
    tomato_mask: np.ndarray
    layout: TrussLayout
    seed: int

    def labelme(self, image_path: str | None = None) -> dict[str, Any]:
        """The LabelMe JSON dict of the truth (like the paper's data set, plus stem linestrips).

        Both peduncle ends are ``end`` points; the flag ``terminal_tomato`` says whether the
        second one lies in the last tomato's calyx (as in the real image 003, whose label marks
        only the free, cut end).
        """
        return features_to_labelme(self.truth, image_path or f"{self.seed:06d}.png",
                                   flags={"terminal_tomato": bool(self.layout.terminal)})


def shift_truss(truss: SynthTruss, dx: int, dy: int) -> SynthTruss:
    """``truss`` moved by whole pixels ``(dx, dy)`` in its image (``np.roll``: only background
    pixels wrap round), truth shifted with it (``truth.extra["shift_px"]``)."""
    off = np.array([dx, dy], float)

    def roll(a: np.ndarray) -> np.ndarray:
        return np.roll(np.roll(a, dy, axis=0), dx, axis=1)

    t = truss.truth
    truth = replace(t, centers=t.centers + off, peduncle=t.peduncle + off, junctions=t.junctions + off,
                    ends=t.ends + off, branches=[b + off for b in t.branches],
                    extra={**t.extra, "shift_px": [dx, dy]})
    return replace(truss, image=roll(truss.image), stem_mask=roll(truss.stem_mask),
                   tomato_mask=roll(truss.tomato_mask), truth=truth)


MAX_SIDE_PX = 8192  # largest image side generate_truss renders, px


def free_box(width: int, height: int, walls: tuple[tuple[int, float], ...] = ()) -> np.ndarray:
    """``(x0, y0, x1, y1)`` px where a truss may lie: the frame less MARGIN_PX and crate walls."""
    box = np.array([MARGIN_PX, MARGIN_PX, width - MARGIN_PX, height - MARGIN_PX], float)
    for side, depth in walls:
        if side < 2:
            box[0 if side == 0 else 2] += depth if side == 0 else -depth
        else:
            box[1 if side == 2 else 3] += depth if side == 2 else -depth
    return box


def _place(layout: TrussLayout, rng: np.random.Generator, ppm: float, width: int, height: int,
           box: np.ndarray | None = None) -> TrussLayout | None:
    """Scale, rotate and shift the layout into ``box`` (default :func:`free_box`); None if no
    tried rotation fits."""
    box = free_box(width, height) if box is None else box
    for _ in range(24):
        angle = rng.uniform(-math.pi, math.pi)
        px = layout.transformed(ppm, angle)
        pts = px.all_points()
        lo, hi = pts.min(0), pts.max(0)
        room = (box[2:] - box[:2]) - (hi - lo)
        if np.all(room >= 0):
            shift = box[:2] - lo + rng.uniform(0.0, 1.0, 2) * room
            return layout.transformed(ppm, angle, shift)
    return None


def check_look(background: str, light: str, palette: str) -> None:
    """:class:`InputError` unless the three are known kinds."""
    for what, value, known in (("background", background, BACKGROUNDS), ("light", light, LIGHTS),
                               ("palette", palette, PALETTES)):
        if value not in known:
            raise InputError(f"unknown {what} {value!r}; expected one of {', '.join(known)}")


def look_rng(seed: int) -> np.random.Generator:
    """The stream for everything the lab look does not draw (background, light, palette)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 20262]))


def generate_truss(seed: int, *, width: int = 1280, height: int = 720, px_per_mm: float | None = None,
                   n_tomatoes: int | None = None, background: str = "belt", light: str = "even",
                   palette: str = "lab", tight: bool = False) -> SynthTruss:
    """Render a random truss, fully in the frame, deterministic per ``seed``.

    Args:
        seed: any int; the same seed gives the same image and truth.
        width, height: image size, px (at least 320 × 240).
        px_per_mm: image scale; default drawn from :data:`PX_PER_MM_RANGE`.
        n_tomatoes: number of tomatoes (1..16); default drawn from :data:`N_TOMATOES_RANGE`.
            A truss that does not fit the frame at a random scale gets a smaller scale (so small
            images can have px_per_mm below the range); at a requested scale it is shrunk (in mm)
            until it fits, so large counts at large scales can give radii below ``RADIUS_MM``.
        background: a kind of :data:`~vinejax.synth.surfaces.BACKGROUNDS` (default the lab belt).
        light: one of :data:`~vinejax.synth.render.LIGHTS` (default ``even``, the lab's).
        palette: ``lab`` (red fruit, green stems) or ``varied`` (red to orange, green to olive).
        tight: a cluster of tomatoes pressed together (see :func:`random_layout`).
            The defaults give the same image as before these options existed, seed for seed.

    Returns:
        :class:`SynthTruss` with the image and its ground truth in original-frame pixels.

    Raises:
        InputError: bad size, scale or count, or a truss that cannot fit in the frame.
    """
    try:
        seed, width, height = int(seed), int(width), int(height)
        n_tomatoes = None if n_tomatoes is None else int(n_tomatoes)
        px_per_mm = None if px_per_mm is None else float(px_per_mm)
    except (TypeError, ValueError):
        raise InputError(f"generate_truss needs numbers: seed={seed!r}, width={width!r}, height={height!r}, "
                         f"px_per_mm={px_per_mm!r}, n_tomatoes={n_tomatoes!r}") from None
    if int(width) < 320 or int(height) < 240:
        raise InputError(f"image size {width}x{height} too small (at least 320x240)")
    if int(width) > MAX_SIDE_PX or int(height) > MAX_SIDE_PX:
        # A typo like --width 100000 would otherwise die in a 100 GiB allocation.
        raise InputError(f"image size {width}x{height} too large (at most {MAX_SIDE_PX} px per side)")
    if px_per_mm is not None and not (math.isfinite(px_per_mm) and 0.3 <= px_per_mm <= 10.0):
        raise InputError(f"px_per_mm must be within 0.3..10, got {px_per_mm}")
    if n_tomatoes is not None and not (1 <= int(n_tomatoes) <= 16):
        raise InputError(f"n_tomatoes must be within 1..16, got {n_tomatoes}")
    check_look(background, light, palette)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 20260]))
    look = Look(background, light, palette)
    if not look.is_lab:
        look.rng = look_rng(seed)
        if background == "crate":
            look.walls = crate_walls(look.rng, 1.0)  # depth in mm here; px once the scale is known
    ppm = float(px_per_mm) if px_per_mm is not None else float(rng.uniform(*PX_PER_MM_RANGE))
    n = int(n_tomatoes) if n_tomatoes is not None else int(rng.integers(N_TOMATOES_RANGE[0],
                                                                        N_TOMATOES_RANGE[1] + 1))
    layout = random_layout(rng, n, tight=bool(tight))
    walls_mm = look.walls
    placed = None
    for _ in range(12):  # a long truss at a large scale does not fit the frame:
        look.walls = tuple((side, d * ppm) for side, d in walls_mm)
        placed = _place(layout, rng, ppm, int(width), int(height), free_box(int(width), int(height), look.walls))
        if placed is not None:
            break
        if px_per_mm is None:  # random scale: move the camera up, the tomatoes keep real sizes (mm)
            ppm *= 0.92
        else:  # the caller fixed the scale: make it a smaller truss
            layout = layout.transformed(0.92)
    if placed is None:
        raise InputError(f"a truss of {n} tomatoes does not fit {width}x{height} px at {ppm:.2f} px/mm")

    look.px_per_mm = ppm
    out = render(placed, int(width), int(height), rng, look)
    truth = TrussFeatures(
        px_per_mm=ppm,
        centers=placed.centers.copy(),
        radii=placed.radii.copy(),
        peduncle=placed.peduncle.copy(),
        junctions=placed.junctions.copy(),
        ends=placed.peduncle[[0, -1]].copy(),
        branches=[p.copy() for p in placed.pedicels],
        status="ok",
        image=f"{int(seed):06d}.png",
        image_size=(int(width), int(height)),
    )
    return SynthTruss(out.image, ppm, truth, out.stem_mask, out.tomato_mask, placed, int(seed))


def generate_belt(seed: int, *, width: int = 1280, height: int = 720) -> np.ndarray:
    """An image of the empty belt (no truss), same look and camera model; RGB uint8 (H, W, 3).

    For testing the "no truss" path of a detector; deterministic per ``seed``.
    """
    if int(width) < 32 or int(height) < 32:
        raise InputError(f"image size {width}x{height} too small")
    if int(width) > MAX_SIDE_PX or int(height) > MAX_SIDE_PX:
        raise InputError(f"image size {width}x{height} too large (at most {MAX_SIDE_PX} px per side)")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 20261]))
    return render_belt(int(width), int(height), rng)
