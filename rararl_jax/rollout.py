"""The turn step shared by training, evaluation and the filmstrips: who acts, acting, stepping, episode sums.

One :func:`turn` takes a batch of envs one step under schedule Xi: it asks
:func:`rararl_jax.schedule.actor_at` who acts, lets that actor choose the
actions and steps every env (vmapped). The trainer (``train.py``) calls it
with actors built from its learning agents, the evaluator (``evaluate.py``)
with greedy ones; :class:`EpisodeSums` keeps the per-episode sums of
eq:reward1 to eq:reward3 and the catastrophe reward for both.

An :class:`Actor` is anything that acts on a batch of env states: a network
(:func:`ensemble_actor`: Q - lambda Var for the protagonist, eq:computeq1,
Q + lambda Var for the adversary, eq:computeq2), the uniformly random perturber
(:func:`random_actor`) or a scripted policy (:func:`scripted_actor`).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp

from rararl_jax import schedule
from rararl_jax.agent import ensemble
from rararl_jax.env import NUM_ACTIONS

Array = jax.Array
# act(key, batched env State) -> actions [B] int32
ActFn = Callable[[Array, Any], Array]
# value(batched obs) -> V*(s) [B]
ValueFn = Callable[[Array], Array]
# probe(key, batched env State) -> (actions [B] int32, ensemble.RiskProbe [B])
ProbeFn = Callable[[Array, Any], tuple[Array, ensemble.RiskProbe]]


class Actor(NamedTuple):
    """A policy that takes turns: how it acts, optionally its value V*(s) and its risk probe.

    Attributes:
      act: ``act(key, env_state) -> actions [B] int32`` for a batched env state.
      value: ``value(obs [B, ...]) -> [B]``, or None (random and scripted actors).
      probe: ``probe(key, env_state) -> (actions, ensemble.RiskProbe)``: the same actions as
        ``act`` with what the risk term did to them, or None (actors without an ensemble).
    """

    act: ActFn
    value: ValueFn | None = None
    probe: ProbeFn | None = None


def act_and_probe(actor: Actor, key: Array, env_state: Any) -> tuple[Array, ensemble.RiskProbe]:
    """``actor``'s actions and risk probe; a NaN probe for an actor without one."""
    if actor.probe is not None:
        return actor.probe(key, env_state)
    return actor.act(key, env_state), ensemble.RiskProbe.nan(env_state.obs.shape[0])


def ensemble_actor(apply_fn: Callable[[Any, Array], Array], params: Any, risk_lambda: Array | float,
                   sign: float, *, heads: Array | None = None, epsilon: Array | float = 0.0,
                   risk_term: bool = True) -> Actor:
    """An ensemble-DQN agent as an :class:`Actor` (eq:computeq1, eq:computeq2, Sec. IV-B's head choice).

    Args:
      apply_fn: ``apply_fn(params, obs) -> q [B, k, A]``.
      params: network parameters.
      risk_lambda: lambda of eq:computeq1 / eq:computeq2 (scalar, traced ok).
      sign: ``ensemble.RISK_AVERSE`` (protagonist) or ``RISK_SEEKING`` (adversary).
      heads: the episode's drawn head per env [B] int32 (training); None acts on
        the head mean (testing).
      epsilon: exploration rate (scalar, traced ok).
      risk_term: act on ``Q + sign lambda Var`` (True: training, and the test-time option
        ``eval.risk_term_at_test``) or on ``Q`` alone (False: the paper's test-time reading).
        The probe measures the term either way.

    Returns:
      An :class:`Actor` acting epsilon-greedily, with ``value(obs) = max_a`` of the
      head mean and a probe (:func:`rararl_jax.agent.ensemble.risk_probe`).
    """

    def probe(key, env_state):
        q_all = apply_fn(params, env_state.obs)
        chex.assert_rank(q_all, 3)
        use_mean = heads is None
        idx = jnp.zeros((q_all.shape[0],), jnp.int32) if use_mean else heads
        q, var = ensemble.acting_values(q_all, idx, use_mean)
        values = ensemble.risk_adjusted(q, var, risk_lambda, sign) if risk_term else q
        actions = ensemble.epsilon_greedy(key, values, epsilon)
        return actions, ensemble.risk_probe(q, var, risk_lambda, sign, actions)

    def value(obs):
        return jnp.max(ensemble.head_mean(apply_fn(params, obs)), axis=-1)

    return Actor(lambda key, env_state: probe(key, env_state)[0], value, probe)


def random_actor(num_actions: int = NUM_ACTIONS) -> Actor:
    """The uniformly random perturber: one uniform action [B] int32 per env."""
    return Actor(lambda key, env_state: jax.random.randint(
        key, (env_state.obs.shape[0],), 0, num_actions, dtype=jnp.int32))


def scripted_actor(policy_fn: Callable, env: Any) -> Actor:
    """A scripted policy ``policy_fn(key, car_state, env) -> action`` (rararl_jax.env.scripted) as an Actor."""

    def act(key, env_state):
        keys = jax.random.split(key, env_state.obs.shape[0])
        return jax.vmap(lambda k, ps: policy_fn(k, ps, env))(keys, env_state.pipeline_state)

    return Actor(act)


class Turn(NamedTuple):
    """What one :func:`turn` did.

    Attributes:
      who: int32 scalar, the actor id whose turn it was.
      actors: int32 [N], ``who`` where the env acted, ``NO_ACTOR`` where its
        state was done (an auto-reset env then only resets; the action is ignored).
      actions: int32 [N], the actions applied.
      state: the envs' state after the step.
      probe: the acting agent's :class:`~rararl_jax.agent.ensemble.RiskProbe` [N] (NaN for
        an actor without one).
    """

    who: Array
    actors: Array
    actions: Array
    state: Any
    probe: ensemble.RiskProbe


def turn(env: Any, turns: schedule.Turns, step: Array, env_state: Any, protagonist: Actor,
         perturber: Actor | None, keys: tuple[Array, Array]) -> Turn:
    """One step of a batch of envs under schedule Xi (Algorithm 1's inner loop, one step).

    Args:
      env: the env (``env.step`` is vmapped over the batch).
      turns: the schedule; ``turns.perturber`` is the id of the perturber's turns.
      step: the schedule's clock (int32 scalar, traced ok).
      env_state: batched env state [N, ...].
      protagonist: the actor of the protagonist's turns.
      perturber: the actor of the perturbation turns (None if ``turns`` has none).
      keys: (key of a protagonist turn, key of a perturber turn).

    Returns:
      :class:`Turn`. Only the actor whose turn it is chooses actions
      (``lax.cond``; under a batched ``step`` both are computed and selected).
    """
    who = schedule.actor_at(step, turns)
    if perturber is None or turns.perturber is None:
        actions, probe = act_and_probe(protagonist, keys[0], env_state)
    else:
        actions, probe = jax.lax.cond(who == turns.perturber,
                                      lambda s: act_and_probe(perturber, keys[1], s),
                                      lambda s: act_and_probe(protagonist, keys[0], s), env_state)
    actors = jnp.where(env_state.done > 0, schedule.NO_ACTOR, who).astype(jnp.int32)
    return Turn(who, actors, actions, jax.vmap(env.step)(env_state, actions), probe)


#: Per-episode sums kept by training and evaluation: eq:reward1 to eq:reward3 and the catastrophe reward.
EPISODE_SUMS = ("reward", "total_progress", "pure_progress", "catastrophe")


@flax.struct.dataclass
class EpisodeSums:
    """Running sums of each env's current episode, [N] float32: ``EPISODE_SUMS`` and its length."""

    reward: Array
    total_progress: Array
    pure_progress: Array
    catastrophe: Array
    length: Array

    @classmethod
    def zeros(cls, n: int) -> EpisodeSums:
        z = jnp.zeros((n,), jnp.float32)
        return cls(z, z, z, z, z)


def add_step(acc: Any, metrics: dict, weight: Array) -> Any:
    """Add one step's reward metrics (``EPISODE_SUMS``) and length, times ``weight``, to ``acc``.

    Args:
      acc: :class:`EpisodeSums`, or any flax dataclass / NamedTuple with fields
        ``EPISODE_SUMS`` and ``length`` (other fields are left as they are), arrays [N].
      metrics: the env step's ``state.metrics``.
      weight: [N] float, 0 where this step does not count (a reset step, or an
        episode that is already over).

    Returns:
      ``acc`` with the sums updated.
    """
    fields = {k: getattr(acc, k) + weight * metrics[k] for k in EPISODE_SUMS}
    fields["length"] = acc.length + weight
    return acc.replace(**fields) if hasattr(acc, "replace") else acc._replace(**fields)


def finish_episodes(acc: EpisodeSums, done: Array) -> tuple[EpisodeSums, EpisodeSums]:
    """Close the episodes that ended (``done`` [N]): ``(sums kept running, sums of the ended ones)``.

    The ended envs' sums move to the second value (zeros elsewhere) and restart
    at 0 in the first (an auto-reset env begins a new episode).
    """
    ended = done.astype(jnp.float32)
    return jax.tree.map(lambda x: x * (1.0 - ended), acc), jax.tree.map(lambda x: x * ended, acc)
