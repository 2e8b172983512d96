"""Masked ensemble-DQN update: Huber TD loss, Adam step, target sync.

Paper Sec. IV-B and Algorithm 1: each of the k heads is trained on the
sampled batch weighted by its bootstrap mask and bootstraps from its *own*
target head (Osband et al. 2016):

    y_bi = ret_b + discount_b * max_a Q*_i(s'_b, a)
    loss = sum_{b,i} mask_bi * huber(Q_i(s_b, a_b) - y_bi) / max(sum_{b,i} mask_bi, 1)

``ret`` and ``discount`` already hold the multi-step return across the other
agent's turn and the termination cut (see :mod:`rararl_jax.agent.replay`).
Normalising by the mask total keeps the gradient scale independent of the
Poisson rate and of ``heads_per_update``; an all-zero mask gives loss 0 and a
zero gradient (Adam then still advances its step count).

Everything is a pure function of an :class:`AgentState` pytree, so the
trainer can update the protagonist and the adversary one after the other in
the same jitted step.
"""

from __future__ import annotations

from typing import Any, Callable

import chex
import flax
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

ApplyFn = Callable[[Any, jax.Array], jax.Array]


@flax.struct.dataclass
class AgentState:
    """Learning state of one ensemble-DQN agent.

    Attributes:
      params: online network variables (``network.init`` output).
      target_params: target network variables, same structure.
      opt_state: optimizer state (``lr`` is a leaf of it, see
        :func:`make_optimizer`).
      num_updates: int32 scalar, gradient steps taken.
    """

    params: Any
    target_params: Any
    opt_state: Any
    num_updates: jax.Array


def make_optimizer(
    lr: float | jax.Array = 1e-4, eps: float = 1e-8, max_grad_norm: float = 0.0
) -> optax.GradientTransformation:
    """Adam (paper: lr 1e-4) with an injectable learning rate, optionally after clipping the
    gradient's global norm (off by default: not part of the paper's algorithm).

    The learning rate lives in ``opt_state.hyperparams["learning_rate"]``, so
    it can be a traced/vmapped pytree leaf (e.g. set per seed in a sweep).

    Args:
      lr: learning rate.
      eps: Adam epsilon.
      max_grad_norm: clip the gradient to this global norm before Adam; 0 = no clipping.

    Returns:
      An ``optax.GradientTransformation``.
    """
    adam = optax.inject_hyperparams(optax.adam)(learning_rate=lr, eps=eps)
    if max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)
    return adam


def init_agent(
    key: jax.Array,
    network: nn.Module,
    sample_obs: jax.Array,
    optimizer: optax.GradientTransformation,
) -> AgentState:
    """Initialise online/target params (equal) and the optimizer state.

    Args:
      key: typed PRNG key.
      network: e.g. :class:`~rararl_jax.agent.network.EnsembleQNetwork`.
      sample_obs: one batch of observations [B, ...] giving shapes/dtypes.
      optimizer: from :func:`make_optimizer`.

    Returns:
      :class:`AgentState` with ``num_updates = 0``.
    """
    params = network.init(key, sample_obs)
    return AgentState(
        params=params,
        target_params=jax.tree.map(jnp.array, params),
        opt_state=optimizer.init(params),
        num_updates=jnp.zeros((), jnp.int32),
    )


def masked_td_loss(
    params: Any,
    target_params: Any,
    apply_fn: ApplyFn,
    batch: Any,
    mask: jax.Array,
    heads: jax.Array | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Bootstrap-masked Huber (delta = 1) TD loss, per-head targets.

    Args:
      params: online network variables.
      target_params: target network variables.
      apply_fn: ``network.apply``; ``apply_fn(params, obs) -> [B, k, A]``.
      batch: a :class:`~rararl_jax.agent.replay.Transition` (or anything with
        ``obs [B, ...]``, ``action int [B]``, ``ret float [B]``,
        ``discount float [B]``, ``next_obs [B, ...]``).
      mask: float [B, k] bootstrap weights (:func:`bootstrap_mask`), or [B, m]
        weights of the heads ``heads`` (:func:`bootstrap_heads`).
      heads: optional int [m]: only these heads enter the loss (and only they are
        computed, ``apply_fn(params, obs, heads=heads)``); the same loss as the
        [B, k] mask that is zero outside them.

    Returns:
      ``(loss, aux)``: scalar loss; aux dict with ``q_mean``, the mean chosen
      Q over batch and heads.
    """
    chex.assert_rank([batch.action, batch.ret, batch.discount, mask], [1, 1, 1, 2])
    if heads is None:
        q = apply_fn(params, batch.obs)  # [B, k, A]
        q_next = apply_fn(target_params, batch.next_obs)  # [B, k, A]
    else:
        q = apply_fn(params, batch.obs, heads=heads)  # [B, m, A]
        q_next = apply_fn(target_params, batch.next_obs, heads=heads)
    chex.assert_equal_shape([q[..., 0], mask])
    q_sa = jnp.take_along_axis(
        q, batch.action.astype(jnp.int32)[:, None, None], axis=2
    )[..., 0]  # [B, k]
    y = batch.ret[:, None] + batch.discount[:, None] * jnp.max(q_next, axis=2)  # [B, k]
    y = jax.lax.stop_gradient(y)
    td = q_sa - y
    per = optax.huber_loss(td, delta=1.0)  # 0.5 x^2 (|x|<=1), |x| - 0.5 else
    mask = mask.astype(per.dtype)
    denom = jnp.maximum(jnp.sum(mask), 1.0)
    loss = jnp.sum(mask * per) / denom
    return loss, {"q_mean": jnp.mean(q_sa)}


def update(
    agent_state: AgentState,
    batch: Any,
    mask: jax.Array,
    apply_fn: ApplyFn,
    optimizer: optax.GradientTransformation,
    heads: jax.Array | None = None,
) -> tuple[AgentState, dict[str, jax.Array]]:
    """One masked TD gradient step (Algorithm 1, "Update Q^i with RB and M_i").

    Args:
      agent_state: current :class:`AgentState`.
      batch: sampled transitions (see :func:`masked_td_loss`).
      mask: float [B, k] bootstrap weights, or [B, m] with ``heads``.
      apply_fn: ``network.apply`` (static, close over it or pass via partial).
      optimizer: the optimizer that made ``agent_state.opt_state``.
      heads: optional int [m], the heads this update trains (see :func:`masked_td_loss`).

    Returns:
      ``(new_state, info)``; info holds ``loss`` and ``q_mean`` (see
      :func:`masked_td_loss`), float32 scalars.
    """
    grad_fn = jax.value_and_grad(masked_td_loss, has_aux=True)
    (loss, aux), grads = grad_fn(
        agent_state.params, agent_state.target_params, apply_fn, batch, mask, heads
    )
    updates, opt_state = optimizer.update(grads, agent_state.opt_state, agent_state.params)
    params = optax.apply_updates(agent_state.params, updates)
    new_state = agent_state.replace(
        params=params, opt_state=opt_state, num_updates=agent_state.num_updates + 1
    )
    return new_state, {"loss": loss, **aux}


def sync_target(agent_state: AgentState) -> AgentState:
    """Copy the online params into the target network (hard update)."""
    return agent_state.replace(target_params=agent_state.params)


def maybe_sync_target(agent_state: AgentState, do_sync: jax.Array | bool) -> AgentState:
    """Hard target update where ``do_sync`` (a traced bool scalar) holds.

    Uses ``optax.periodic_update``-style selection (``jnp.where`` on every
    leaf), no ``lax.cond``, so it is safe inside ``scan``/``vmap``.
    """
    target = jax.tree.map(
        lambda t, p: jnp.where(do_sync, p, t), agent_state.target_params, agent_state.params
    )
    return agent_state.replace(target_params=target)
