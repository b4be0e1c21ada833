"""Real-world image perturbations with the labels carried along: what a photo of a truss goes
through off the lab belt (another light, exposure, a phone's processing, focus, sensor noise,
resolution, framing).

Each perturbation maps an RGB uint8 image ``(H, W, 3)`` to a new one and gives the ``(2, 3)``
affine map of image points (px, ``x`` right, ``y`` down) from the old image to the new one, so
that tomato centres, junctions and peduncles are moved with the image and radii scaled by its
scale. Colour and noise perturbations keep the geometry (the identity map). Everything is
deterministic (noise from a fixed seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vinejax.errors import InputError

#: Linear-light channel gains (R, G, B) of light sources, relative to a daylight-balanced camera.
ILLUMINANTS = {"tungsten": (1.0, 0.72, 0.42), "daylight_cool": (0.78, 0.92, 1.0),
               "fluorescent_green": (0.86, 1.0, 0.80)}


@dataclass(frozen=True)
class Perturbed:
    """A perturbed image and the map of points into it.

    Attributes:
        image: RGB uint8 ``(H', W', 3)``.
        transform: ``(2, 3)`` affine map, old px -> new px.
    """

    image: np.ndarray
    transform: np.ndarray

    @property
    def scale(self) -> float:
        """Length scale of the map (new px per old px)."""
        return float(np.sqrt(abs(np.linalg.det(self.transform[:, :2]))))

    def points(self, pts: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points of the old image in the new one."""
        p = np.asarray(pts, float).reshape(-1, 2)
        return p @ self.transform[:, :2].T + self.transform[:, 2]


#: The ``(2, 3)`` map of a perturbation that keeps the geometry.
IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def same_geometry(image: np.ndarray) -> Perturbed:
    """A colour or noise perturbation's result: points stay where they are."""
    return Perturbed(image, IDENTITY)


def _to_linear(rgb: np.ndarray) -> np.ndarray:
    return (rgb.astype(np.float32) / 255.0) ** 2.2


def _from_linear(lin: np.ndarray) -> np.ndarray:
    return np.round(255.0 * np.clip(lin, 0.0, 1.0) ** (1 / 2.2)).astype(np.uint8)


def white_balance(rgb: np.ndarray, illuminant: str) -> np.ndarray:
    """The image as a camera balanced for daylight records it under ``illuminant`` (a key of
    :data:`ILLUMINANTS`): linear-light channel gains."""
    return _from_linear(_to_linear(rgb) * np.asarray(ILLUMINANTS[illuminant], np.float32))


def exposure(rgb: np.ndarray, ev: float) -> np.ndarray:
    """``ev`` stops more (or less) light, linear light, clipped at white."""
    return _from_linear(_to_linear(rgb) * np.float32(2.0 ** ev))


def gamma(rgb: np.ndarray, g: float) -> np.ndarray:
    """Tone curve ``(x / 255) ** g`` (a phone's contrast curve)."""
    lut = np.round(255.0 * (np.arange(256) / 255.0) ** g).astype(np.uint8)
    return cv2.LUT(rgb, lut)


def jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """Encoded and decoded as JPEG at ``quality`` (1..100; 4:2:0 chroma)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
    if out is None:
        raise InputError(f"JPEG round trip failed for an image of shape {rgb.shape}")
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)


def gaussian_blur(rgb: np.ndarray, sigma_px: float) -> np.ndarray:
    """Defocus: Gaussian blur of ``sigma_px``."""
    return cv2.GaussianBlur(rgb, (0, 0), sigma_px)


def motion_blur(rgb: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """Camera shake: a line kernel ``length_px`` long at ``angle_deg``."""
    n = max(3, int(round(length_px)) | 1)
    k = np.zeros((n, n), np.float32)
    c = n // 2
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    for t in np.linspace(-c, c, 4 * n):
        x, y = np.round(c + t * d).astype(int)
        k[y, x] = 1.0
    return cv2.filter2D(rgb, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def low_light(rgb: np.ndarray, ev: float = -1.5, read_noise: float = 4.0, shot: float = 0.6,
              seed: int = 0) -> np.ndarray:
    """A dim photo brightened by the camera: ``ev`` less light, photon (shot) noise of variance
    ``shot`` times the signal and ``read_noise`` (sensor DN) per channel, then gained back by
    ``-ev`` stops (the noise with it)."""
    rng = np.random.default_rng(seed)
    lin = _to_linear(rgb) * np.float32(2.0 ** ev) * 255.0
    noisy = lin + rng.standard_normal(lin.shape).astype(np.float32) * np.sqrt(shot * lin + read_noise ** 2)
    return _from_linear(noisy / 255.0 * np.float32(2.0 ** -ev))


def resize_long(rgb: np.ndarray, long_side: int) -> Perturbed:
    """Resized so that its longer side is ``long_side`` px (area filter down, cubic up)."""
    h, w = rgb.shape[:2]
    s = long_side / max(h, w)
    size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
    out = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
    sx, sy = size[0] / w, size[1] / h
    # Pixel centres: x_new + 0.5 = (x_old + 0.5) * s.
    return Perturbed(out, np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]]))


def crop(rgb: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> Perturbed:
    """The part ``[y0:y1, x0:x1]``."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if x1 - x0 < 64 or y1 - y0 < 64:
        raise InputError(f"crop {x0}:{x1} x {y0}:{y1} is too small")
    return Perturbed(np.ascontiguousarray(rgb[y0:y1, x0:x1]), np.array([[1.0, 0, -x0], [0, 1.0, -y0]]))


def rotate90(rgb: np.ndarray, k: int) -> Perturbed:
    """Rotated by ``k`` quarter turns counter-clockwise (as :func:`numpy.rot90`)."""
    h, w = rgb.shape[:2]
    k %= 4
    out = np.ascontiguousarray(np.rot90(rgb, k))
    m = {0: [[1, 0, 0], [0, 1, 0]], 1: [[0, 1, 0], [-1, 0, w - 1]],
         2: [[-1, 0, w - 1], [0, -1, h - 1]], 3: [[0, -1, h - 1], [1, 0, 0]]}[k]
    return Perturbed(out, np.array(m, float))


def rotate(rgb: np.ndarray, angle_deg: float) -> Perturbed:
    """Rotated by a small angle about the centre and cut to the largest centred rectangle of the
    same aspect that holds no pixel from outside the photo (no invented border)."""
    h, w = rgb.shape[:2]
    a = np.radians(angle_deg)
    c, s = abs(np.cos(a)), abs(np.sin(a))
    k = min(w / (w * c + h * s), h / (w * s + h * c))
    nw, nh = int(w * k) - 2, int(h * k) - 2
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, 1.0)
    m[:, 2] += [(nw - w) / 2, (nh - h) / 2]
    out = cv2.warpAffine(rgb, m, (nw, nh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return Perturbed(out, m)


def specular(rgb: np.ndarray, centers: np.ndarray, radii: np.ndarray, size: float = 0.22,
             strength: float = 0.95) -> np.ndarray:
    """A white highlight on each fruit (glossy skin under a small light): a Gaussian spot of
    sigma ``size`` times the radius, up-left of the centre, blended toward white."""
    h, w = rgb.shape[:2]
    out = rgb.astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for (cx, cy), r in zip(np.asarray(centers, float).reshape(-1, 2), np.asarray(radii, float).reshape(-1)):
        hx, hy, sg = cx - 0.35 * r, cy - 0.4 * r, max(size * r, 1.0)
        x0, x1 = int(max(0, hx - 4 * sg)), int(min(w, hx + 4 * sg + 1))
        y0, y1 = int(max(0, hy - 4 * sg)), int(min(h, hy + 4 * sg + 1))
        if x1 <= x0 or y1 <= y0:
            continue
        a = strength * np.exp(-((xx[y0:y1, x0:x1] - hx) ** 2 + (yy[y0:y1, x0:x1] - hy) ** 2) / (2 * sg * sg))
        out[y0:y1, x0:x1] += a[..., None] * (255.0 - out[y0:y1, x0:x1])
    return np.round(np.clip(out, 0, 255)).astype(np.uint8)
