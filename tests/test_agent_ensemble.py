"""Tests for rararl_jax.agent.ensemble against NumPy references."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax.agent import (
    action_values, bootstrap_mask, draw_heads, epsilon_greedy, head_mean, head_variance,
    risk_adjusted,
)
from rararl_jax.agent.ensemble import MAX_INVERSION_RATE, RISK_AVERSE, RISK_SEEKING, poisson_by_inversion, risk_probe

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]
RNG = np.random.default_rng(0)
Q = RNG.normal(size=(6, 10, 9)).astype(np.float32)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_mean_variance(tf):
    np.testing.assert_allclose(tf(head_mean)(Q), Q.mean(1), rtol=1e-5, atol=1e-6)
    ref = ((Q - Q.mean(1, keepdims=True)) ** 2).sum(1) / 10  # eq. 5, 1/k
    np.testing.assert_allclose(tf(head_variance)(Q), ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_risk_adjusted_signs(tf):
    q, var = Q[:, 0], Q.var(1)
    lam = jnp.float32(0.1)
    np.testing.assert_allclose(tf(lambda a, b, l: risk_adjusted(a, b, l, -1.0))(q, var, lam), q - 0.1 * var, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(tf(lambda a, b, l: risk_adjusted(a, b, l, 1.0))(q, var, lam), q + 0.1 * var, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_action_values_train_and_test(tf, sign):
    idx = RNG.integers(0, 10, size=6).astype(np.int32)
    lam = 0.3
    var = Q.var(1)
    train = tf(lambda q, i, l: action_values(q, i, l, sign, False))(Q, idx, lam)
    np.testing.assert_allclose(train, Q[np.arange(6), idx] + sign * lam * var, rtol=1e-5, atol=1e-5)
    test = tf(lambda q, i, l: action_values(q, i, l, sign, True))(Q, idx, lam)
    np.testing.assert_allclose(test, Q.mean(1) + sign * lam * var, rtol=1e-5, atol=1e-5)
    traced = tf(lambda q, i, l, u: action_values(q, i, l, sign, u))(Q, idx, lam, jnp.bool_(True))
    np.testing.assert_allclose(traced, test, rtol=1e-6)
    assert train.shape == (6, 9)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_draw_heads(tf):
    h = tf(functools.partial(draw_heads, batch=4000, k=10))(jax.random.key(0))
    assert h.shape == (4000,) and h.dtype == jnp.int32
    counts = np.bincount(np.asarray(h), minlength=10)
    assert counts.min() > 300 and counts.max() < 500 and len(counts) == 10
    assert not np.array_equal(h, draw_heads(jax.random.key(1), 4000, 10))


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_epsilon_greedy(tf):
    vals = jnp.asarray(RNG.normal(size=(5000, 9)).astype(np.float32))
    greedy = np.argmax(np.asarray(vals), 1)
    f = tf(epsilon_greedy)
    a0 = f(jax.random.key(0), vals, 0.0)
    assert a0.dtype == jnp.int32 and np.array_equal(a0, greedy)
    a1 = np.asarray(f(jax.random.key(1), vals, 1.0))
    assert np.abs(np.bincount(a1, minlength=9) / 5000 - 1 / 9).max() < 0.03
    a3 = np.asarray(f(jax.random.key(2), vals, 0.3))
    # non-greedy fraction = eps * (1 - 1/A)
    assert np.mean(a3 != greedy) == pytest.approx(0.3 * 8 / 9, abs=0.03)
    per_env = np.asarray(f(jax.random.key(3), vals[:2], jnp.array([0.0, 0.0])))
    assert np.array_equal(per_env, greedy[:2])


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("rate,hpu", [(1.0, 5), (0.03, 5), (2.5, 10)])
def test_bootstrap_mask_statistics(tf, rate, hpu):
    k, batch, draws = 10, 32, 400
    f = tf(jax.vmap(lambda key, r: bootstrap_mask(key, batch, k, r, hpu), in_axes=(0, None)))
    m = np.asarray(f(jax.random.split(jax.random.key(0), draws), jnp.float32(rate)))
    assert m.shape == (draws, batch, k) and m.dtype == np.float32
    assert np.all(m == np.round(m)) and m.min() >= 0
    if rate >= 1.0:
        # the trained subset: heads with any nonzero count (exact with high prob.)
        active = (m > 0).any(1).sum(-1)
        assert np.all(active == hpu)
    # subset is the same for the whole batch; statistics over active heads only
    keep_probe = np.asarray(jax.vmap(lambda key: bootstrap_mask(key, batch, k, 50.0, hpu))(
        jax.random.split(jax.random.key(0), draws)))
    subset = (keep_probe > 0).any(1)  # same keys -> same subsets at rate 50
    assert np.all(subset.sum(-1) == hpu)
    assert np.all(((keep_probe > 0) == subset[:, None, :]))
    vals = m.transpose(0, 2, 1)[np.broadcast_to(subset[:, :, None], (draws, k, batch))]
    assert vals.mean() == pytest.approx(rate, rel=0.05, abs=0.003)
    assert vals.var() == pytest.approx(rate, rel=0.08, abs=0.003)
    assert np.all(m.transpose(0, 2, 1)[~subset] == 0)
    # every head gets picked across draws
    assert np.all(subset.mean(0) > 0.3 * hpu / k)


def test_mask_and_epsilon_deterministic_per_key():
    m0 = bootstrap_mask(jax.random.key(5), 8, 10, 1.0, 5)
    np.testing.assert_array_equal(m0, bootstrap_mask(jax.random.key(5), 8, 10, 1.0, 5))
    assert not np.array_equal(m0, bootstrap_mask(jax.random.key(6), 8, 10, 1.0, 5))
    v = jnp.zeros((64, 9))
    np.testing.assert_array_equal(epsilon_greedy(jax.random.key(1), v, 0.5), epsilon_greedy(jax.random.key(1), v, 0.5))


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("rate", [0.03, 1.0, 2.5, 8.0])
def test_poisson_by_inversion_matches_the_poisson_pmf(tf, rate):
    n = 200_000
    got = np.asarray(tf(lambda k, r: poisson_by_inversion(k, r, (n,)))(jax.random.key(1), jnp.float32(rate)))
    assert got.dtype == np.float32 and np.all(got == np.round(got)) and got.min() >= 0
    kmax = int(rate + 6 * np.sqrt(rate) + 3)
    pmf = np.array([math.exp(-rate) * rate ** j / math.factorial(j) for j in range(kmax)])
    freq = np.bincount(got.astype(int), minlength=kmax)[:kmax] / n
    tol = 4.5 * np.sqrt(pmf * (1 - pmf) / n) + 1e-5  # 4.5 binomial standard errors per count
    assert np.all(np.abs(freq - pmf) <= tol), (freq, pmf)
    assert got.mean() == pytest.approx(rate, rel=0.02, abs=2e-3)


def test_bootstrap_mask_above_the_inversion_rate_uses_jax_poisson():
    m = np.asarray(jax.jit(lambda k: bootstrap_mask(k, 256, 10, 50.0, 10))(jax.random.key(0)))
    assert m.mean() == pytest.approx(50.0, rel=0.02) and m.var() == pytest.approx(50.0, rel=0.15)
    assert MAX_INVERSION_RATE < 50.0


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_risk_probe_on_a_hand_built_q(tf):
    # two envs, three actions; values Q and variances Var worked out by hand
    q = jnp.array([[1.00, 0.90, 0.00], [2.0, 0.0, 1.5]], jnp.float32)
    var = jnp.array([[1.00, 0.00, 0.00], [0.0, 0.0, 10.0]], jnp.float32)
    actions = jnp.array([0, 2], jnp.int32)
    averse = tf(lambda q, v, a: risk_probe(q, v, 0.2, RISK_AVERSE, a))(q, var, actions)
    # env 0: Q - 0.2 Var = [0.8, 0.9, 0]: the term flips the choice 0 -> 1; env 1: [2, 0, -0.5]: no flip
    np.testing.assert_allclose(averse.term, [0.2, 2.0], rtol=1e-6)
    np.testing.assert_allclose(averse.gap, [0.1, 0.5], rtol=1e-5)
    np.testing.assert_array_equal(averse.flip, [1.0, 0.0])
    np.testing.assert_allclose(averse.var, [1.0, 10.0])
    seeking = tf(lambda q, v, a: risk_probe(q, v, 0.2, RISK_SEEKING, a))(q, var, actions)
    # Q + 0.2 Var = [1.2, 0.9, 0] and [2, 0, 3.5]: env 1 flips 0 -> 2
    np.testing.assert_array_equal(seeking.flip, [0.0, 1.0])
    zero = tf(lambda q, v, a: risk_probe(q, v, 0.0, RISK_AVERSE, a))(q, var, actions)
    np.testing.assert_array_equal(zero.flip, [0.0, 0.0])
    np.testing.assert_array_equal(zero.term, [0.0, 0.0])
    for leaf in averse:
        assert leaf.dtype == jnp.float32 and leaf.shape == (2,)
