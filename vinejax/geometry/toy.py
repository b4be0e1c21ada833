"""Random truss *features* (no image) for tests and benchmarks of the grasp core.

A gently curved peduncle with junctions every 12-35 mm, a pedicel from each junction to a tomato
on alternating sides, random scale (1.3-2.2 px/mm), rotation and position. For image-level ground
truth use :mod:`vinejax.synth`.
"""

from __future__ import annotations

import numpy as np

from vinejax.features import TrussFeatures


def random_truss(seed: int | np.random.Generator, *, n_tomatoes: int | None = None,
                 px_per_mm: float | None = None) -> TrussFeatures:
    """One random truss, deterministic per seed; pixels of a 1280x720 image."""
    rng = np.random.default_rng(seed)
    n = int(n_tomatoes if n_tomatoes is not None else rng.integers(3, 11))
    ppm = float(px_per_mm if px_per_mm is not None else rng.uniform(1.3, 2.2))
    gaps_mm = rng.uniform(12.0, 35.0, size=n - 1) if n > 1 else np.zeros(0)
    lead, tail = rng.uniform(15.0, 45.0, size=2)
    s_j = lead + np.concatenate([[0.0], np.cumsum(gaps_mm)])          # junction arc lengths, mm
    total = s_j[-1] + tail
    curvature = rng.uniform(-1.0, 1.0) / 150.0                          # 1/mm, radius >= 150 mm
    s = np.linspace(0.0, total, 200)
    heading = curvature * (s - total / 2)
    ds = np.diff(s, prepend=0.0)
    path = np.stack([np.cumsum(np.cos(heading) * ds), np.cumsum(np.sin(heading) * ds)], axis=1)
    def at(sv):
        return np.stack([np.interp(sv, s, path[:, 0]), np.interp(sv, s, path[:, 1])], axis=-1)
    junctions = at(s_j)
    h = curvature * (s_j - total / 2)
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    side = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * (1 if rng.random() < 0.5 else -1)
    radii_mm = rng.uniform(15.0, 30.0, size=n)
    pedicel_mm = rng.uniform(3.0, 15.0, size=n)
    along = rng.uniform(-8.0, 8.0, size=n)
    tangent = np.stack([np.cos(h), np.sin(h)], axis=1)
    centers = (junctions + normal * (side * (radii_mm + pedicel_mm))[:, None]
               + tangent * along[:, None])
    branches = []
    for i in range(n):
        tip = centers[i] - (centers[i] - junctions[i]) * (radii_mm[i] / np.linalg.norm(centers[i] - junctions[i]))
        branches.append(np.linspace(junctions[i], tip, 6))
    # Random rotation and placement, then to pixels.
    th = rng.uniform(-np.pi, np.pi)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    mid = path.mean(0)
    offset = np.array([640.0, 360.0]) + rng.uniform(-80, 80, size=2)
    tf = lambda q: ((np.asarray(q) - mid) @ rot.T) * ppm + offset  # noqa: E731
    return TrussFeatures(
        px_per_mm=ppm, centers=tf(centers), radii=radii_mm * ppm, peduncle=tf(path),
        junctions=tf(junctions), ends=tf(path[[0, -1]]), branches=[tf(b) for b in branches],
        image_size=(1280, 720))
