"""Tests for rararl_jax._batching.cond_any: a lax.cond that stays a branch under vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax._batching import cond_any

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]


def _counting():
    """(true_fn, false_fn, calls): true_fn records every time it really runs (a debug callback)."""
    calls = []

    def true_fn(x, y):
        jax.debug.callback(lambda v: calls.append(np.asarray(v).size), x)
        return x * 2.0 + y[0], jnp.sum(y)

    def false_fn(x, y):
        return x, jnp.full((), -1.0, jnp.float32)

    return true_fn, false_fn, calls


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_unbatched_is_lax_cond(tf):
    t, f, _ = _counting()
    y = jnp.arange(3.0)
    for p in (True, False):
        got = tf(lambda p, x, y: cond_any(p, t, f, x, y))(p, jnp.float32(1.5), y)
        want = jax.lax.cond(p, t, f, jnp.float32(1.5), y)
        jax.tree.map(np.testing.assert_array_equal, got, want)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_vmapped_selects_per_element_and_skips_when_no_element_needs_it(tf):
    t, f, calls = _counting()
    fn = tf(jax.vmap(lambda p, x, y: cond_any(p, t, f, x, y)))
    x, y = jnp.arange(4.0), jnp.ones((4, 3))
    out, s = jax.block_until_ready(fn(jnp.array([True, False, True, False]), x, y))
    np.testing.assert_array_equal(out, [1.0, 1.0, 5.0, 3.0])
    np.testing.assert_array_equal(s, [3.0, -1.0, 3.0, -1.0])
    assert calls  # true_fn ran (for every element, then selected)
    calls.clear()
    out, s = jax.block_until_ready(fn(jnp.zeros(4, bool), x, y))
    np.testing.assert_array_equal(out, x)
    np.testing.assert_array_equal(s, -np.ones(4))
    assert not calls  # no element needed true_fn: it did not run


def test_unbatched_operands_nested_vmap_and_scan():
    t, f, calls = _counting()
    y = jnp.ones(3)
    nested = jax.jit(jax.vmap(jax.vmap(lambda p, x: cond_any(p, t, f, x, y))))  # y unbatched
    out, s = nested(jnp.array([[True, False], [False, False]]), jnp.arange(4.0).reshape(2, 2))
    np.testing.assert_array_equal(out, [[1.0, 1.0], [2.0, 3.0]])
    np.testing.assert_array_equal(s, [[3.0, -1.0], [-1.0, -1.0]])

    def body(c, p):
        c, s = cond_any(p, t, f, c, jnp.ones(3))
        return c, s

    scan = jax.jit(jax.vmap(lambda ps: jax.lax.scan(body, jnp.float32(1.0), ps)))
    c, s = scan(jnp.array([[True, False, True], [False, False, False]]))
    np.testing.assert_array_equal(c, [7.0, 1.0])
    np.testing.assert_array_equal(s, [[3.0, -1.0, 3.0], [-1.0, -1.0, -1.0]])
