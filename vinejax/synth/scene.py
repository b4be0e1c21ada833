"""A synthetic scene: 0..4 trusses on one background, with per-truss ground truth.

:func:`generate_scene` covers what :func:`~vinejax.synth.truss.generate_truss` does not: several
trusses (apart, or a touching pair whose fruit press against each other), trusses cut by the
image border, empty images (background only), and phone resolutions (the default scale grows
with the image). The truth holds what can be seen: a tomato cut by the border keeps the centre
and radius of the whole fruit (even outside the image) and is flagged ``truncated``; a tomato
entirely outside the image, junctions outside it and the hidden part of the peduncle are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.labelme import features_to_labelme, trusses_to_labelme
from vinejax.synth.layout import TrussLayout, random_layout
from vinejax.synth.render import Look, render, render_empty
from vinejax.synth.surfaces import crate_walls
from vinejax.synth.truss import MAX_SIDE_PX, N_TOMATOES_RANGE, PX_PER_MM_RANGE, _place, check_look, free_box, look_rng

#: Most trusses one scene holds.
MAX_TRUSSES = 4
#: A tomato cut by the border shows at least this share of its disc (or none of it), so that
#: the truth never asks for a sliver no one could call a tomato.
MIN_VISIBLE_SHARE = 0.4
#: Smallest gap between trusses that are apart, mm.
APART_MM = 12.0
#: Tomato count per truss when a scene holds several.
N_TOMATOES_SEVERAL = (3, 7)


@dataclass
class SynthScene:
    """A rendered scene and its truth.

    Attributes:
        image: RGB uint8 ``(H, W, 3)``.
        px_per_mm: image scale, px/mm.
        trusses: one truth per truss in view (what is visible; px, original frame).
        truncated: per truss, ``(N,)`` bool: the tomato's outline is cut by the image border.
        stem_mask, tomato_mask: bool ``(H, W)``, all trusses together (before blur).
        layouts: the drawn trusses in px (whole, also the parts outside the image).
        background, light, palette: the look (see :func:`generate_scene`).
        tight, touching, border: how the scene was arranged.
        seed: the seed it was generated from.
        flags: LabelMe image-level flags (``empty``, ``tight``, ``touching``, ``border``).
    """

    image: np.ndarray
    px_per_mm: float
    trusses: list[TrussFeatures]
    truncated: list[np.ndarray]
    stem_mask: np.ndarray
    tomato_mask: np.ndarray
    layouts: list[TrussLayout]
    background: str
    light: str
    palette: str
    tight: bool = False
    touching: bool = False
    border: bool = False
    seed: int = 0
    flags: dict[str, bool] = field(default_factory=dict)

    @property
    def truth(self) -> TrussFeatures:
        """All trusses as one feature set (tomatoes and junctions of every truss), for image-level
        matching; ``peduncle`` and ``ends`` are those of the first truss."""
        w, h = self.image.shape[1], self.image.shape[0]
        if not self.trusses:
            return TrussFeatures(px_per_mm=self.px_per_mm, status="no_truss", image_size=(w, h))
        t0 = self.trusses[0]
        return TrussFeatures(
            px_per_mm=self.px_per_mm,
            centers=np.concatenate([t.centers for t in self.trusses]).reshape(-1, 2),
            radii=np.concatenate([t.radii for t in self.trusses]),
            peduncle=t0.peduncle, ends=t0.ends,
            junctions=np.concatenate([t.junctions for t in self.trusses]).reshape(-1, 2),
            branches=[b for t in self.trusses for b in t.branches],
            image=t0.image, image_size=(w, h))

    def labelme(self, image_path: str | None = None) -> dict[str, Any]:
        """LabelMe dict: every shape of truss ``k`` has ``group_id`` k; tomato circles carry the
        shape flag ``truncated``. An empty scene has no shapes."""
        path = image_path or f"{self.seed:06d}.png"
        h, w = self.image.shape[:2]
        if not self.trusses:
            return features_to_labelme(TrussFeatures(px_per_mm=self.px_per_mm, image_size=(w, h)), path,
                                       flags=dict(self.flags))
        d = trusses_to_labelme(self.trusses, path, flags=dict(self.flags))
        cut = iter(np.concatenate(self.truncated))   # tomato shapes come in truss order
        for s in d["shapes"]:
            if s["label"] == "tomato":
                s["flags"] = {"truncated": bool(next(cut))}
        return d

    def info(self) -> dict[str, Any]:
        """The ``<id>_info.json`` content: scale, seed and how the scene was made."""
        return {"px_per_mm": self.px_per_mm, "seed": self.seed, "background": self.background,
                "light": self.light, "palette": self.palette, "n_trusses": len(self.trusses),
                "tight": self.tight, "touching": self.touching, "border": self.border}


def default_px_per_mm_range(width: int, height: int) -> tuple[float, float]:
    """Scale range for an image size: :data:`PX_PER_MM_RANGE` at 720 px, growing with the short
    side (a phone photo of a truss from the same height has more pixels per mm)."""
    f = max(1.0, min(width, height) / 720.0)
    return PX_PER_MM_RANGE[0] * f, PX_PER_MM_RANGE[1] * f


def _stem_points(lay: TrussLayout) -> np.ndarray:
    return np.concatenate([lay.peduncle, *lay.pedicels]) if lay.pedicels else lay.peduncle


def _clearances(a: TrussLayout, b: TrussLayout) -> tuple[float, float]:
    """(fruit gap, stem gap) px between two trusses: the smallest gap between tomato outlines, and
    between a stem of one and a tomato or stem of the other (negative: they overlap)."""
    ra, rb = a.semi_axes.max(1), b.semi_axes.max(1)
    d = np.linalg.norm(a.centers[:, None] - b.centers[None], axis=-1)
    fruit = float((d - ra[:, None] - rb[None]).min())
    sa, sb = _stem_points(a)[::2], _stem_points(b)[::2]
    g1 = (np.linalg.norm(sa[:, None] - b.centers[None], axis=-1) - rb[None]).min()
    g2 = (np.linalg.norm(sb[:, None] - a.centers[None], axis=-1) - ra[None]).min()
    g3 = np.linalg.norm(sa[:, None] - sb[None], axis=-1).min() - 0.5 * (
        float(np.max(a.peduncle_width)) + float(np.max(b.peduncle_width)))
    return fruit, float(min(g1, g2, g3))


def _inside(pts: np.ndarray, w: int, h: int) -> np.ndarray:
    return (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)


_DISC = np.stack(np.meshgrid(np.linspace(-1, 1, 25), np.linspace(-1, 1, 25)), -1).reshape(-1, 2)
_DISC = _DISC[np.hypot(_DISC[:, 0], _DISC[:, 1]) <= 1.0]


def visible_share(centers: np.ndarray, radii: np.ndarray, w: int, h: int) -> np.ndarray:
    """``(N,)`` share of each tomato disc inside the w × h image (sampled on a 25 × 25 grid)."""
    return np.array([_inside(c + r * _DISC, w, h).mean() for c, r in zip(centers, radii)])


def cut_by_border(lay: TrussLayout, w: int, h: int) -> np.ndarray:
    """``(N,)`` bool: the tomato's drawn outline (ellipse) reaches past the image border."""
    a, b = lay.semi_axes[:, 0], lay.semi_axes[:, 1]
    c, s = np.cos(lay.tilt), np.sin(lay.tilt)
    ex, ey = np.sqrt((a * c) ** 2 + (b * s) ** 2), np.sqrt((a * s) ** 2 + (b * c) ** 2)
    x, y = lay.centers[:, 0], lay.centers[:, 1]
    return (x - ex < 0) | (x + ex > w) | (y - ey < 0) | (y + ey > h)


def visible_truth(lay: TrussLayout, w: int, h: int, ppm: float, image: str
                  ) -> tuple[TrussFeatures, np.ndarray]:
    """The truth of one drawn truss as far as the image shows it, and its ``truncated`` flags.

    Tomatoes with any visible part keep their whole centre and radius; the peduncle is its
    longest run of vertices inside the image (``ends`` = that run's ends), junctions those on it,
    pedicels the inside points of the kept tomatoes' pedicels.
    """
    keep = visible_share(lay.centers, lay.radii, w, h) > 0
    cut = cut_by_border(lay, w, h)[keep]
    inside = _inside(lay.peduncle, w, h)
    best, start = (0, 0), None
    for k, ok in enumerate(np.append(inside, False)):
        if ok and start is None:
            start = k
        elif not ok and start is not None:
            if k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    lo, hi = best
    peduncle = lay.peduncle[lo:hi]
    jidx = [int(j) for j in lay.junction_index if lo <= j < hi]
    branches = []
    for line, ti in zip(lay.pedicels, lay.pedicel_tomato):
        pts = line[_inside(line, w, h)]
        if keep[ti] and len(pts) >= 2:
            branches.append(pts)
    truth = TrussFeatures(
        px_per_mm=ppm, centers=lay.centers[keep].copy(), radii=lay.radii[keep].copy(),
        peduncle=peduncle.copy(), junctions=lay.peduncle[jidx].reshape(-1, 2).copy(),
        ends=peduncle[[0, -1]].copy() if len(peduncle) >= 2 else np.zeros((0, 2)),
        branches=branches, status="ok", image=image, image_size=(w, h))
    return truth, cut


def _place_cut(layout: TrussLayout, rng: np.random.Generator, ppm: float, w: int, h: int
               ) -> TrussLayout | None:
    """Place the truss so that the image border cuts some of its tomatoes (each kept tomato shows
    at least MIN_VISIBLE_SHARE, at least two show whole); None if no try works."""
    for _ in range(60):
        angle = rng.uniform(-math.pi, math.pi)
        px = layout.transformed(ppm, angle)
        lo, hi = px.all_points().min(0), px.all_points().max(0)
        d_px = 2 * float(np.mean(px.radii))
        side = int(rng.integers(4))
        out = rng.uniform(0.3, 1.3) * d_px          # how far past the border the truss reaches
        size = np.array([w, h], float)
        shift = np.empty(2)
        for ax in (0, 1):
            room = size[ax] - (hi[ax] - lo[ax])
            shift[ax] = -lo[ax] + (rng.uniform(0, room) if room > 0 else rng.uniform(room, 0))
        ax = side // 2
        if side % 2 == 0:
            shift[ax] = -lo[ax] - out
        else:
            shift[ax] = size[ax] - hi[ax] + out
        cand = layout.transformed(ppm, angle, shift)
        share = visible_share(cand.centers, cand.radii, w, h)
        seen = share > 0
        if (np.any(seen & (share < MIN_VISIBLE_SHARE)) or np.sum(share > 0.999) < 2
                or not np.any(cut_by_border(cand, w, h) & seen)):
            continue
        return cand
    return None


def _place_touching(layout: TrussLayout, other: TrussLayout, rng: np.random.Generator, ppm: float,
                    box: np.ndarray) -> TrussLayout | None:
    """Place the truss so that its fruit touch ``other``'s (fruit gap about 0, stems clear)."""
    for _ in range(40):
        angle = rng.uniform(-math.pi, math.pi)
        base = layout.transformed(ppm, angle)
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        c_other = other.centers.mean(0)
        c_self = base.centers.mean(0)
        t_lo, t_hi = 0.0, float(np.ptp(other.all_points(), 0).max() + np.ptp(base.all_points(), 0).max())
        target = -0.03 * float(np.mean(base.radii))   # pressed together: a little overlap in view
        for _ in range(30):
            t = 0.5 * (t_lo + t_hi)
            cand = layout.transformed(ppm, angle, c_other + t * u - c_self)
            fruit, _ = _clearances(other, cand)
            if fruit < target:
                t_lo = t
            else:
                t_hi = t
        cand = layout.transformed(ppm, angle, c_other + t_hi * u - c_self)
        fruit, stem = _clearances(other, cand)
        pts = cand.all_points()
        if stem > 2.0 and abs(fruit - target) < 2.0 and np.all(pts.min(0) >= box[:2]) \
                and np.all(pts.max(0) <= box[2:]):
            return cand
    return None


def _place_apart(layout: TrussLayout, placed: list[TrussLayout], rng: np.random.Generator, ppm: float,
                 w: int, h: int, box: np.ndarray) -> TrussLayout | None:
    for _ in range(30):
        cand = _place(layout, rng, ppm, w, h, box)
        if cand is None:
            return None
        if all(min(_clearances(p, cand)) >= APART_MM * ppm for p in placed):
            return cand
    return None


def generate_scene(seed: int, *, width: int = 1280, height: int = 720, px_per_mm: float | None = None,
                   background: str = "belt", light: str = "even", palette: str = "lab",
                   n_trusses: int = 1, n_tomatoes: int | None = None, tight: bool = False,
                   touching: bool = False, border: bool = False) -> SynthScene:
    """Render a scene of ``n_trusses`` trusses (0 = empty), deterministic per ``seed``.

    Args:
        seed: any int.
        width, height: image size, px (320 × 240 .. 8192 × 8192; phones: 1536 × 2048, 4032 × 3024).
        px_per_mm: image scale; default drawn from :func:`default_px_per_mm_range`, lowered
            (the camera further away) until every truss fits.
        background, light, palette: see :func:`~vinejax.synth.truss.generate_truss`.
        n_trusses: 0..MAX_TRUSSES.
        n_tomatoes: per truss (1..16); default from N_TOMATOES_RANGE for one truss,
            N_TOMATOES_SEVERAL for more.
        tight: tomatoes pressed together within each truss.
        touching: the first two trusses touch (fruit against fruit, stems clear of each other).
        border: the first truss is cut by the image border.

    Raises:
        InputError: bad arguments, or trusses that do not fit the frame.
    """
    try:
        seed, width, height, n_trusses = int(seed), int(width), int(height), int(n_trusses)
        n_tomatoes = None if n_tomatoes is None else int(n_tomatoes)
        px_per_mm = None if px_per_mm is None else float(px_per_mm)
    except (TypeError, ValueError):
        raise InputError("generate_scene needs numbers for seed, width, height, px_per_mm, n_trusses, "
                         "n_tomatoes") from None
    if width < 320 or height < 240 or width > MAX_SIDE_PX or height > MAX_SIDE_PX:
        raise InputError(f"image size {width}x{height} outside 320x240 .. {MAX_SIDE_PX}x{MAX_SIDE_PX}")
    if px_per_mm is not None and not (math.isfinite(px_per_mm) and 0.3 <= px_per_mm <= 10.0):
        raise InputError(f"px_per_mm must be within 0.3..10, got {px_per_mm}")
    if not 0 <= n_trusses <= MAX_TRUSSES:
        raise InputError(f"n_trusses must be within 0..{MAX_TRUSSES}, got {n_trusses}")
    if n_tomatoes is not None and not 1 <= n_tomatoes <= 16:
        raise InputError(f"n_tomatoes must be within 1..16, got {n_tomatoes}")
    if touching and n_trusses < 2:
        raise InputError("touching needs at least 2 trusses")
    if border and n_trusses < 1:
        raise InputError("border needs at least 1 truss")
    check_look(background, light, palette)
    rng = np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, 20263]))
    look = Look(background, light, palette)
    look.rng = look_rng(seed) if not look.is_lab else None
    walls_mm = crate_walls(look.rng, 1.0) if background == "crate" and look.rng is not None else ()
    if border:
        walls_mm = ()   # the border cuts the truss: no crate wall between it and the edge
    ppm = px_per_mm if px_per_mm is not None else float(rng.uniform(*default_px_per_mm_range(width, height)))
    look.px_per_mm = ppm
    name = f"{seed:06d}.png"
    if n_trusses == 0:
        look.walls = tuple((s, d * ppm) for s, d in walls_mm)
        img = render_empty(width, height, rng, look)
        empty = np.zeros((height, width), bool)
        return SynthScene(img, ppm, [], [], empty, empty.copy(), [], background, light, palette,
                          seed=seed, flags={"empty": True})

    counts = N_TOMATOES_RANGE if n_trusses == 1 else N_TOMATOES_SEVERAL
    layouts = [random_layout(rng, n_tomatoes or int(rng.integers(counts[0], counts[1] + 1)), tight=tight)
               for _ in range(n_trusses)]
    placed: list[TrussLayout] | None = None
    for _ in range(14):
        look.walls = tuple((s, d * ppm) for s, d in walls_mm)
        box = free_box(width, height, look.walls)
        placed = []
        for k, lay in enumerate(layouts):
            if k == 0 and border:
                p = _place_cut(lay, rng, ppm, width, height)
            elif k == 1 and touching:
                p = _place_touching(lay, placed[0], rng, ppm, box)
            else:
                p = _place_apart(lay, placed, rng, ppm, width, height, box)
            if p is None:
                placed = None
                break
            placed.append(p)
        if placed is not None:
            break
        if px_per_mm is None:
            ppm *= 0.92
        else:
            layouts = [lay.transformed(0.92) for lay in layouts]
    if placed is None:
        raise InputError(f"{n_trusses} truss(es) do not fit {width}x{height} px at {ppm:.2f} px/mm")
    look.px_per_mm = ppm
    out = render(placed, width, height, rng, look)
    truths, cuts = zip(*(visible_truth(p, width, height, ppm, name) for p in placed))
    flags = {"tight": bool(tight), "touching": bool(touching), "border": bool(border), "empty": False}
    return SynthScene(out.image, ppm, list(truths), list(cuts), out.stem_mask, out.tomato_mask, placed,
                      background, light, palette, bool(tight), bool(touching), bool(border), seed, flags)
