"""Soft score: gradients against finite differences, refinement beyond the 1 mm grid, and the
implicit-function sensitivity against the closed form of a straight stem."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vinejax.features import TrussFeatures
from vinejax.geometry import GripperParams, pack_features, plan_batch
from vinejax.geometry.candidates import evaluate_positions
from vinejax.geometry.soft import SoftParams, refine_and_report, refine_batch, soft_cost, soft_score, truss_at
from vinejax.geometry.toy import random_truss

G = GripperParams.default()


def _straight_truss(ppm=2.0):
    """Stem along x; junctions at 20, 80, 140 mm; two tomatoes far to the side (no constraint
    active), so the best grasp is the CoM's projection on the stem."""
    x = np.linspace(0, 160, 40)
    ped = np.stack([100 + x * ppm, np.full_like(x, 300.0)], 1)
    junctions = np.array([[100 + s * ppm, 300.0] for s in (20.0, 80.0, 140.0)])
    centers = np.array([[100 + 40 * ppm, 300 + 150 * ppm], [100 + 62 * ppm, 300 - 130 * ppm]])
    radii = np.array([25.0, 31.0]) * ppm
    return TrussFeatures(ppm, centers, radii, ped, junctions)


def test_soft_cost_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        feats = [random_truss(i) for i in range(4)]
        batch = pack_features(feats, dtype=np.float64)
        g = G
        cost = jax.jit(soft_cost)
        grad = jax.jit(jax.grad(soft_cost))
        score = jax.jit(lambda c, t: soft_score(dataclasses.replace(t, centers=c), g))
        score_grad = jax.jit(jax.grad(score))
        for i in range(4):
            t = truss_at(batch, i)
            first, last = float(t.junction_s[0]), float(jnp.max(jnp.where(t.junction_mask, t.junction_s, 0)))
            for s in np.linspace(first, last, 7)[1:-1]:
                s = s + 0.123   # off the polyline vertices
                gr = float(grad(jnp.float64(s), t, g))
                h = 1e-4
                fd = (float(cost(s + h, t, g)) - float(cost(s - h, t, g))) / (2 * h)
                assert abs(gr - fd) < 1e-4 * max(1.0, abs(fd))
            # gradient of the soft score w.r.t. tomato centres
            f = lambda c: score(c, t)  # noqa: E731
            gc = np.asarray(score_grad(t.centers, t))
            assert np.all(np.isfinite(gc))
            k = int(np.argmax(np.abs(gc[:, 0])))
            e = np.zeros(t.centers.shape)
            e[k, 0] = 1e-4
            fd = (float(f(t.centers + e)) - float(f(t.centers - e))) / 2e-4
            assert abs(gc[k, 0] - fd) < 1e-3 * max(1.0, abs(fd))


def test_refinement_reaches_the_continuous_optimum_and_sensitivity_matches_closed_form():
    f = _straight_truss()
    batch = pack_features([f])
    res = plan_batch(batch)
    assert bool(res.found[0])
    rep = refine_and_report(batch, 0, float(res.s[0]), steps=300)
    com = f.com
    s_true = (com[0] - 100.0) / f.px_per_mm                     # projection of the CoM, mm
    assert abs(rep["s_mm"] - s_true) < 0.05                      # better than the 1 mm grid
    assert rep["cost_end_mm"] <= rep["cost_start_mm"] + 1e-6
    np.testing.assert_allclose(rep["xy"], [com[0], 300.0], atol=0.05 * f.px_per_mm)
    w = f.radii ** 3
    tt = np.array([[1.0, 0.0], [0.0, 0.0]])                   # tangent (1, 0) outer product
    for n in range(2):
        expected_c = w[n] / w.sum() * tt
        np.testing.assert_allclose(rep["d_xy_d_centers"][n], expected_c, atol=2e-3)
        dcom_dr = 3 * f.radii[n] ** 2 * (f.centers[n] - com) / w.sum()
        np.testing.assert_allclose(rep["d_xy_d_radii"][n], tt @ dcom_dr, atol=2e-3)
    assert rep["sensitivity_ok"]
    np.testing.assert_allclose(rep["center_gain"], w / w.sum(), atol=2e-3)


def test_refined_grasps_stay_feasible_on_random_trusses():
    gp = G.with_(opening_mm=20.0, finger_depth_mm=4.0)
    g = gp
    batch = pack_features([random_truss(i) for i in range(16)])
    res = plan_batch(batch, gp)
    found = np.asarray(res.found)
    assert found.sum() >= 8
    s, hist = refine_batch(batch, g, res.s, 60, SoftParams())
    s, hist = np.asarray(s), np.asarray(hist)
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(hist))
    assert np.all(hist[found, -1] <= hist[found, 0] + 1e-4)
    e = jax.jit(evaluate_positions)(batch, g, jnp.asarray(s)[:, None])
    ok = np.asarray(e["caged"] & e["spaced"] & e["clear"])[:, 0]
    assert ok[found].mean() >= 0.9
