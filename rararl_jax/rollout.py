"""One turn-taking step, shared by training and evaluation.

Who acts (the turn schedule's actor id), on which values (protagonist
Q - lambda Var, adversary Q + lambda Var, a uniformly random perturber or a
scripted policy), and the env step itself live here, so the trainer and the
evaluator cannot drift apart.

Actor ids come from :mod:`rararl_jax.schedule`: ``PROTAGONIST`` (0),
``ADVERSARY`` (1), ``RANDOM`` (2) and ``NO_ACTOR`` (-1, an env whose state is
done: the next-step auto-reset ignores the action).
"""

from __future__ import annotations

from typing import Any, Callable

import chex
import flax.struct
import jax
import jax.numpy as jnp

from rararl_jax import schedule
from rararl_jax.agent import ensemble

Array = jax.Array


@flax.struct.dataclass
class Policy:
    """What one learning agent needs to act: its Q function and its risk settings.

    Attributes:
      params: network parameters.
      risk_lambda: lambda of eq. (1)/(2) (a traced scalar, sweepable).
      sign: -1 for the risk-averse protagonist (eq. 1), +1 for the risk-seeking
        adversary (eq. 2). Static.
    """

    params: Any
    risk_lambda: Array
    sign: float = flax.struct.field(pytree_node=False, default=-1.0)


def agent_actions(
    key: Array,
    apply_fn: Callable[[Any, Array], Array],
    policy: Policy,
    obs: Array,
    heads: Array,
    epsilon: Array,
    use_mean: bool,
) -> Array:
    """Epsilon-greedy actions of one ensemble agent for a batch of observations.

    Args:
      key: PRNG key.
      apply_fn: ``apply_fn(params, obs) -> q`` with q of shape [B, k, A].
      policy: the agent's parameters and risk term.
      obs: observations [B, ...].
      heads: the episode's drawn head per env [B] int32 (ignored if use_mean).
      epsilon: exploration rate (scalar).
      use_mean: act on the head mean (testing) instead of the drawn head (training).

    Returns:
      actions [B] int32.
    """
    q = apply_fn(policy.params, obs)
    chex.assert_rank(q, 3)
    values = ensemble.action_values(q, heads, policy.risk_lambda, policy.sign, use_mean)
    return ensemble.epsilon_greedy(key, values, epsilon)


def random_actions(key: Array, batch: int, num_actions: int) -> Array:
    """Uniformly random actions [batch] int32 (the random perturber)."""
    return jax.random.randint(key, (batch,), 0, num_actions, dtype=jnp.int32)


def perturbation_actor(perturbation: str) -> int:
    """Actor id that takes the perturbation turns for a config's ``schedule.perturbation``."""
    return {"adversary": schedule.ADVERSARY, "random": schedule.RANDOM}.get(
        perturbation, schedule.PROTAGONIST
    )


def turn_actor(step: Array, xi: int, m: int, n: int, perturber: int) -> Array:
    """Actor id for the global env step ``step`` under schedule Xi (xi, m, n).

    Returns PROTAGONIST before xi and on the m protagonist steps of each cycle,
    ``perturber`` (ADVERSARY or RANDOM) on the n others. With
    ``perturber == PROTAGONIST`` (no perturbation) always PROTAGONIST.
    """
    slot = schedule.actor_at(step, xi, m, n, perturber != schedule.PROTAGONIST)
    return jnp.where(slot == schedule.PROTAGONIST, schedule.PROTAGONIST, perturber).astype(
        jnp.int32
    )


def env_actors(actor: Array, done: Array) -> Array:
    """Per-env actor ids [N]: ``actor`` where the env acts, NO_ACTOR where it only resets."""
    return jnp.where(done > 0, schedule.NO_ACTOR, actor).astype(jnp.int32)


def step_envs(env: Any, env_state: Any, actions: Array) -> Any:
    """Step a batch of envs (vmapped over the leading axis) with the chosen actions."""
    return jax.vmap(env.step)(env_state, actions)


# Per-episode sums kept by training and evaluation: eqs. (1)-(3) and the catastrophe reward.
EPISODE_SUMS = ("reward", "total_progress", "pure_progress", "catastrophe")


def add_step(acc: Any, metrics: dict, weight: Array) -> Any:
    """Add one step's reward metrics (``EPISODE_SUMS``) and length, times ``weight``, to ``acc``.

    Args:
      acc: a flax dataclass or NamedTuple with fields ``EPISODE_SUMS`` and
        ``length`` (other fields are left as they are), arrays [N].
      metrics: the env step's ``state.metrics``.
      weight: [N] float, 0 where this step does not count (a reset step, or an
        episode that is already over).

    Returns:
      ``acc`` with the sums updated.
    """
    fields = {k: getattr(acc, k) + weight * metrics[k] for k in EPISODE_SUMS}
    fields["length"] = acc.length + weight
    return acc.replace(**fields) if hasattr(acc, "replace") else acc._replace(**fields)
