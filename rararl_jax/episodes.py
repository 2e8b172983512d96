"""The evaluation episode: fixed starts, one vmapped batch of episodes under Xi, per-episode sums.

:func:`run_episodes` runs a batch of episodes through the turn step of
training (:func:`rararl_jax.rollout.turn`) with one perturbation action after
every ``perturb_every`` protagonist actions, and sums per episode total
progress (eq:reward2), pure progress (eq:reward3), catastrophe reward, whether it had a
catastrophe step, the appendix's cumulative temporal value differences
TD_P / TD_A (vdiff_pro, vdiff_adv) and the risk diagnostics of both agents; with
``record`` it also returns every step (the filmstrips, the videos, the variance analysis of
:mod:`rararl_jax.risk`). :func:`start_keys` gives the fixed reset keys that make
every model drive the same episodes. The test conditions built on it live in
:mod:`rararl_jax.evaluate`, which re-exports these names.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import rollout, schedule
from rararl_jax.rollout import Actor

EVAL_SEED = 20_190_520  # fixed: every model is evaluated on the same episodes
START_CANDIDATES = 20  # candidate reset keys per episode and per start position (start_keys)

Array = jax.Array


class EpisodeMetrics(NamedTuple):
    """Per-episode sums [E] (float32); ``crashed`` is 1.0 for an episode with a catastrophe step.

    The risk diagnostics (:func:`rararl_jax.agent.ensemble.risk_probe`), per episode over the
    agent's own turns: ``AGENT_risk_term`` the median of lambda Var_k of the chosen action,
    ``AGENT_action_gap`` the median gap between the best and second-best head-mean value,
    ``AGENT_risk_flip`` the share of its greedy choices that the risk term changes (or would
    change, where the evaluation acts on the head mean alone); NaN for an agent without an
    ensemble (random, scripted) or without turns. ``adversary_*`` is the perturber's.
    """

    total_progress: Array
    pure_progress: Array
    catastrophe: Array
    reward: Array
    length: Array
    perturbations: Array
    td_p: Array
    td_a: Array
    crashed: Array
    protagonist_risk_term: Array
    protagonist_action_gap: Array
    protagonist_risk_flip: Array
    adversary_risk_term: Array
    adversary_action_gap: Array
    adversary_risk_flip: Array


class Recording(NamedTuple):
    """What :func:`run_episodes` records per step, leading axes [T, E].

    Attributes:
      frames: uint8 [T, E, 84, 84, 3], the camera view before each step (None
        when recorded without frames).
      actors: int32 [T, E], who acted.
      metrics: the env's step metrics and ``done``, each [T, E], zero after an
        episode ended.
      states: the env's pipeline state before each step (leaves [T, E, ...]), with
        ``states=True`` (else None): enough to render any camera afterwards (the videos).
      probe: the acting agent's :class:`~rararl_jax.agent.ensemble.RiskProbe` [T, E] (NaN
        for an actor without an ensemble, and after an episode ended).
    """

    frames: Array
    actors: Array
    metrics: dict
    states: Any = None
    probe: Any = None


def _td_credit(protagonist: Actor, perturber: Actor | None):
    """``V~(obs, who)`` for the appendix's TD_P / TD_A, or None without two value functions.

    V~ is the protagonist's V* on its turns and minus the adversary's V* on the
    adversary's; only the acting agent's network runs (``who`` is one actor for the whole batch).
    """
    if perturber is None or protagonist.value is None or perturber.value is None:
        return None
    return lambda obs, who: jax.lax.cond(who == schedule.PROTAGONIST, protagonist.value,
                                         lambda o: -perturber.value(o), obs)


def run_episodes(
    env: Any,
    protagonist: Actor,
    perturber: Actor | None,
    key: Array,
    *,
    num_episodes: int,
    max_steps: int,
    perturb_every: int = 10,
    starts: Array | None = None,
    td_credit: bool = True,
    record: bool = False,
    frames: bool = True,
    view: str | None = None,
    states: bool = False,
):
    """Run ``num_episodes`` vmapped episodes of ``max_steps`` with an optional perturber.

    The perturber (if any) takes one action after every ``perturb_every``
    protagonist actions: the turn step of training (:func:`rararl_jax.rollout.turn`)
    with Xi = (0, perturb_every, 1); its turns have the ``ADVERSARY`` id. Metrics
    stop accumulating when an episode is done.

    Args:
      starts: reset keys [E] (e.g. :func:`start_keys`); default: split from ``key``.
        ``key`` drives the actors' random draws either way.
      td_credit: sum TD_P / TD_A where both agents have value functions (it
        runs the acting agent's network a second time per step); else they stay 0.

    Returns:
      :class:`EpisodeMetrics` of shape [E]; with ``record`` also a
      :class:`Recording` of every step: with ``frames``, the camera ``view``
      (default the env's), rendered even for ``state`` observations; with
      ``states``, the env states the frames are drawn from.
    """
    keys = jax.random.split(key, num_episodes + 1)
    state = jax.vmap(env.reset)(keys[1:] if starts is None else starts)
    turns = schedule.Turns(0, perturb_every, 1, None if perturber is None else schedule.ADVERSARY)
    tilde_v = _td_credit(protagonist, perturber) if td_credit else None
    zeros = jnp.zeros((num_episodes,), jnp.float32)

    def body(carry, t):
        st, alive, acc, k, prev_v, prev_who = carry
        k, k_p, k_a = jax.random.split(k, 3)
        step = rollout.turn(env, turns, t, st, protagonist, perturber, (k_p, k_a))
        v_now = zeros if tilde_v is None else tilde_v(st.obs, step.who)
        # TD(s_{i-1}, a_{i-1}) = V~(s_i) - V~(s_{i-1}), credited to whoever acted at i-1.
        td = jnp.where(t > 0, v_now - prev_v, 0.0) * alive
        met = step.state.metrics
        acc = rollout.add_step(acc, met, alive)._replace(
            perturbations=acc.perturbations + alive * (step.who == schedule.ADVERSARY),
            td_p=acc.td_p + jnp.where(prev_who == schedule.PROTAGONIST, td, 0.0),
            td_a=acc.td_a + jnp.where(prev_who == schedule.ADVERSARY, td, 0.0),
            crashed=jnp.maximum(acc.crashed, alive * (met["catastrophe"] < 0)),
        )
        probe = jax.tree.map(lambda x: jnp.where(alive > 0, x, jnp.nan), step.probe)
        out = (step.who, probe)
        if record:
            met = {name: v * alive for name, v in {**met, "done": step.state.done}.items()}
            images = jax.vmap(lambda ps: env.render(ps, view))(st.pipeline_state) if frames else None
            out = (*out, Recording(images, jnp.full((num_episodes,), step.who), met,
                                   st.pipeline_state if states else None, probe))
        alive = alive * (1.0 - step.state.done)
        return (step.state, alive, acc, k, v_now, step.who), out

    carry0 = (state, jnp.ones_like(zeros), EpisodeMetrics(*([zeros] * len(EpisodeMetrics._fields))), keys[0],
              zeros, jnp.int32(schedule.PROTAGONIST))
    (_, _, acc, _, _, _), ys = jax.lax.scan(body, carry0, jnp.arange(max_steps))
    acc = acc._replace(**_risk_fields(ys[0], ys[1]))
    return (acc, ys[2]) if record else acc


def _risk_fields(who: Array, probe: Any) -> dict[str, Array]:
    """Per-episode risk diagnostics [E] of both agents from the steps' probes ([T] who, [T, E] probe)."""
    out = {}
    for agent, actor_id in (("protagonist", schedule.PROTAGONIST), ("adversary", schedule.ADVERSARY)):
        mine = (who == actor_id)[:, None]
        pick = lambda x: jnp.where(mine, x, jnp.nan)  # noqa: E731
        out[f"{agent}_risk_term"] = jnp.nanmedian(pick(probe.term), axis=0)
        out[f"{agent}_action_gap"] = jnp.nanmedian(pick(probe.gap), axis=0)
        out[f"{agent}_risk_flip"] = jnp.nanmean(pick(probe.flip), axis=0)
    return out


@functools.lru_cache(maxsize=16)
def start_keys(env: Any, num_episodes: int, seed: int = EVAL_SEED) -> Array:
    """Fixed reset keys [E] whose starts are spread evenly around the lap.

    Episode i's key is, of ``START_CANDIDATES * E`` candidates
    (``split(fold_in(key(seed), i))``), the one whose reset puts the car
    nearest to arc length ``(i + 1/2) L / E`` (L the lap length). Everything
    else the env draws at reset (lateral offset, heading, speed, and any
    unobserved per-episode draw such as a grip) comes from that key, so it is
    fixed too, and independent of the position. The same env, ``E`` and seed
    give the same keys, whatever model drives.
    """
    e, c = int(num_episodes), START_CANDIDATES * int(num_episodes)
    cand = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(jax.random.key(seed), i), c))(jnp.arange(e))
    start_s = jax.jit(jax.vmap(jax.vmap(lambda k: env.reset(k).pipeline_state.car.s)))(cand)  # [E, C]
    length = float(env.track.length)
    target = (np.arange(e)[:, None] + 0.5) * length / e
    gap = np.abs((np.asarray(start_s) - target + length / 2) % length - length / 2)
    return cand[jnp.arange(e), jnp.asarray(gap.argmin(axis=1))]


__all__ = ["EVAL_SEED", "EpisodeMetrics", "Recording", "run_episodes", "start_keys"]
