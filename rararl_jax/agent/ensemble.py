"""Ensemble statistics, risk-adjusted values, action selection, bootstrap masks.

Paper Sec. IV: the ensemble of k Q-heads estimates the variance of the
value (eq:valuevar, with 1/k); the protagonist acts on ``Q - lambda_P Var`` (eq:computeq1,
risk-averse), the adversary on ``Q + lambda_A Var`` (eq:computeq2, risk-seeking).
In training ``Q`` is the head drawn for the current episode, at test time the
head mean. All functions are pure and jittable; ``lam``, ``epsilon`` and
``rate`` may be traced (sweepable), ``k`` and ``heads_per_update`` are static.

Arrays ``q`` are ``[batch, head, action]`` as returned by
:class:`rararl_jax.agent.network.EnsembleQNetwork`.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rararl_jax._batching import cond_any

#: ``sign`` for :func:`risk_adjusted`: protagonist (risk-averse, eq:computeq1).
RISK_AVERSE = -1.0
#: ``sign`` for :func:`risk_adjusted`: adversary (risk-seeking, eq:computeq2).
RISK_SEEKING = 1.0


def head_mean(q: jax.Array) -> jax.Array:
    """Mean over heads, ``Q~(s, a) = 1/k sum_i Q^i(s, a)`` (Sec. IV-B).

    Args:
      q: float [B, k, A].

    Returns:
      float [B, A].
    """
    chex.assert_rank(q, 3)
    return jnp.mean(q, axis=1)


def head_variance(q: jax.Array) -> jax.Array:
    """Variance over heads with 1/k normalisation (eq:valuevar).

    Args:
      q: float [B, k, A].

    Returns:
      float [B, A]: ``1/k sum_i (Q^i - Q~)^2``.
    """
    chex.assert_rank(q, 3)
    return jnp.var(q, axis=1)


def risk_adjusted(
    q: jax.Array, var: jax.Array, lam: jax.Array | float, sign: float
) -> jax.Array:
    """Risk-adjusted values ``Q + sign * lam * Var`` (eq:computeq1 and eq:computeq2).

    Args:
      q: float [B, A] values of the acting head (or the head mean).
      var: float [B, A] head variance (:func:`head_variance`).
      lam: scalar (traced ok) risk coefficient, 0.1 in the risk variants.
      sign: -1 for the risk-averse protagonist (eq:computeq1), +1 for the
        risk-seeking adversary (eq:computeq2).

    Returns:
      float [B, A].
    """
    chex.assert_equal_shape([q, var])
    return q + sign * lam * var


def action_values(
    q_all: jax.Array,
    head_idx: jax.Array,
    lam: jax.Array | float,
    sign: float,
    use_mean: bool | jax.Array,
) -> jax.Array:
    """Values an agent acts greedily on (eq:computeq1 and eq:computeq2 with Sec. IV-B's head choice).

    Training (``use_mean=False``): ``Q`` is the episode's drawn head
    ``q_all[b, head_idx[b]]``; testing (``use_mean=True``): the head mean.
    The variance is always over all k heads.

    Args:
      q_all: float [B, k, A].
      head_idx: int [B], each env's head for this episode.
      lam: scalar risk coefficient (traced ok).
      sign: -1 protagonist, +1 adversary.
      use_mean: Python bool (static) or traced bool scalar.

    Returns:
      float [B, A].
    """
    q, var = acting_values(q_all, head_idx, use_mean)
    return risk_adjusted(q, var, lam, sign)


def acting_values(q_all: jax.Array, head_idx: jax.Array, use_mean: bool | jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(Q, Var)`` of :func:`action_values` before the risk term: the drawn head's (or the head
    mean's) values [B, A] and the variance over all k heads [B, A] (eq:valuevar)."""
    chex.assert_rank([q_all, head_idx], [3, 1])
    var = head_variance(q_all)
    mean = head_mean(q_all)
    drawn = jnp.take_along_axis(q_all, head_idx[:, None, None].astype(jnp.int32), axis=1)[:, 0]
    if isinstance(use_mean, bool):
        q = mean if use_mean else drawn
    else:
        q = jnp.where(use_mean, mean, drawn)
    return q, var


class RiskProbe(NamedTuple):
    """What the risk term did to one batch of greedy choices, per env [B] (float32).

    Attributes:
      term: ``lam * Var_k Q(s, a)`` of the chosen action ``a`` (the risk term's size).
      gap: the best minus the second-best acting value without the risk term (the
        drawn head's in training, the head mean at test time): how far the term
        would have to move a value to change the choice.
      flip: 1.0 where the risk term changed the greedy choice (argmax of
        ``Q + sign lam Var`` != argmax of ``Q``), else 0.0.
      var: ``Var_k Q(s, a)`` of the chosen action (eq:valuevar).
    """

    term: jax.Array
    gap: jax.Array
    flip: jax.Array
    var: jax.Array

    @classmethod
    def nan(cls, batch: int) -> RiskProbe:
        """A probe of an actor without an ensemble (random, scripted): NaN everywhere."""
        x = jnp.full((batch,), jnp.nan, jnp.float32)
        return cls(x, x, x, x)


def risk_probe(q: jax.Array, var: jax.Array, lam: jax.Array | float, sign: float,
               actions: jax.Array) -> RiskProbe:
    """The risk diagnostics of one batch of choices (issue 28): term, action gap, flip, variance.

    Args:
      q: float [B, A] the acting values without the risk term (drawn head or head mean).
      var: float [B, A] the head variance (:func:`head_variance`).
      lam: scalar risk coefficient (traced ok).
      sign: -1 protagonist (eq:computeq1), +1 adversary (eq:computeq2).
      actions: int [B] the actions chosen (greedy or exploring).

    Returns:
      :class:`RiskProbe` with leaves [B] float32.
    """
    chex.assert_equal_shape([q, var])
    chex.assert_rank(actions, 1)
    chosen_var = jnp.take_along_axis(var, actions[:, None].astype(jnp.int32), axis=1)[:, 0]
    top2 = jax.lax.top_k(q, 2)[0]  # [B, 2], best first
    plain = jnp.argmax(q, axis=-1)
    adjusted = jnp.argmax(risk_adjusted(q, var, lam, sign), axis=-1)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return RiskProbe(f32(lam * chosen_var), f32(top2[:, 0] - top2[:, 1]), f32(plain != adjusted), f32(chosen_var))


def draw_heads(key: jax.Array, batch: int, k: int) -> jax.Array:
    """Uniform head index per env (redrawn at each episode start, Alg. 1).

    Args:
      key: typed PRNG key.
      batch: number of envs B (static).
      k: number of heads (static).

    Returns:
      int32 [B] in [0, k).
    """
    return jax.random.randint(key, (batch,), 0, k, dtype=jnp.int32)


def epsilon_greedy(
    key: jax.Array, values: jax.Array, epsilon: jax.Array | float
) -> jax.Array:
    """Epsilon-greedy actions: uniform with prob. epsilon, else argmax.

    Ties in the argmax go to the lowest action index.

    Args:
      key: typed PRNG key.
      values: float [B, A].
      epsilon: scalar or [B] exploration rate (traced ok).

    Returns:
      int32 [B].
    """
    chex.assert_rank(values, 2)
    b, a = values.shape
    k_explore, k_action = jax.random.split(key)
    greedy = jnp.argmax(values, axis=-1).astype(jnp.int32)
    rand = jax.random.randint(k_action, (b,), 0, a, dtype=jnp.int32)
    explore = jax.random.uniform(k_explore, (b,)) < epsilon
    return jnp.where(explore, rand, greedy)


#: Rates up to this are drawn by :func:`poisson_by_inversion` (P(count >= 32) < 1e-10 there).
MAX_INVERSION_RATE = 8.0
_INVERSION_TERMS = 32


def poisson_by_inversion(key: jax.Array, rate: jax.Array | float, shape: tuple[int, ...]) -> jax.Array:
    """Poisson(rate) counts by inverting the CDF at one uniform per count (rate <= ``MAX_INVERSION_RATE``).

    ``count = #{j < 32 : u >= F(j)}`` with ``F`` the Poisson CDF: exact up to the
    float32 resolution of ``u`` and ``F`` (about 1e-7) and the cut at 32. On CPU it
    is about 6x faster than ``jax.random.poisson``, whose two rejection loops run
    for every element (docs/performance.md).

    Args:
      key: typed PRNG key.
      rate: scalar rate >= 0 (traced ok).
      shape: output shape (static).

    Returns:
      float32 ``shape`` of non-negative integer counts.
    """
    rate = jnp.asarray(rate, jnp.float32)
    j = jnp.arange(1, _INVERSION_TERMS, dtype=jnp.float32)
    pmf = jnp.cumprod(jnp.concatenate([jnp.exp(-rate)[None], rate / j]))  # P(X = 0..31)
    cdf = jnp.cumsum(pmf)
    u = jax.random.uniform(key, shape)
    return jnp.sum(u[..., None] >= cdf, axis=-1).astype(jnp.float32)


def bootstrap_heads(
    key: jax.Array,
    batch: int,
    k: int,
    rate: jax.Array | float = 1.0,
    heads_per_update: int = 5,
) -> tuple[jax.Array, jax.Array]:
    """The heads one update trains and their bootstrap weights (Sec. IV-B, Alg. 1).

    Reading (docs/paper_notes.md): integer Poisson(rate) counts per
    (sample, head) -- rate 1 is a true bootstrap with replacement, drawn by
    :func:`poisson_by_inversion` up to ``MAX_INVERSION_RATE`` -- for a random
    subset of ``heads_per_update`` heads, the same subset for the whole batch,
    redrawn per update. The paper's literal ``q = 0.03`` is ``rate=0.03``
    (then most counts are 0). :func:`bootstrap_mask` is the same draw as a
    [batch, k] mask with zeros outside the subset.

    Args:
      key: typed PRNG key.
      batch: B (static).
      k: number of heads (static).
      rate: Poisson rate (traced ok).
      heads_per_update: heads trained per update (static, clipped to k).

    Returns:
      ``(heads, counts)``: int32 [m] the subset in increasing order and float32
      [B, m] its non-negative integer counts, m = min(heads_per_update, k).
    """
    if heads_per_update < 1:
        raise ValueError(f"heads_per_update must be >= 1, got {heads_per_update}")
    k_counts, k_heads = jax.random.split(key)
    exact = lambda r, kk: jax.random.poisson(kk, r, (batch, k)).astype(jnp.float32)  # noqa: E731
    inverted = lambda r, kk: poisson_by_inversion(kk, r, (batch, k))  # noqa: E731
    if isinstance(rate, jax.core.Tracer):  # a traced (sweepable) rate: choose per value
        counts = cond_any(rate > MAX_INVERSION_RATE, exact, inverted, jnp.asarray(rate, jnp.float32), k_counts)
    else:
        counts = (exact if float(rate) > MAX_INVERSION_RATE else inverted)(jnp.float32(rate), k_counts)
    if heads_per_update >= k:
        return jnp.arange(k, dtype=jnp.int32), counts
    heads = jnp.sort(jax.random.permutation(k_heads, k)[:heads_per_update]).astype(jnp.int32)
    return heads, jnp.take(counts, heads, axis=1)


def bootstrap_mask(
    key: jax.Array,
    batch: int,
    k: int,
    rate: jax.Array | float = 1.0,
    heads_per_update: int = 5,
) -> jax.Array:
    """:func:`bootstrap_heads` as float32 [batch, k] weights, zero outside the trained heads."""
    heads, counts = bootstrap_heads(key, batch, k, rate, heads_per_update)
    return jnp.zeros((batch, k), jnp.float32).at[:, heads].set(counts)
