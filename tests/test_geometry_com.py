"""Centre of mass: the r³-weighted mean, order-invariant, moves with the truss (hypothesis)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_grasp import reference_com

from vinejax.geometry.com import center_of_mass

N_PAD = 16


def _trusses():
    n = st.integers(1, N_PAD)
    return n.flatmap(lambda k: st.tuples(
        st.lists(st.tuples(st.floats(0, 1280), st.floats(0, 720)), min_size=k, max_size=k),
        st.lists(st.floats(5, 120), min_size=k, max_size=k)))


def _pad(centers, radii):
    c = np.zeros((N_PAD, 2), np.float32)
    r = np.zeros(N_PAD, np.float32)
    m = np.zeros(N_PAD, bool)
    c[: len(radii)], r[: len(radii)], m[: len(radii)] = centers, radii, True
    return jnp.asarray(c), jnp.asarray(r), jnp.asarray(m)


@settings(max_examples=60, deadline=None)
@given(_trusses())
def test_com_is_r_cubed_weighted_mean(truss):
    centers, radii = np.array(truss[0], float), np.array(truss[1], float)
    com, valid = center_of_mass(*_pad(centers, radii))
    w = radii ** 3
    expected = (w[:, None] * centers).sum(0) / w.sum()
    assert bool(valid)
    np.testing.assert_allclose(np.asarray(com), expected, atol=2e-3)
    np.testing.assert_allclose(reference_com(centers, radii), expected, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(_trusses(), st.randoms(use_true_random=False))
def test_com_ignores_order_and_padding_values(truss, rnd):
    centers, radii = np.array(truss[0], float), np.array(truss[1], float)
    perm = list(range(len(radii)))
    rnd.shuffle(perm)
    a, _ = center_of_mass(*_pad(centers, radii))
    c, r, m = _pad(centers[perm], radii[perm])
    # Garbage in the padded slots must not matter.
    c = jnp.where(m[:, None], c, 1e4)
    r = jnp.where(m, r, 77.0)
    b, _ = center_of_mass(c, r, m)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-3)


@settings(max_examples=40, deadline=None)
@given(_trusses(), st.floats(-np.pi, np.pi), st.floats(-300, 300), st.floats(-300, 300))
def test_com_moves_with_the_truss(truss, theta, tx, ty):
    centers, radii = np.array(truss[0], float), np.array(truss[1], float)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    t = np.array([tx, ty])
    com, _ = center_of_mass(*_pad(centers, radii))
    moved, _ = center_of_mass(*_pad(centers @ rot.T + t, radii))
    np.testing.assert_allclose(np.asarray(moved), rot @ np.asarray(com, float) + t, atol=5e-3)


def test_com_batched_and_empty():
    c = jnp.asarray(np.random.default_rng(0).uniform(0, 500, (3, 4, 2)), jnp.float32)
    r = jnp.ones((3, 4)) * jnp.array([[1.0], [2.0], [3.0]])
    m = jnp.array([[True, True, False, False], [False] * 4, [True] * 4])
    com, valid = center_of_mass(c, r, m)
    assert np.asarray(valid).tolist() == [True, False, True]
    np.testing.assert_allclose(np.asarray(com[0]), np.asarray(c[0, :2]).mean(0), rtol=1e-5)
    assert np.all(np.asarray(com[1]) == 0) and np.all(np.isfinite(np.asarray(com)))
