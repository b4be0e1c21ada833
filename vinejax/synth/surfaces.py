"""Surfaces a truss lies on, seen from above: float32 RGB (h, w, 3) in 0..255 before the camera.

``belt`` is the lab's blue belt (two-tone sheet, an occasional seam). The others are what a user
has at hand: grey, white or black paper (fibre texture, cockling, folds, sometimes the edge of a
second sheet), the floor of a blue or green-blue plastic crate (a grid of lighter holes, walls
with slots at the image edges), and a wooden bench (planks, grain, knots, warm brown). Sizes of
holes, grain and planks are in millimetres, so they scale with ``px_per_mm``.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Background kinds :func:`surface` draws.
BACKGROUNDS = ("belt", "grey_paper", "white_paper", "black_paper", "crate", "bench")


def smooth_field(rng: np.random.Generator, w: int, h: int, amp: float, cells=(3, 5)) -> np.ndarray:
    """A low-frequency random field ``1 + amp * noise``, float32 (h, w)."""
    grid = rng.uniform(-1.0, 1.0, cells).astype(np.float32)
    return 1.0 + amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def belt(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """Blue belt: uneven, sometimes two sheets with a seam."""
    g = rng.uniform(118, 150)
    colour = np.array([rng.uniform(0, 12), g, g * rng.uniform(1.25, 1.45)], np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = colour
    img *= smooth_field(rng, w, h, rng.uniform(0.02, 0.06), (4, 7))[..., None]
    if rng.random() < 0.5:
        x = np.arange(w, dtype=np.float32)[None, :]
        y = np.arange(h, dtype=np.float32)[:, None]
        x_seam = rng.uniform(0.2, 0.8) * w + rng.uniform(-0.03, 0.03) * (y - h / 2)
        d = x - x_seam
        two_tone = np.where(d > 0, rng.uniform(0.96, 1.04), 1.0).astype(np.float32)
        line = 1.0 - rng.uniform(0.04, 0.12) * np.exp(-0.5 * (d / 0.8) ** 2)
        img *= (two_tone * line)[..., None]
    return img


def _noise(rng: np.random.Generator, w: int, h: int, cell_px: float) -> np.ndarray:
    """Zero-mean, unit-std noise with features about ``cell_px`` wide, float32 (h, w)."""
    cell = max(float(cell_px), 1.0)
    gw, gh = max(int(w / cell) + 2, 2), max(int(h / cell) + 2, 2)
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    out = cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC if cell > 1.5 else cv2.INTER_NEAREST)
    return (out - out.mean()) / max(float(out.std()), 1e-6)


def _line_coords(rng: np.random.Generator, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (px) to a random straight line crossing the frame, and its unit normal."""
    ang = rng.uniform(0, np.pi)
    nrm = np.array([np.cos(ang), np.sin(ang)], np.float32)
    p = np.array([rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h], np.float32)
    x = np.arange(w, dtype=np.float32)[None, :] - p[0]
    y = np.arange(h, dtype=np.float32)[:, None] - p[1]
    return x * nrm[0] + y * nrm[1], nrm


def paper(rng: np.random.Generator, w: int, h: int, ppm: float, shade: str) -> np.ndarray:
    """A sheet of grey, white or black paper: fibres, cockling, 0–2 folds, maybe a second sheet."""
    level = {"grey": (115.0, 180.0), "white": (196.0, 238.0), "black": (20.0, 42.0)}[shade]
    v = rng.uniform(*level)
    tint = 1.0 + np.array([rng.normal(0, 0.02), rng.normal(0, 0.01), rng.normal(0, 0.025)], np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = v * tint
    rel = 0.04 if shade == "black" else 0.012       # the same fibre relief shows more on dark paper
    tex = (rel * _noise(rng, w, h, 0.4 * ppm) + 0.6 * rel * _noise(rng, w, h, 2.5 * ppm)
           + rng.uniform(0.01, 0.035) * _noise(rng, w, h, 60.0 * ppm))
    img *= (1.0 + tex)[..., None]
    for _ in range(int(rng.choice([0, 1, 1, 2]))):  # a fold: the two faces tilt, a crease between
        d, _ = _line_coords(rng, w, h)
        face = rng.uniform(0.02, 0.07) * np.tanh(d / (rng.uniform(4.0, 25.0) * ppm))
        crease = rng.uniform(-0.08, 0.06) * np.exp(-0.5 * (d / (0.4 * ppm + 0.5)) ** 2)
        img *= (1.0 + face + crease)[..., None]
    if rng.random() < 0.3:  # the edge of a second sheet: a step in tone with a thin shadow line
        d, _ = _line_coords(rng, w, h)
        step = np.where(d > 0, rng.uniform(0.93, 1.07), 1.0).astype(np.float32)
        edge = 1.0 - rng.uniform(0.1, 0.25) * np.exp(-0.5 * (np.maximum(d, 0) / (0.3 * ppm + 0.5)) ** 2) * (d > 0)
        img *= (step * edge)[..., None]
    return img


def _rect_grid(w: int, h: int, pitch: tuple[float, float], size: tuple[float, float],
               origin: tuple[float, float], corner: float, angle: float = 0.0) -> np.ndarray:
    """Coverage (float32 0..1) of a grid of rounded rectangles (px; pitch, size along x' and y')."""
    x = np.arange(w, dtype=np.float32)[None, :] - origin[0]
    y = np.arange(h, dtype=np.float32)[:, None] - origin[1]
    c, s = np.cos(angle), np.sin(angle)
    u, v = x * c + y * s, -x * s + y * c
    du = np.abs((u % pitch[0]) - 0.5 * pitch[0]) - (0.5 * size[0] - corner)
    dv = np.abs((v % pitch[1]) - 0.5 * pitch[1]) - (0.5 * size[1] - corner)
    outside = np.hypot(np.maximum(du, 0), np.maximum(dv, 0)) + np.minimum(np.maximum(du, dv), 0) - corner
    return np.clip(0.5 - outside, 0.0, 1.0).astype(np.float32)


def crate_walls(rng: np.random.Generator, ppm: float) -> tuple[tuple[int, float], ...]:
    """Random crate walls in view: ``(side, depth_px)``, side 0..3 = left, right, top, bottom."""
    return tuple((side, float(rng.uniform(25, 60) * ppm)) for side in range(4) if rng.random() < 0.45)


def crate(rng: np.random.Generator, w: int, h: int, ppm: float,
          walls: tuple[tuple[int, float], ...] = ()) -> np.ndarray:
    """Floor of a blue or green-blue plastic crate: a patch of lighter holes, ``walls`` with slots."""
    g = rng.uniform(120, 170)
    colour = np.array([rng.uniform(0, 50), g, g * rng.uniform(1.15, 1.45)], np.float32)
    if rng.random() < 0.35:  # green-blue crates
        colour[1] *= rng.uniform(1.03, 1.12)
        colour[2] *= rng.uniform(0.85, 0.95)
    img = np.empty((h, w, 3), np.float32)
    img[:] = colour
    img *= (1.0 + 0.015 * _noise(rng, w, h, 1.5 * ppm))[..., None]
    # Holes: light from below shows through as pale, slightly bluish rectangles.
    pitch = (rng.uniform(16, 26) * ppm, rng.uniform(9, 14) * ppm)
    size = (pitch[0] * rng.uniform(0.55, 0.75), pitch[1] * rng.uniform(0.4, 0.6))
    holes = _rect_grid(w, h, pitch, size, (rng.uniform(0, w), rng.uniform(0, h)), 1.0 * ppm,
                       rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.01))
    x0 = rng.uniform(-0.3, 0.7) * w
    y0 = rng.uniform(-0.3, 0.7) * h
    x1, y1 = x0 + rng.uniform(0.3, 0.8) * w, y0 + rng.uniform(0.3, 0.8) * h
    patch = np.zeros((h, w), np.float32)
    patch[max(int(y0), 0):max(int(y1), 0), max(int(x0), 0):max(int(x1), 0)] = 1.0
    if rng.random() < 0.2:
        patch[:] = 1.0
    holes *= cv2.GaussianBlur(patch, (0, 0), 3.0 * ppm)
    below = colour * rng.uniform(0.3, 0.55) + np.float32(rng.uniform(110, 170))
    brightness = (0.75 + 0.35 * smooth_field(rng, w, h, 0.5, (3, 4)) - 0.35).astype(np.float32)
    holes *= np.clip(brightness, 0.2, 1.0)
    img = img * (1 - holes[..., None]) + below[None, None, :] * holes[..., None]
    # Walls: bands along some image edges, a darker ledge where they rise, slots that show what
    # stands outside the crate (wood, a wall, a floor).
    xx = np.arange(w, dtype=np.float32)[None, :]
    yy = np.arange(h, dtype=np.float32)[:, None]
    for side, depth in walls:
        dist = [xx, w - 1 - xx, yy, h - 1 - yy][side] + 0 * (xx + yy)
        band = np.clip((depth - dist) + 0.5, 0.0, 1.0)
        ledge = np.exp(-0.5 * ((dist - depth) / (2.0 * ppm)) ** 2)
        wall = colour * rng.uniform(0.75, 1.1)
        slots = _rect_grid(w, h, (rng.uniform(11, 16) * ppm, rng.uniform(15, 22) * ppm),
                           (rng.uniform(6, 9) * ppm, rng.uniform(10, 15) * ppm),
                           (rng.uniform(0, w), rng.uniform(0, h)), 1.5 * ppm,
                           0.0 if side < 2 else np.pi / 2)
        slots *= np.clip((depth - 3 * ppm - dist) / (2 * ppm), 0, 1) * (dist > 3 * ppm)
        outside = np.array(rng.choice([[196, 160, 118], [170, 130, 92], [205, 200, 190], [90, 85, 80]]),
                           np.float32) * rng.uniform(0.8, 1.1)
        outside_tex = 1.0 + 0.06 * _noise(rng, w, h, 3.0 * ppm)
        wall_img = wall * (1 - slots[..., None]) + outside * (outside_tex * slots)[..., None]
        img = img * (1 - band[..., None]) + wall_img * band[..., None]
        img *= (1.0 - 0.25 * ledge)[..., None]
    return img


def bench(rng: np.random.Generator, w: int, h: int, ppm: float) -> np.ndarray:
    """Wooden bench: planks with gaps, grain along them, a few knots; pine to walnut browns."""
    base = np.array(rng.choice([[196, 150, 102], [172, 122, 80], [150, 104, 70], [120, 86, 62]]),
                    np.float32) * rng.uniform(0.92, 1.08, 3).astype(np.float32)
    angle = rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03)
    x = np.arange(w, dtype=np.float32)[None, :]
    y = np.arange(h, dtype=np.float32)[:, None]
    c, s = np.cos(angle), np.sin(angle)
    u, v = x * c + y * s, -x * s + y * c                  # u along the grain, v across
    plank = rng.uniform(80, 160) * ppm
    v0 = rng.uniform(0, plank)
    k = np.floor((v - v0) / plank)
    frac = (v - v0) / plank - k
    n_planks = int(k.max() - k.min()) + 1
    tone = rng.uniform(0.85, 1.12, n_planks).astype(np.float32)[(k - k.min()).astype(int)]
    # Grain: growth rings cut lengthwise, as lines along u that drift slowly across v (stretched
    # noise, long along the grain), plus fine streaks.
    def along(cell_u: float, cell_v: float) -> np.ndarray:
        n_u, n_v = max(int(np.hypot(w, h) / cell_u) + 2, 2), max(int(np.hypot(w, h) / cell_v) + 2, 2)
        g = cv2.resize(rng.standard_normal((n_v, n_u)).astype(np.float32), (2 * n_u * 8, 2 * n_v * 8),
                       interpolation=cv2.INTER_CUBIC)
        diag = np.hypot(w, h)
        iu = np.clip((u + diag / 2) / (2 * diag) * g.shape[1], 0, g.shape[1] - 1).astype(np.int32)
        iv = np.clip((v + diag / 2) / (2 * diag) * g.shape[0], 0, g.shape[0] - 1).astype(np.int32)
        return g[iv, iu]

    ring_period = rng.uniform(2.5, 7.0) * ppm
    drift = along(rng.uniform(120, 300) * ppm, rng.uniform(25, 60) * ppm) * rng.uniform(3, 10) * ppm
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (v + drift + 13.0 * k * ppm) / ring_period)
    streaks = along(rng.uniform(20, 50) * ppm, 0.6 * ppm)
    grain = 1.0 - rng.uniform(0.06, 0.16) * rings**4 + 0.03 * streaks
    img = base[None, None, :] * (tone * grain)[..., None]
    # Knots: dark ellipses with rings bent round them.
    for _ in range(int(rng.integers(0, 4))):
        kc = np.array([rng.uniform(0, w), rng.uniform(0, h)], np.float32)
        ka, kb = rng.uniform(4, 12) * ppm, rng.uniform(3, 7) * ppm
        du, dv = (x - kc[0]) * c + (y - kc[1]) * s, -(x - kc[0]) * s + (y - kc[1]) * c
        rho = np.sqrt((du / ka) ** 2 + (dv / kb) ** 2)
        core = np.clip(1.4 - rho, 0, 1)
        halo = np.exp(-rho) * (0.5 + 0.5 * np.cos(2 * np.pi * rho * 2.5))
        img *= (1.0 - 0.5 * core - 0.12 * halo)[..., None]
        img[..., 2] *= (1.0 - 0.15 * core)
    # Gaps between planks: dark, a few mm wide, with soft edges.
    gap = rng.uniform(1.5, 5.0) * ppm / plank
    edge = np.minimum(frac, 1.0 - frac)
    img *= (1.0 - 0.75 * np.clip(1.0 - edge / gap, 0, 1) ** 2)[..., None]
    return img.astype(np.float32)


def surface(kind: str, rng: np.random.Generator, w: int, h: int, ppm: float,
            walls: tuple[tuple[int, float], ...] = ()) -> np.ndarray:
    """The background ``kind`` (one of :data:`BACKGROUNDS`), float32 RGB (h, w, 3) in 0..255.

    ``walls`` (crate only): see :func:`crate_walls`.
    """
    if kind == "belt":
        return belt(rng, w, h)
    if kind.endswith("_paper"):
        return paper(rng, w, h, ppm, kind.split("_")[0])
    if kind == "crate":
        return crate(rng, w, h, ppm, walls)
    if kind == "bench":
        return bench(rng, w, h, ppm)
    raise ValueError(f"unknown background {kind!r}; expected one of {', '.join(BACKGROUNDS)}")
