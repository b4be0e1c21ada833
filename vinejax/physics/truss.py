"""A truss as MuJoCo bodies, from features in pixels (the synthetic truth or detected ones).

    body = truss_body(features, setup)        # TrussBody: 3D geometry in the base frame, metres
    xml = body.mjcf()                         # one free-floating tree of bodies

Geometry (base frame, m): each tomato a sphere resting on the table (centre ``table + R``) seen at
its image centre; the peduncle a chain of capsules resting on the tomatoes it crosses (else on the
table), sampled every ``segment_m`` with the junctions as sample points; each pedicel two capsules
from its junction to its calyx on the top of its tomato. Image points are lifted along their
viewing ray to the height they have in 3D, so the scene looks exactly as the image shows it.

Mechanics: tomatoes of fruit density, stems of plant-tissue density; every stem joint is a ball
joint whose stiffness is the bending stiffness ``E·I / l`` of a round stem of its diameter; the
tomatoes hang rigidly on their pedicel's last capsule. The whole truss is one tree with a free
root (the peduncle's first capsule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vinejax.camera_model import CameraSetup
from vinejax.errors import InputError
from vinejax.features import TrussFeatures
from vinejax.physics.arm import FRUIT, STEM, contact_attrs


@dataclass(frozen=True)
class TrussMaterial:
    """Mechanical parameters of a truss (SI units).

    Attributes:
        fruit_density: tomato density, kg/m³ (about that of water).
        stem_density: stem density, kg/m³.
        stem_modulus_pa: Young's modulus of the stems (an estimate at the stiff end of green
            stems, 1 GPa: a truss lifted by its peduncle comes up in one piece, sagging).
        peduncle_diameter_m / pedicel_diameter_m: stem diameters.
        segment_m: capsule length of the peduncle chain.
        fruit_friction / stem_friction: sliding friction coefficients (tomato skin, stem).
        fruit_rolling_m: rolling friction of a tomato on the table, m (a truss does not roll freely).
        damping_ratio: bending-joint damping as a share of ``stiffness * 0.01 s``.
        joint_armature: rotational inertia added to every stem joint, kg·m² (keeps the light,
            stiff capsule chain stable at a 2 ms step; small against a tomato's inertia).
    """

    fruit_density: float = 1000.0
    stem_density: float = 1000.0
    stem_modulus_pa: float = 1.0e9
    peduncle_diameter_m: float = 0.004
    pedicel_diameter_m: float = 0.003
    segment_m: float = 0.015
    fruit_friction: float = 0.8
    stem_friction: float = 0.8
    fruit_rolling_m: float = 0.002
    damping_ratio: float = 1.0
    joint_armature: float = 2e-6

    def bending_stiffness(self, diameter_m: float, length_m: float) -> float:
        """Joint stiffness ``E·I / l`` of a round stem, N·m/rad."""
        inertia = math.pi * diameter_m ** 4 / 64.0
        return self.stem_modulus_pa * inertia / max(length_m, 1e-4)


@dataclass
class TrussBody:
    """One truss in 3D, base frame (m).

    Attributes:
        centers: ``(N, 3)`` tomato centres; ``radii`` ``(N,)``.
        peduncle: ``(K, 3)`` peduncle samples from its first end; ``junction_index`` ``(J,)``
            indices of the junction samples.
        pedicels: ``(3, 3)`` per pedicel (junction, middle, calyx); ``pedicel_junction`` the
            peduncle sample each starts at; ``pedicel_tomato`` the tomato it carries (-1: none).
        loose: tomatoes no pedicel carries, fixed to the nearest peduncle capsule instead.
        material: the mechanics used by :meth:`mjcf`.
    """

    centers: np.ndarray
    radii: np.ndarray
    peduncle: np.ndarray
    junction_index: np.ndarray
    pedicels: list[np.ndarray]
    pedicel_junction: list[int]
    pedicel_tomato: list[int]
    loose: dict[int, int] = field(default_factory=dict)
    material: TrussMaterial = field(default_factory=TrussMaterial)
    prefix: str = "truss"

    # -- names ------------------------------------------------------------------------------
    def tomato_geom(self, i: int) -> str:
        return f"{self.prefix}/tomato{i}"

    def peduncle_geom(self, k: int) -> str:
        return f"{self.prefix}/ped{k}"

    def pedicel_geom(self, i: int, j: int) -> str:
        return f"{self.prefix}/pedicel{i}_{j}"

    @property
    def tomato_geoms(self) -> list[str]:
        return [self.tomato_geom(i) for i in range(len(self.radii))]

    @property
    def stem_geoms(self) -> list[str]:
        ped = [self.peduncle_geom(k) for k in range(len(self.peduncle) - 1)]
        return ped + [self.pedicel_geom(i, j) for i in range(len(self.pedicels)) for j in range(2)]

    @property
    def root_body(self) -> str:
        return f"{self.prefix}/ped0"

    @property
    def mass_kg(self) -> float:
        """Mass of the tomatoes (the stems add a few grams)."""
        return float(np.sum(4 / 3 * math.pi * self.radii ** 3) * self.material.fruit_density)

    # -- MJCF -------------------------------------------------------------------------------
    def mjcf(self) -> str:
        """The truss as one ``<body>`` tree with a free joint, world-aligned frames."""
        mat = self.material
        K = len(self.peduncle)
        if K < 2:
            raise InputError("truss body: the peduncle needs at least two points")
        r_ped, r_pdc = mat.peduncle_diameter_m / 2, mat.pedicel_diameter_m / 2
        by_junction: dict[int, list[int]] = {}
        for i, k in enumerate(self.pedicel_junction):
            by_junction.setdefault(min(k, K - 2), []).append(i)
        loose_at: dict[int, list[int]] = {}
        for t, k in self.loose.items():
            loose_at.setdefault(min(k, K - 2), []).append(t)

        def f(v: Any) -> str:
            return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(v))

        def joint(name: str, diameter: float, length: float) -> str:
            k = mat.bending_stiffness(diameter, length)
            return (f'<joint name="{name}" type="ball" stiffness="{k:.6g}" '
                    f'damping="{mat.damping_ratio * k * 0.01:.6g}" armature="{mat.joint_armature:.6g}"/>')

        stem = (f'{contact_attrs(STEM)} condim="4" friction="{mat.stem_friction} 0.002 0.0001" '
                f'density="{mat.stem_density}" rgba="0.25 0.5 0.15 1"')
        fruit = (f'{contact_attrs(FRUIT)} condim="6" friction="{mat.fruit_friction} 0.005 {mat.fruit_rolling_m}" '
                 f'density="{mat.fruit_density}" rgba="0.85 0.12 0.08 1"')

        def tomato(t: int, origin: np.ndarray) -> str:
            return (f'<geom name="{self.tomato_geom(t)}" type="sphere" size="{self.radii[t]:.6g}" '
                    f'pos="{f(self.centers[t] - origin)}" {fruit}/>')

        def pedicel(i: int, parent_origin: np.ndarray) -> str:
            p = self.pedicels[i]
            t = self.pedicel_tomato[i]
            l0, l1 = float(np.linalg.norm(p[1] - p[0])), float(np.linalg.norm(p[2] - p[1]))
            inner = (f'<body name="{self.prefix}/pedicel{i}_1" pos="{f(p[1] - p[0])}">'
                     + joint(f"{self.prefix}/pedicel{i}_1", mat.pedicel_diameter_m, l1)
                     + f'<geom name="{self.pedicel_geom(i, 1)}" type="capsule" size="{r_pdc:.6g}" '
                       f'fromto="0 0 0 {f(p[2] - p[1])}" {stem}/>'
                     + (tomato(t, p[1]) if t >= 0 else "") + "</body>")
            return (f'<body name="{self.prefix}/pedicel{i}_0" pos="{f(p[0] - parent_origin)}">'
                    + joint(f"{self.prefix}/pedicel{i}_0", mat.pedicel_diameter_m, l0)
                    + f'<geom name="{self.pedicel_geom(i, 0)}" type="capsule" size="{r_pdc:.6g}" '
                      f'fromto="0 0 0 {f(p[1] - p[0])}" {stem}/>' + inner + "</body>")

        def segment(k: int) -> str:
            a, b = self.peduncle[k], self.peduncle[k + 1]
            pos = a if k == 0 else a - self.peduncle[k - 1]
            head = f'<body name="{self.prefix}/ped{k}" pos="{f(pos)}">'
            j = (f'<freejoint name="{self.prefix}/free"/>' if k == 0
                 else joint(f"{self.prefix}/ped{k}", mat.peduncle_diameter_m,
                            float(np.linalg.norm(a - self.peduncle[k - 1]))))
            g = (f'<geom name="{self.peduncle_geom(k)}" type="capsule" size="{r_ped:.6g}" '
                 f'fromto="0 0 0 {f(b - a)}" {stem}/>')
            kids = [pedicel(i, a) for i in by_junction.get(k, [])]
            kids += [tomato(t, a) for t in loose_at.get(k, [])]
            if k + 1 < K - 1:
                kids.append(segment(k + 1))
            return head + j + g + "".join(kids) + "</body>"

        return segment(0)


# -- from features ------------------------------------------------------------------------------
def pixel_points(setup: CameraSetup, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Base-frame points ``(M, 3)`` where the viewing rays of pixels ``xy (M, 2)`` meet ``z (M,)``."""
    pts, t = setup.pixel_to_plane_depth(np.asarray(xy, float), np.asarray(z, float))
    if not np.all(np.isfinite(t)):
        raise InputError("truss body: a truss point is not in front of the camera")
    return pts


def _surface_top(xy: np.ndarray, centers: np.ndarray, radii: np.ndarray, floor: float) -> np.ndarray:
    """Height ``(M,)`` of the highest tomato surface above each base-frame ``xy (M, 2)`` (else ``floor``)."""
    if len(radii) == 0:
        return np.full(len(xy), floor)
    d2 = ((xy[:, None, :] - centers[None, :, :2]) ** 2).sum(-1)
    h = np.where(d2 < radii ** 2, centers[:, 2] + np.sqrt(np.maximum(radii ** 2 - d2, 0.0)), -np.inf)
    return np.maximum(h.max(1), floor)


def _bridged(support: np.ndarray, floor: float, s: np.ndarray | None = None) -> np.ndarray:
    """Heights ``(K,)`` of a stiff stem along its samples (arc length ``s``, default the index)
    given the tomato ``support`` under each (``-inf`` where none): the upper hull of the
    supports, so it lies on the highest points and spans straight across between them, level
    beyond the outermost ones; never below ``floor``."""
    k = np.arange(len(support), dtype=float) if s is None else np.asarray(s, float)
    ok = np.flatnonzero(np.isfinite(support))
    if ok.size == 0:
        return np.full(len(support), floor)
    hull: list[int] = []
    for i in ok:  # monotone-chain upper hull of (k, support)
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (k[b] - k[a]) * (support[i] - support[a]) - (support[b] - support[a]) * (k[i] - k[a])
            if cross >= 0:
                hull.pop()
            else:
                break
        hull.append(int(i))
    return np.maximum(np.interp(k, k[hull], support[hull]), floor)


def _resample(poly: np.ndarray, marks: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ~``step`` (same units as ``poly``) along a polyline keeping the vertices
    ``marks`` as samples; returns ``(points, sample index of each mark)``."""
    cuts = sorted(set([0, len(poly) - 1] + [int(m) for m in marks]))
    out, idx = [poly[0]], {0: 0}
    for a, b in zip(cuts[:-1], cuts[1:]):
        piece = poly[a:b + 1]
        seg = np.linalg.norm(np.diff(piece, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(1, int(round(s[-1] / step)))
        for u in np.linspace(0, s[-1], n + 1)[1:]:
            out.append(np.array([np.interp(u, s, piece[:, 0]), np.interp(u, s, piece[:, 1])]))
        idx[b] = len(out) - 1
    return np.asarray(out), np.array([idx[int(m)] for m in marks], int)


def truss_body(features: TrussFeatures, setup: CameraSetup, *, table_height_m: float | None = None,
               material: TrussMaterial | None = None, prefix: str = "truss") -> TrussBody:
    """3D truss geometry from image features (see the module docstring).

    Args:
        features: tomatoes, peduncle (with its junctions as vertices, or near them), branches
            (pedicels from a junction to a calyx), in pixels; ``px_per_mm`` is the scale.
        setup: the camera set-up the pixels belong to.
        table_height_m: table height in the base frame (default the set-up's ``table_height_m``).
        material: mechanics (default :class:`TrussMaterial`).

    Raises:
        InputError: no peduncle, or a point not in front of the camera.
    """
    mat = material if material is not None else TrussMaterial()
    table = setup.table_height_m if table_height_m is None else float(table_height_m)
    ppm = float(features.px_per_mm)
    ped_px = np.asarray(features.peduncle, float).reshape(-1, 2)
    if len(ped_px) < 2 or not ppm > 0:
        raise InputError("truss body: needs a peduncle of at least two points and px_per_mm > 0")
    radii = np.asarray(features.radii, float).reshape(-1) / ppm / 1000.0
    c_px = np.asarray(features.centers, float).reshape(-1, 2)
    centers = pixel_points(setup, c_px, table + radii) if len(radii) else np.zeros((0, 3))

    def lift_to(xy_px: np.ndarray, height_fn) -> np.ndarray:
        """Points on the viewing rays at the height ``height_fn(xy)`` they have there (2 passes)."""
        z = np.full(len(xy_px), table + 0.04)
        for _ in range(3):
            p = pixel_points(setup, xy_px, z)
            z = height_fn(p[:, :2])
        return pixel_points(setup, xy_px, z)

    r_ped = mat.peduncle_diameter_m / 2
    # junctions as vertices of the polyline: snap each to its nearest vertex
    junc_px = np.asarray(features.junctions, float).reshape(-1, 2)
    marks = np.array([int(np.argmin(((ped_px - j) ** 2).sum(1))) for j in junc_px], int)
    step_px = mat.segment_m * 1000.0 * ppm
    samples_px, junction_index = _resample(ped_px, marks, step_px)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(samples_px, axis=0), axis=1))])
    peduncle = lift_to(samples_px, lambda xy: _bridged(_surface_top(xy, centers, radii, -np.inf),
                                                       table, arc) + r_ped + 5e-4)

    pedicels, p_junc, p_tom = [], [], []
    carried: set[int] = set()
    for b in features.branches:
        b = np.asarray(b, float).reshape(-1, 2)
        if len(b) < 2:
            continue
        # the end on the peduncle is the junction; the other end is the calyx
        d_first = np.min(((samples_px - b[0]) ** 2).sum(1))
        d_last = np.min(((samples_px - b[-1]) ** 2).sum(1))
        if d_last < d_first:
            b = b[::-1]
        k = int(np.argmin(((samples_px - b[0]) ** 2).sum(1)))
        t = -1
        if len(radii):
            dt = np.sqrt(((c_px - b[-1]) ** 2).sum(1)) / np.maximum(np.asarray(features.radii, float), 1e-9)
            cand = int(np.argmin(dt))
            if dt[cand] < 1.0 and cand not in carried:
                t = cand
                carried.add(t)
        mid_px = b[len(b) // 2] if len(b) > 2 else 0.5 * (b[0] + b[-1])
        calyx = lift_to(b[-1:], lambda xy: _surface_top(xy, centers, radii, table) + mat.pedicel_diameter_m / 2)[0]
        start = peduncle[k]
        mid_z = 0.5 * (start[2] + calyx[2])
        mid = lift_to(mid_px[None], lambda xy, z=mid_z: np.maximum(
            np.full(len(xy), z), _surface_top(xy, centers, radii, table) + 5e-4))[0]
        pedicels.append(np.stack([start, mid, calyx]))
        p_junc.append(k)
        p_tom.append(t)
    loose = {}
    for t in range(len(radii)):
        if t not in carried:
            d = np.linalg.norm(peduncle[:-1, :2] - centers[t, :2], axis=1)
            loose[t] = int(np.argmin(d))
    return TrussBody(centers, radii, peduncle, junction_index, pedicels, p_junc, p_tom, loose, mat, prefix)


__all__ = ["TrussBody", "TrussMaterial", "pixel_points", "truss_body"]
