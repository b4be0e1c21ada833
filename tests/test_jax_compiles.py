"""The compile counter the no-recompile tests rely on sees compilations, and only those."""

import jax
import jax.numpy as jnp
import pytest
from jax_compiles import assert_no_recompile, count_compiles


def test_counts_a_new_shape_and_not_a_cached_one():
    f = jax.jit(lambda x: x * 3.0 + 1.0)
    with count_compiles() as seen:
        f(jnp.ones(5)).block_until_ready()
    assert len(seen) >= 1
    with assert_no_recompile("the same shape"):
        f(jnp.zeros(5)).block_until_ready()
    with pytest.raises(AssertionError, match="compilation"), assert_no_recompile("a new shape"):
        f(jnp.ones(6)).block_until_ready()
