"""Render truss layouts (already in pixels) as a top-down camera image.

Layers, back to front: the surface (:mod:`vinejax.synth.surfaces`: the lab's blue belt, paper,
a crate floor, a bench), soft and contact shadows
of the truss, tomatoes (Lambertian sphere shading, rim darkening, specular highlights, slightly
elliptical outlines), the stem's own shadow, the stem (peduncle, pedicels, calyx sepals; stem
always lies above the tomatoes, as a truss resting on a belt does), then the camera: uneven
illumination and vignetting (and, for the non-lab lights, gradients, falloff, under-exposure and
white-balance shifts), Gaussian blur, sensor noise and a JPEG round trip.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.synth.layout import Calyx, TrussLayout
from vinejax.synth.surfaces import smooth_field as _smooth_field
from vinejax.synth.surfaces import surface

_SHIFT = 4                      # OpenCV drawing sub-pixel bits
_ONE = float(1 << _SHIFT)


@dataclass
class Rendered:
    """Result of :func:`render`: ``image`` RGB uint8 (H, W, 3) and bool (H, W) class masks."""

    image: np.ndarray
    stem_mask: np.ndarray
    tomato_mask: np.ndarray


#: Light kinds :func:`render` knows: ``even`` is the lab's diffuse light; ``uneven`` adds a gain
#: gradient of up to ±30 % across the image, stronger vignetting and an oblique light with longer
#: shadows; ``corner`` lets the light fall off toward one corner; ``dim`` under-exposes (more
#: noise). Every kind but ``even`` also shifts the white balance.
LIGHTS = ("even", "uneven", "corner", "dim")
#: Colour palettes: ``lab`` (red tomatoes, green stems, as in the lab set) or ``varied`` (red to
#: under-ripe orange tomatoes, green to olive-brown stems).
PALETTES = ("lab", "varied")


@dataclass
class Look:
    """How a scene looks beyond the truss geometry.

    Attributes:
        background: a kind of :data:`vinejax.synth.surfaces.BACKGROUNDS`.
        light: one of :data:`LIGHTS`.
        palette: one of :data:`PALETTES`.
        px_per_mm: image scale, px/mm (texture sizes of the background).
        walls: crate walls as ``(side, depth_px)``, side 0..3 = left, right, top, bottom.
        rng: draws everything the lab look (belt, even, lab) does not use, so that the lab look
            stays the same image for the same seed; None for the lab look.
    """

    background: str = "belt"
    light: str = "even"
    palette: str = "lab"
    px_per_mm: float = 1.7
    walls: tuple[tuple[int, float], ...] = ()
    rng: np.random.Generator | None = None

    @property
    def is_lab(self) -> bool:
        return self.background == "belt" and self.light == "even" and self.palette == "lab"


def _fixed(p: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(p, float) * _ONE).astype(np.int32)


def _draw_tube(canvas: np.ndarray, line: np.ndarray, widths: np.ndarray) -> None:
    """Draw a stem piece of varying width (px) as overlapping anti-aliased discs."""
    for p, w in zip(_fixed(line), widths):
        cv2.circle(canvas, (int(p[0]), int(p[1])), int(round(0.5 * w * _ONE)), 255, -1,
                   cv2.LINE_AA, _SHIFT)


def _draw_calyx(canvas: np.ndarray, calyx: Calyx) -> None:
    """Draw the sepal star (tapered, curled polygons) and the central disc."""
    t = np.linspace(0.0, 1.0, 9)
    for ang, length, wb, bend in zip(calyx.angles, calyx.lengths, calyx.widths, calyx.bends):
        heading = ang + bend * t
        step = np.stack([np.cos(heading), np.sin(heading)], 1) * (length / (len(t) - 1))
        centre = calyx.center + np.concatenate([[[0.0, 0.0]], np.cumsum(step[1:], 0)])
        normal = np.stack([-np.sin(heading), np.cos(heading)], 1)
        half = 0.5 * wb * (1.0 - t) ** 1.1 + 0.35
        poly = np.concatenate([centre + normal * half[:, None], (centre - normal * half[:, None])[::-1]])
        cv2.fillPoly(canvas, [_fixed(poly)], 255, cv2.LINE_AA, _SHIFT)
    c = _fixed(calyx.center)
    cv2.circle(canvas, (int(c[0]), int(c[1])), int(round(calyx.disc_mm * _ONE)), 255, -1,
               cv2.LINE_AA, _SHIFT)


def _blur(a: np.ndarray, sigma: float, down: int = 1) -> np.ndarray:
    """Gaussian blur; large kernels run on a ``down``-times smaller copy (same result, cheaper)."""
    if down > 1:
        h, w = a.shape[:2]
        small = cv2.resize(a, (w // down, h // down), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), sigma / down)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(a, (0, 0), sigma)


def _shift(a: np.ndarray, dx: float, dy: float) -> np.ndarray:
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(a, m, (a.shape[1], a.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _tomato(img: np.ndarray, cover: np.ndarray, centre: np.ndarray, semi: np.ndarray, tilt: float,
            base: np.ndarray, light: np.ndarray, highlights: list[tuple[np.ndarray, float, float]]) -> None:
    """Composite one shaded tomato into ``img`` (in place) and record its coverage in ``cover``."""
    h, w = cover.shape
    a, b = float(semi[0]), float(semi[1])
    r = 0.5 * (a + b)
    x0, x1 = max(int(centre[0] - a - 3), 0), min(int(centre[0] + a + 4), w)
    y0, y1 = max(int(centre[1] - a - 3), 0), min(int(centre[1] + a + 4), h)
    if x1 <= x0 or y1 <= y0:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    dx, dy = xx - np.float32(centre[0]), yy - np.float32(centre[1])
    c, s = np.cos(tilt), np.sin(tilt)
    u = (dx * c + dy * s) / a
    v = (-dx * s + dy * c) / b
    rho = np.sqrt(u * u + v * v)
    alpha = np.clip((1.0 - rho) * r + 0.5, 0.0, 1.0)
    # Sphere normal: radial direction, |n_xy| = rho so the rim is where the normal turns sideways.
    q = np.maximum(np.hypot(dx, dy), 1e-6)
    rr = np.minimum(rho, 1.0)
    nx, ny = dx / q * rr, dy / q * rr
    nz = np.sqrt(np.maximum(1.0 - rr * rr, 0.0))
    diffuse = np.clip(nx * light[0] + ny * light[1] + nz * light[2], 0.0, 1.0)
    shade = (0.3 + 0.7 * diffuse**0.8) * (1.0 - 0.25 * rr**4)
    colour = base[None, None, :] * shade[..., None]
    for direction, strength, width in highlights:
        half = direction + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half)
        ndoth = nx * half[0] + ny * half[1] + nz * half[2]
        colour += (strength * np.exp(-(1.0 - ndoth) / width))[..., None] * np.array(
            [255.0, 232.0, 222.0], np.float32)
    patch = img[y0:y1, x0:x1]
    patch[:] = patch * (1.0 - alpha[..., None]) + colour * alpha[..., None]
    cover[y0:y1, x0:x1] = np.maximum(cover[y0:y1, x0:x1], alpha)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _draw_truss(img: np.ndarray, lay: TrussLayout, rng: np.random.Generator, look: Look
                ) -> tuple[np.ndarray, np.ndarray]:
    """Draw shadows, tomatoes and stem of ``lay`` (px, frame of ``img``) into ``img`` in place.

    Returns the stem and tomato coverages, float32 (h, w) in 0..1.
    """
    h, w = img.shape[:2]
    r_mean = float(np.mean(lay.radii))

    # Light mostly from above, a little off-axis; the same for every tomato of the image.
    light = _unit(np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), 1.0]))
    xr = look.rng
    if look.light != "even" and xr is not None:  # a window or lamp to one side: longer shadows
        light = _unit(np.array([*(light[:2] * xr.uniform(1.5, 3.0)), 1.0]))
    highlights = []
    for k in range(int(rng.integers(2, 5))):  # one broad reflection, a few sharp glints
        d = _unit(np.array([*(light[:2] + rng.normal(0, 0.3, 2)), 1.0]))
        if k == 0:
            highlights.append((d, rng.uniform(0.12, 0.35), rng.uniform(0.01, 0.03)))
        else:
            highlights.append((d, rng.uniform(0.25, 0.7), rng.uniform(0.002, 0.008)))
    if xr is not None:  # glossier fruit under a lamp or a phone's flash-like light
        gloss = xr.uniform(1.0, 1.8)
        highlights = [(d, strength * gloss, width) for d, strength, width in highlights]

    # Truss silhouette first, for the shadows it casts on the belt.
    sil = np.zeros((h, w), np.uint8)
    for c, ab, t in zip(lay.centers, lay.semi_axes, lay.tilt):
        cc = _fixed(c)
        axes = (int(round(ab[0] * _ONE)), int(round(ab[1] * _ONE)))
        cv2.ellipse(sil, (int(cc[0]), int(cc[1])), axes, float(np.degrees(t)), 0, 360, 255, -1,
                    cv2.LINE_AA, _SHIFT)
    silf = sil.astype(np.float32) / 255.0
    off = -light[:2] / max(light[2], 1e-3) * rng.uniform(0.15, 0.35) * r_mean
    soft = _blur(_shift(silf, off[0], off[1]), rng.uniform(0.2, 0.35) * r_mean, down=4)
    contact = _blur(silf, 0.04 * r_mean + 1.0)
    shadow = (1.0 - rng.uniform(0.2, 0.45) * soft) * (1.0 - rng.uniform(0.25, 0.5) * contact)
    if xr is None:
        img *= shadow[..., None]
    else:  # in the shade only the sky's or the room's cooler light is left: shadows turn bluish
        tint = np.array([1.0, xr.uniform(0.94, 1.0), xr.uniform(0.75, 0.92)], np.float32)
        dark = np.clip((1.0 - shadow) * xr.uniform(1.0, 1.4), 0.0, 0.85)
        img *= 1.0 - dark[..., None] * tint

    # Tomatoes, in random stacking order.
    ripeness = None
    if look.palette == "varied" and xr is not None:
        ripeness = 0.0 if xr.random() < 0.45 else float(xr.uniform(0.1, 0.9))
    cover = np.zeros((h, w), np.float32)
    for i in rng.permutation(len(lay.radii)):
        base = np.array([rng.uniform(140, 190), rng.uniform(26, 52), rng.uniform(14, 30)], np.float32)
        if ripeness is not None and xr is not None:  # toward orange: under-ripe fruit, or a redder/yellower variety
            orange = np.array([xr.uniform(200, 232), xr.uniform(92, 140), xr.uniform(20, 45)], np.float32)
            m = float(np.clip(ripeness + xr.normal(0, 0.12), 0.0, 1.0))
            base = (1 - m) * base + m * orange
        _tomato(img, cover, lay.centers[i], lay.semi_axes[i], float(lay.tilt[i]), base, light,
                highlights)

    # Stem: peduncle and pedicels, then the calyx stars.
    tube = np.zeros((h, w), np.uint8)
    thick = 1.0 if xr is None else xr.uniform(1.0, 1.4)   # thicker stems of other varieties
    _draw_tube(tube, lay.peduncle, lay.peduncle_width * thick)
    for line, pw in zip(lay.pedicels, lay.pedicel_width):
        u = np.linspace(0.0, 1.0, len(line))
        knuckle = rng.uniform(0.35, 0.6)   # the pedicel's joint (abscission zone): a slight swelling
        taper = pw * (1.0 + (rng.uniform(0.8, 1.1) - 1.0) * u
                      + rng.uniform(0.15, 0.35) * np.exp(-0.5 * ((u - knuckle) / 0.05) ** 2))
        _draw_tube(tube, line, taper * thick)
    star = np.zeros((h, w), np.uint8)
    for cal in lay.calyces:
        _draw_calyx(star, cal)
    a_tube = tube.astype(np.float32) / 255.0
    a_star = star.astype(np.float32) / 255.0
    a_stem = np.maximum(a_tube, a_star)

    stem_shadow = _blur(_shift(a_stem, *(-light[:2] / light[2] * rng.uniform(2.0, 6.0))), 2.0)
    img *= (1.0 - rng.uniform(0.2, 0.4) * stem_shadow)[..., None]

    red = rng.uniform(42, 70)
    green = np.array([red, red + rng.uniform(18, 38), red * rng.uniform(0.55, 0.85)], np.float32)
    if look.palette == "varied" and xr is not None:  # green to olive-brown (older, drier stems)
        r_olive = xr.uniform(88, 122)
        olive = np.array([r_olive, r_olive * xr.uniform(0.82, 0.98), r_olive * xr.uniform(0.42, 0.6)],
                         np.float32)
        m = 0.0 if xr.random() < 0.4 else xr.uniform(0.2, 1.0)
        green = (1 - m) * green + m * olive
    sepal = green * np.array([rng.uniform(1.05, 1.3), rng.uniform(1.1, 1.35), rng.uniform(0.8, 1.1)],
                             np.float32)
    binary = (a_stem > 0.5).astype(np.uint8)
    depth = cv2.distanceTransform(binary, cv2.DIST_L2, 3)
    half_w = 0.5 * float(np.median(lay.peduncle_width))
    roundness = 0.72 + 0.4 * np.clip(depth / max(half_w, 1.0), 0.0, 1.0)
    mix = (a_star / np.maximum(a_tube + a_star, 1e-6))[..., None]
    stem_rgb = (green * (1.0 - mix) + sepal * mix) * roundness[..., None]
    img[:] = img * (1.0 - a_stem[..., None]) + stem_rgb * a_stem[..., None]
    return a_stem, cover


def render(layouts: TrussLayout | list[TrussLayout], width: int, height: int, rng: np.random.Generator,
           look: Look | None = None) -> Rendered:
    """Draw the trusses ``layouts`` (lengths in px, image frame) on ``look``'s background.

    Trusses may reach past the image border (they are cut there). Returns a width × height RGB
    image with the union of the trusses' class masks.
    """
    look = look or Look()
    lays = [layouts] if isinstance(layouts, TrussLayout) else list(layouts)
    w, h = int(width), int(height)
    img = _background(look, rng, w, h)
    a_stem = np.zeros((h, w), np.float32)
    cover = np.zeros((h, w), np.float32)
    for lay in lays:
        # Each truss and its shadows are drawn in a window around it (the rest is background).
        pad = 1.6 * float(np.max(lay.radii)) + 12.0
        pts = lay.all_points()
        x0, y0 = (min(max(int(np.floor(v - pad)), 0), lim) for v, lim in zip(pts.min(0), (w, h)))
        x1 = int(max(min(np.ceil(pts[:, 0].max() + pad), w), x0))
        y1 = int(max(min(np.ceil(pts[:, 1].max() + pad), h), y0))
        if x1 - x0 < 2 or y1 - y0 < 2:
            continue
        a_roi, c_roi = _draw_truss(img[y0:y1, x0:x1], lay.transformed(1.0, 0.0, (-x0, -y0)), rng, look)
        # A later truss covers an earlier one where they overlap.
        cover[y0:y1, x0:x1] = np.maximum(cover[y0:y1, x0:x1] * (1 - a_roi), c_roi)
        a_stem[y0:y1, x0:x1] = np.maximum(a_stem[y0:y1, x0:x1] * (1 - c_roi), a_roi)

    stem_mask = a_stem > 0.5
    tomato_mask = (cover > 0.5) & ~stem_mask
    return Rendered(_camera(img, rng, look), stem_mask, tomato_mask)


def _background(look: Look, rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """The surface under the truss; the lab belt draws from ``rng``, the others from ``look.rng``."""
    if look.background == "belt" or look.rng is None:
        return surface("belt", rng, w, h, look.px_per_mm)
    return surface(look.background, look.rng, w, h, look.px_per_mm, walls=look.walls)


def render_empty(width: int, height: int, rng: np.random.Generator, look: Look | None = None) -> np.ndarray:
    """The background alone through the same camera model: RGB uint8 (height, width, 3)."""
    look = look or Look()
    return _camera(_background(look, rng, int(width), int(height)), rng, look)


def render_belt(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """An empty belt through the same camera model: RGB uint8 (height, width, 3)."""
    return render_empty(width, height, rng)


def _light_gain(look: Look, w: int, h: int) -> np.ndarray:
    """Extra illumination of the non-even lights, float32 (h, w): gradients, falloff, exposure."""
    xr = look.rng
    if xr is None:
        raise ValueError("a non-even light draws from look.rng")
    xx = (np.arange(w, dtype=np.float32)[None, :] - w / 2) / (max(w, h) / 2)
    yy = (np.arange(h, dtype=np.float32)[:, None] - h / 2) / (max(w, h) / 2)
    if look.light == "uneven":
        ang = xr.uniform(0, 2 * np.pi)
        amp = xr.uniform(0.1, 0.3)              # ±amp from the image centre to its far edge
        ramp = (xx * np.cos(ang) + yy * np.sin(ang)) / max(abs(np.cos(ang)) * w, abs(np.sin(ang)) * h) * max(w, h)
        gain = 1.0 + amp * np.clip(ramp, -1, 1)
        cx, cy = xr.uniform(-0.3, 0.3, 2)
        r2 = (xx - cx) ** 2 + (yy - cy) ** 2
        gain = gain * (1.0 - xr.uniform(0.05, 0.2) * r2 / r2.max())   # vignetting, on top of the ramp
    elif look.light == "corner":
        corner = np.array([xr.choice([-1.0, 1.0]) * w, xr.choice([-1.0, 1.0]) * h]) / max(w, h)
        d = np.hypot(xx - corner[0], yy - corner[1]) / np.hypot(*(2 * corner))
        amp = xr.uniform(0.15, 0.3)              # +amp at the lit corner .. -amp at the far one
        gain = 1.0 + amp - 2 * amp * np.clip(d, 0, 1) ** 1.5
    elif look.light == "dim":
        gain = np.full((h, w), xr.uniform(0.5, 0.75), np.float32) * _smooth_field(xr, w, h, 0.08)
    else:
        raise ValueError(f"unknown light {look.light!r}; expected one of {', '.join(LIGHTS)}")
    return gain.astype(np.float32)


def _camera(img: np.ndarray, rng: np.random.Generator, look: Look | None = None) -> np.ndarray:
    """Uneven light and vignetting, optics blur, sensor noise, JPEG: float RGB → uint8 RGB.

    The lab look draws only from ``rng``; other lights add their gain and a white-balance shift,
    and draw blur, noise and JPEG quality from wider ranges (phones sharpen and compress more).
    """
    h, w = img.shape[:2]
    look = look or Look()
    xr = look.rng
    if look.light != "even" and xr is not None:
        img *= _light_gain(look, w, h)[..., None]
        warm, tint = xr.normal(0, 0.05), xr.normal(0, 0.015)    # warm lamp .. cool daylight
        wb = np.exp(np.array([warm, tint, -warm])).astype(np.float32)
        img *= (wb / wb.mean())[None, None, :]
    xx = np.arange(w, dtype=np.float32)[None, :]
    yy = np.arange(h, dtype=np.float32)[:, None]
    cx, cy = w * rng.uniform(0.4, 0.6), h * rng.uniform(0.4, 0.6)
    vignette = 1.0 - rng.uniform(0.04, 0.18) * 0.5 * (((xx - cx) / (w / 2)) ** 2 + ((yy - cy) / (h / 2)) ** 2)
    img *= (vignette * _smooth_field(rng, w, h, rng.uniform(0.02, 0.06)))[..., None]
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 0.9))
    noise_sigma = np.float32(rng.uniform(1.0, 3.5))
    if look.light == "dim" and xr is not None:
        noise_sigma *= np.float32(xr.uniform(1.5, 2.5))
    if xr is not None and not look.is_lab and xr.random() < 0.3:  # a little more defocus or motion
        img = cv2.GaussianBlur(img, (0, 0), xr.uniform(0.6, 1.6))
    img += rng.standard_normal(img.shape, dtype=np.float32) * noise_sigma
    rgb = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    _, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, _jpeg_quality(rng, look)])
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _jpeg_quality(rng: np.random.Generator, look: Look) -> int:
    q = int(rng.integers(72, 96))
    if look.rng is not None and not look.is_lab:
        q = int(np.clip(q - look.rng.integers(0, 25), 50, 95))
    return q
