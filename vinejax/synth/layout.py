"""Truss layout in millimetres: where the peduncle runs, where pedicels branch, where tomatoes lie.

The layout is built in a local frame (the peduncle runs roughly along +x) and is pure geometry:
rendering and the pixel frame come later (:mod:`vinejax.synth.render`, :mod:`vinejax.synth.truss`).

A truss looks like the paper's data: a curved peduncle with a free (cut) end, junctions along it
where one pedicel (sometimes two) leaves towards a tomato's calyx; tomatoes alternate sides, touch
or slightly overlap their neighbours; optionally the peduncle ends in the last tomato's calyx (as in
the real image 003: five tomatoes, four junctions, one free end).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Tomato radius range, mm (the label radius; the visible outline may be slightly elliptical).
RADIUS_MM = (20.0, 38.0)


@dataclass
class Calyx:
    """Star of sepals on top of a tomato (top view).

    Attributes:
        center: ``(2,)`` mm, where the pedicel attaches.
        disc_mm: radius of the central disc, mm.
        angles: ``(S,)`` rad, direction of each sepal.
        lengths: ``(S,)`` mm.
        widths: ``(S,)`` mm, width at the base (tapers to a point).
        bends: ``(S,)`` rad, how much each sepal curls sideways along its length.
    """

    center: np.ndarray
    disc_mm: float
    angles: np.ndarray
    lengths: np.ndarray
    widths: np.ndarray
    bends: np.ndarray


@dataclass
class TrussLayout:
    """A truss in its local frame, millimetres.

    Attributes:
        peduncle: ``(K, 2)`` mm, ordered polyline from the free end; the junctions are vertices of it.
        peduncle_width: ``(K,)`` mm, stem width at each vertex.
        junction_index: ``(J,)`` int, indices into ``peduncle`` of the junctions, increasing.
        centers: ``(N, 2)`` mm tomato centres.
        radii: ``(N,)`` mm label radius ``(a + b) / 2`` of the visible outline.
        semi_axes: ``(N, 2)`` mm ellipse semi-axes ``(a, b)`` of the outline.
        tilt: ``(N,)`` rad, ellipse orientation.
        pedicels: one ``(M, 2)`` mm polyline per pedicel, from its junction to a calyx.
        pedicel_width: ``(P,)`` mm.
        pedicel_tomato: ``(P,)`` int, the tomato each pedicel carries.
        calyces: one :class:`Calyx` per tomato.
        terminal: True when the peduncle ends in the last tomato's calyx (that tomato has no pedicel).
    """

    peduncle: np.ndarray
    peduncle_width: np.ndarray
    junction_index: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    semi_axes: np.ndarray
    tilt: np.ndarray
    pedicels: list[np.ndarray] = field(default_factory=list)
    pedicel_width: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pedicel_tomato: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    calyces: list[Calyx] = field(default_factory=list)
    terminal: bool = False

    @property
    def junctions(self) -> np.ndarray:
        """``(J, 2)`` mm junction points, ordered along the peduncle."""
        return self.peduncle[self.junction_index]

    def all_points(self) -> np.ndarray:
        """``(P, 2)`` mm points bounding everything drawn (tomato outlines, stem, sepals)."""
        pts = [self.peduncle]
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([np.cos(ang), np.sin(ang)], 1)
        for c, ab in zip(self.centers, self.semi_axes):
            pts.append(c + ring * ab.max())
        pts.extend(self.pedicels)
        return np.concatenate(pts, 0)

    def transformed(self, scale: float, angle: float = 0.0,
                    offset: np.ndarray | tuple[float, float] = (0.0, 0.0)) -> "TrussLayout":
        """The truss scaled by ``scale``, rotated by ``angle`` (rad) about the origin, then shifted.

        With ``scale`` = px/mm this maps the local mm frame to image pixels (every length in px).
        """
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s], [s, c]])
        off = np.asarray(offset, float)

        def tf(p: np.ndarray) -> np.ndarray:
            return (np.asarray(p, float) * scale) @ rot.T + off

        cal = [Calyx(tf(k.center), k.disc_mm * scale, k.angles + angle, k.lengths * scale,
                     k.widths * scale, k.bends) for k in self.calyces]
        return TrussLayout(
            tf(self.peduncle), self.peduncle_width * scale, self.junction_index,
            tf(self.centers), self.radii * scale, self.semi_axes * scale, self.tilt + angle,
            [tf(p) for p in self.pedicels], self.pedicel_width * scale,
            self.pedicel_tomato, cal, self.terminal)


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, step_mm: float = 1.0) -> np.ndarray:
    """Quadratic Bézier from p0 (control p1) to p2, sampled about every ``step_mm``; ``(M, 2)``."""
    length = np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1)
    t = np.linspace(0.0, 1.0, max(3, int(np.ceil(length / step_mm)) + 1))[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _spine(rng: np.random.Generator, length: float, step: float = 0.25):
    """A smooth random curve of arc length ``length`` mm starting at the origin heading +x.

    Returns (s (S,), xy (S, 2), heading (S,)) sampled every ``step`` mm.
    """
    s = np.arange(0.0, length + step, step)
    s[-1] = length
    curvature = rng.uniform(-1.0, 1.0) / 400.0                # gentle overall bend, 1/mm
    amp = rng.uniform(0.0, 0.35)                               # wiggle amplitude, rad
    wavelength = rng.uniform(80.0, 220.0)
    phase = rng.uniform(0, 2 * np.pi)
    heading = curvature * (s - length / 2) + amp * np.sin(2 * np.pi * s / wavelength + phase)
    heading -= heading[0]
    d = np.stack([np.cos(heading), np.sin(heading)], 1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (d[1:] + d[:-1]) * np.diff(s)[:, None], 0)])
    return s, xy, heading


def _relax(centers: np.ndarray, radii: np.ndarray, anchors: np.ndarray, min_gap: np.ndarray,
           stem: np.ndarray, stem_clearance: np.ndarray, iterations: int = 80) -> np.ndarray:
    """Push tomatoes apart until neighbours at most touch-ish, while staying near their anchors.

    ``min_gap[i, j]`` is the smallest allowed centre distance as a fraction of ``r_i + r_j``;
    tomato ``i``'s centre (its calyx) also keeps ``stem_clearance[i]`` mm from the peduncle points
    ``stem`` (S, 2), so that its pedicel is visible (0 = no constraint, the terminal tomato).
    """
    c = centers.copy()
    n = len(c)
    for _ in range(iterations):
        c += 0.05 * (anchors - c)
        for i in range(n):
            for j in range(i + 1, n):
                d = c[j] - c[i]
                dist = float(np.hypot(*d))
                need = min_gap[i, j] * (radii[i] + radii[j])
                if dist < need:
                    u = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
                    push = 0.5 * (need - dist)
                    c[i] -= u * push
                    c[j] += u * push
        for i in np.nonzero(stem_clearance > 0)[0]:
            d = c[i] - stem
            dist = np.hypot(d[:, 0], d[:, 1])
            k = int(np.argmin(dist))
            if dist[k] < stem_clearance[i]:
                u = d[k] / dist[k] if dist[k] > 1e-9 else np.array([0.0, 1.0])
                c[i] = stem[k] + u * stem_clearance[i]
    return c


#: Smallest angle between a pedicel's first direction and the peduncle, rad.
MIN_BRANCH_ANGLE = np.radians(40.0)


def _clamp_branch_direction(direction: float, tangent: float) -> float:
    """``direction`` (rad) moved, if needed, to at least MIN_BRANCH_ANGLE from both peduncle directions."""
    rel = (direction - tangent + np.pi) % (2 * np.pi) - np.pi          # in (-pi, pi]
    side = 1.0 if rel >= 0 else -1.0
    mag = float(np.clip(abs(rel), MIN_BRANCH_ANGLE, np.pi - MIN_BRANCH_ANGLE))
    return tangent + side * mag


#: Centre distance of neighbours as a fraction of ``r_i + r_j``: loose trusses touch or nearly
#: touch; tight clusters are pressed together so that one fruit hides part of the next.
GAP_LOOSE = (0.96, 1.03)
GAP_TIGHT = (0.80, 0.92)


def random_layout(rng: np.random.Generator, n_tomatoes: int, tight: bool = False) -> TrussLayout:
    """Draw a random truss with ``n_tomatoes`` tomatoes (local frame, mm).

    ``tight``: a cluster pressed together (junctions closer, fruit nearer the stem and
    overlapping their neighbours in view); the same number of draws, so a seed keeps its stem.
    """
    pack = 0.75 if tight else 1.0
    n = int(n_tomatoes)
    r_mean = rng.uniform(22.0, 34.0)
    radii = np.clip(r_mean * rng.uniform(0.86, 1.12, n), *RADIUS_MM)
    terminal = n >= 2 and rng.random() < 0.5

    # Junction groups: usually one tomato per junction, sometimes two share one (as real trusses do).
    carried = n - 1 if terminal else n
    groups: list[list[int]] = []
    i = 0
    while i < carried:
        if i + 1 < carried and rng.random() < 0.18:
            groups.append([i, i + 1])
            i += 2
        else:
            groups.append([i])
            i += 1

    # Arc length of every junction along the peduncle.
    s_free = rng.uniform(18.0, 50.0)                           # free stub before the first junction
    s_junction = [s_free]
    for g_prev, g_next in zip(groups[:-1], groups[1:]):
        r_pair = radii[g_prev].mean() + radii[g_next].mean()
        s_junction.append(s_junction[-1] + rng.uniform(0.4, 0.65) * r_pair * pack)
    s_junction = np.array(s_junction)
    s_tail = (rng.uniform(1.0, 1.3) * radii[-1] if terminal else rng.uniform(8.0, 30.0))
    length = s_junction[-1] + s_tail
    s, xy, heading = _spine(rng, length)

    def at(sq: float) -> tuple[np.ndarray, np.ndarray]:
        k = min(int(round(sq / (s[1] - s[0]))), len(s) - 1)
        return xy[k], np.array([np.cos(heading[k]), np.sin(heading[k])])

    # Tomato anchors: beside the junction, sides alternating (shared junctions: opposite sides).
    anchors = np.zeros((n, 2))
    side = 1.0 if rng.random() < 0.5 else -1.0
    for k, g in enumerate(groups):
        p, t = at(s_junction[k])
        nrm = np.array([-t[1], t[0]])
        for m, ti in enumerate(g):
            sd = side if m == 0 else -side
            lateral = rng.uniform(0.6, 1.0) * radii[ti] * (0.85 if tight else 1.0)
            forward = rng.uniform(-0.25, 0.45) * radii[ti]
            anchors[ti] = p + sd * lateral * nrm + forward * t
        side = -side if len(g) == 1 or rng.random() < 0.5 else side
    if terminal:
        p, t = at(length)
        anchors[-1] = p
    gap = rng.uniform(*(GAP_TIGHT if tight else GAP_LOOSE), (n, n))
    clearance = rng.uniform(0.5, 0.6, n) * radii
    if terminal:
        clearance[-1] = 0.0
    centers = _relax(anchors, radii, anchors, np.minimum(gap, gap.T), xy[::4], clearance)

    # Peduncle polyline with the junctions as exact vertices, ~1 mm apart.
    s_grid = np.unique(np.concatenate([np.arange(0.0, length, 1.0), s_junction, [length]]))
    ped = np.stack([np.interp(s_grid, s, xy[:, 0]), np.interp(s_grid, s, xy[:, 1])], 1)
    j_index = np.searchsorted(s_grid, s_junction)
    if terminal:  # re-route the last piece so that it reaches the (relaxed) terminal calyx
        k0 = int(j_index[-1])
        p0 = ped[k0]
        _, t0 = at(s_junction[-1])
        target = centers[-1]
        p1 = p0 + t0 * 0.5 * np.linalg.norm(target - p0)
        ped = np.concatenate([ped[: k0 + 1], _bezier(p0, p1, target)[1:]])

    # Stem width varies smoothly along the peduncle; a little thicker at the cut end.
    w0 = rng.uniform(3.2, 6.0)
    u = np.linspace(0.0, 1.0, len(ped))
    width = w0 * (1.0 + 0.12 * np.sin(2 * np.pi * u * rng.uniform(1, 3) + rng.uniform(0, 6))
                  - 0.2 * u)
    width[: 4] *= 1.15

    # Pedicels: curved, from the junction to the calyx on top of the tomato. They leave the
    # peduncle at a clear angle (>= MIN_BRANCH_ANGLE), so the junction a labeller marks is where
    # the pedicel visibly parts from the peduncle, not further along.
    pedicels, pedicel_w, pedicel_t = [], [], []
    for k, g in enumerate(groups):
        p0 = ped[j_index[k]]
        tangent = ped[min(j_index[k] + 1, len(ped) - 1)] - ped[max(j_index[k] - 1, 0)]
        tangent /= np.linalg.norm(tangent)
        for ti in g:
            target = centers[ti] + rng.normal(0.0, 0.06, 2) * radii[ti]
            v = target - p0
            start = _clamp_branch_direction(
                np.arctan2(v[1], v[0]) + rng.uniform(-0.3, 0.3), np.arctan2(tangent[1], tangent[0]))
            ctrl = p0 + 0.5 * np.linalg.norm(v) * np.array([np.cos(start), np.sin(start)])
            pedicels.append(_bezier(p0, ctrl, target))
            pedicel_w.append(w0 * rng.uniform(0.7, 1.0))
            pedicel_t.append(ti)

    calyx_centers = [pedicels[pedicel_t.index(i)][-1] if i in pedicel_t else ped[-1]
                     for i in range(n)]
    calyces = []
    for i in range(n):
        n_sepals = int(rng.choice([5, 5, 6, 6, 7]))
        base = rng.uniform(0, 2 * np.pi)
        ang = base + 2 * np.pi * np.arange(n_sepals) / n_sepals + rng.normal(0, 0.18, n_sepals)
        calyces.append(Calyx(
            center=np.asarray(calyx_centers[i], float),
            disc_mm=rng.uniform(2.0, 3.5),
            angles=ang,
            lengths=radii[i] * rng.uniform(0.5, 0.9, n_sepals),
            widths=rng.uniform(2.0, 3.6, n_sepals),
            bends=rng.uniform(-0.8, 0.8, n_sepals),
        ))

    ecc = rng.uniform(0.0, 0.045, n)
    semi = np.stack([radii * (1 + ecc), radii * (1 - ecc)], 1)
    return TrussLayout(
        peduncle=ped, peduncle_width=width, junction_index=j_index.astype(int),
        centers=centers, radii=radii, semi_axes=semi, tilt=rng.uniform(0, np.pi, n),
        pedicels=pedicels, pedicel_width=np.array(pedicel_w), pedicel_tomato=np.array(pedicel_t, int),
        calyces=calyces, terminal=bool(terminal),
    )
