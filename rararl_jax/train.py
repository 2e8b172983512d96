"""The two-agent RARARL trainer as one jitted ``jax.lax.scan`` (DESIGN.md Sec. 5, paper Algorithm 1).

``make_train(config)`` closes over everything static (the env, the agents of
:func:`rararl_jax.build.agents`, the replay layout) and returns pure functions:

* ``init(key, hparams=None) -> TrainState``: envs reset, replay empty, the
  learning agents initialised, counters at zero;
* ``train_chunk(state) -> (state, ChunkMetrics)``: ``config.chunk_iters``
  iterations of one ``jax.lax.scan``. Each iteration is a handful of small
  functions: one :func:`rararl_jax.rollout.turn` (who acts from schedule Xi,
  acting for all envs, the env step with next-step auto-reset), :func:`_store`
  into the replay, :func:`_learn` (each learning agent updates when due: one
  batch update per agent per ``train.train_every`` env steps overall, and
  syncs its target when due) and the episode and step counts. No host round
  trip inside.

Only learning agents are carried: a config without a learned adversary has
no adversary in its state, checkpoints or snapshots. The host loop
(``run``) lives in :mod:`rararl_jax.runner`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from rararl_jax import build, rollout, schedule
from rararl_jax._batching import cond_any
from rararl_jax.agent import dqn, ensemble, replay as replay_lib
from rararl_jax.config import Config
from rararl_jax.env import AutoReset

Array = jax.Array
AGENT_NAMES = schedule.ACTOR_NAMES[:2]  # the agents that can learn: metrics rows have a column for each


@flax.struct.dataclass
class Counters:
    """Step counts (int32)."""

    env_steps: Array  # summed over envs
    iterations: Array  # scan iterations = each env's own steps
    episodes: Array  # episodes ended
    actor_steps: Array  # [3] env steps taken by each actor id (protagonist, adversary, random)


@flax.struct.dataclass
class TrainState:
    """The scan carry: everything a run needs to continue bit for bit."""

    env_state: Any
    replay: Any
    agents: dict[str, dqn.AgentState]  # the learning agents, by name
    heads: dict[str, Array]  # [N] int32 per learning agent: each env's head for this episode
    episode: rollout.EpisodeSums
    counters: Counters
    hparams: dict[str, build.AgentHParams]
    rng: Array


@flax.struct.dataclass
class LearnMetrics:
    """One learning agent's per-iteration outputs (NaN loss and Q where it did not update)."""

    loss: Array
    q: Array
    updated: Array


@flax.struct.dataclass
class RiskMetrics:
    """One ensemble agent's risk diagnostics per iteration and env [N] (NaN where it did not act).

    ``term``: lambda Var_k of the chosen action; ``gap``: best minus second-best value of the
    drawn head (the values it acts on, before the risk term); ``flip``: 1.0 where the risk term
    changed the greedy choice (:func:`rararl_jax.agent.ensemble.risk_probe`).
    """

    term: Array
    gap: Array
    flip: Array


@flax.struct.dataclass
class ChunkMetrics:
    """Per-iteration outputs of one chunk (leading axis: iterations)."""

    episodes_done: Array
    ended: rollout.EpisodeSums  # sums over the episodes that ended this iteration
    step_reward: Array
    damage: Array
    learn: dict[str, LearnMetrics]
    risk: dict[str, RiskMetrics]  # the learning agents with k > 1 heads, by name


class TrainFns(NamedTuple):
    """What :func:`make_train` returns."""

    init: Callable[..., TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, ChunkMetrics]]
    agents: build.Agents
    trace_count: Callable[[], int]


@dataclasses.dataclass(frozen=True, eq=False)
class _Setup:
    """Everything static the trainer closes over."""

    config: Config
    env: Any
    agents: build.Agents
    turns: schedule.Turns
    replay: replay_lib.Replay
    updates_per_iter: int  # one update per learning agent per `train_every` env steps overall
    update_period: int

    @property
    def learners(self) -> tuple[build.AgentSpec, ...]:
        return self.agents.learners


class _Keys(NamedTuple):
    """One iteration's keys: split from the carry's key, by actor id where per agent."""

    rng: Array  # the carry's next key
    act: tuple[Array, Array, Array]  # a turn's key, by actor id
    heads: Array
    learn: tuple[Array, Array]  # by learning actor id


def _split(rng: Array) -> _Keys:
    k = jax.random.split(rng, 7)
    return _Keys(k[0], (k[1], k[2], k[3]), k[4], (k[5], k[6]))


def _setup(config: Config, agents: build.Agents | None) -> _Setup:
    n = config.env.num_envs
    env = AutoReset(build.build_env(config))
    agents = build.agents(config) if agents is None else agents
    pert = agents.perturber
    # The schedule's clock is each env's own step count: xi is given in env steps summed over envs.
    turns = schedule.Turns(config.schedule.xi // n, config.schedule.m, config.schedule.n,
                           None if pert is None else pert.actor_id)
    train_every = config.train.train_every
    return _Setup(config, env, agents, turns, build.build_replay(config, env, agents),
                  max(1, n // train_every), max(1, train_every // n))


def _draw_heads(s: _Setup, spec: build.AgentSpec, key: Array) -> Array:
    """Each env's acting head for a new episode [N] int32 (Algorithm 1: one head per episode)."""
    return ensemble.draw_heads(jax.random.split(key, 2)[spec.actor_id], s.config.env.num_envs,
                               spec.config.num_heads)


def init(s: _Setup, key: Array, hparams: dict[str, build.AgentHParams] | None = None) -> TrainState:
    """Fresh state: envs reset, empty replay, the learning agents initialised (keys by actor id)."""
    k_env, k_p, k_a, k_heads, k_run = jax.random.split(key, 5)
    env_state = jax.vmap(s.env.reset)(jax.random.split(k_env, s.config.env.num_envs))
    sample_obs = env_state.obs[:1]
    zero = jnp.zeros((), jnp.int32)
    return TrainState(
        env_state=env_state,
        replay=s.replay.init(),
        agents={a.name: dqn.init_agent((k_p, k_a)[a.actor_id], a.network, sample_obs, a.optimizer)
                for a in s.learners},
        heads={a.name: _draw_heads(s, a, k_heads) for a in s.learners},
        episode=rollout.EpisodeSums.zeros(s.config.env.num_envs),
        counters=Counters(zero, zero, zero, jnp.zeros((3,), jnp.int32)),
        hparams=build.default_hparams(s.config, s.agents) if hparams is None else hparams,
        rng=k_run,
    )


def _actor(spec: build.AgentSpec, state: TrainState) -> rollout.Actor:
    """How ``spec`` acts this iteration: its fixed policy, or its network on the episode's drawn head."""
    if not spec.learns:
        return spec.policy
    return rollout.ensemble_actor(
        spec.network.apply, state.agents[spec.name].params, state.hparams[spec.name].risk_lambda,
        spec.risk_sign, heads=state.heads[spec.name], epsilon=spec.epsilon(state.counters.env_steps))


def _turn(s: _Setup, state: TrainState, keys: _Keys) -> rollout.Turn:
    prot, pert = s.agents
    act_keys = (keys.act[prot.actor_id], keys.act[pert.actor_id if pert is not None else schedule.ADVERSARY])
    return rollout.turn(s.env, s.turns, state.counters.iterations, state.env_state, _actor(prot, state),
                        None if pert is None else _actor(pert, state), act_keys)


def _store(s: _Setup, replay: Any, env_state: Any, turn: rollout.Turn) -> Any:
    """Write one step of every env into the replay (the obs's newest frame, the step and who acted)."""
    nxt = turn.state
    return s.replay.add(replay, replay_lib.Step(
        frame=s.env.frame(env_state), first=env_state.info["first"] > 0, action=turn.actions,
        reward=nxt.reward, terminated=nxt.info["terminated"] > 0, truncated=nxt.info["truncated"] > 0,
        actor=turn.actors))


def _can_sample(s: _Setup, spec: build.AgentSpec, replay: Any) -> Array:
    """Whether ``spec``'s own transitions fill a batch."""
    return s.replay.can_sample(replay, spec.actor_id)


def _sample(s: _Setup, spec: build.AgentSpec, replay: Any, key: Array) -> replay_lib.Transition:
    """A batch of ``spec``'s own transitions, targets spanning the other agent's turns."""
    return s.replay.sample(replay, key, spec.actor_id)


def _mask(s: _Setup, spec: build.AgentSpec, key: Array, rate: Array) -> tuple[Array | None, Array]:
    """The heads the update trains [m] and their bootstrap weights [B, m] (plain DQN, k = 1:
    no subset, all-ones weights)."""
    b, k = s.config.train.batch_size, spec.config.num_heads
    if k == 1:
        return None, jnp.ones((b, 1), jnp.float32)
    return ensemble.bootstrap_heads(key, b, k, rate, spec.config.heads_per_update)


def _updates(s: _Setup, spec: build.AgentSpec, agent: dqn.AgentState, rate: Array, replay: Any,
             key: Array) -> tuple[dqn.AgentState, Array, Array]:
    """``updates_per_iter`` sequential batch updates of one agent; mean loss and Q."""

    def one(agent, key):
        k_sample, k_mask = jax.random.split(key)
        batch = _sample(s, spec, replay, k_sample)
        heads, mask = _mask(s, spec, k_mask, rate)
        agent, info = dqn.update(agent, batch, mask, spec.network.apply, spec.optimizer, heads)
        return agent, (info["loss"], info["q_mean"])

    agent, (loss, q) = jax.lax.scan(one, agent, jax.random.split(key, s.updates_per_iter))
    return agent, loss.mean(), q.mean()


def _skip(agent: dqn.AgentState, rate: Array, replay: Any, key: Array) -> tuple[dqn.AgentState, Array, Array]:
    nan = jnp.full((), jnp.nan, jnp.float32)  # made here: a branch of cond_any closes over no traced value
    return agent, nan, nan


def _learn(s: _Setup, state: TrainState, replay: Any, keys: _Keys) -> tuple[dict, dict[str, LearnMetrics]]:
    """Update every learning agent that is due, then sync targets that are due."""
    c = state.counters
    steps_after = c.env_steps + s.config.env.num_envs
    warm = (steps_after >= s.config.train.learning_starts) & ((c.iterations % s.update_period) == 0)
    period = s.config.train.target_period
    sync = (steps_after // period) > (c.env_steps // period)
    agents, metrics = {}, {}
    for spec in s.learners:
        due = warm & _can_sample(s, spec, replay)
        # cond_any, not lax.cond: under the seeds' vmap an update that is due for no seed is not computed
        agent, loss, q = cond_any(due, lambda a, r, rp, k, spec=spec: _updates(s, spec, a, r, rp, k), _skip,
                                  state.agents[spec.name], state.hparams[spec.name].mask_rate, replay,
                                  keys.learn[spec.actor_id])
        agents[spec.name] = dqn.maybe_sync_target(agent, sync)
        metrics[spec.name] = LearnMetrics(loss, q, due.astype(jnp.float32))
    return agents, metrics


def _risk(spec: build.AgentSpec, turn: rollout.Turn) -> RiskMetrics:
    """``spec``'s risk diagnostics this iteration: the turn's probe where ``spec`` acted, else NaN."""
    acted = (turn.actors == spec.actor_id)
    keep = lambda x: jnp.where(acted, x, jnp.nan).astype(jnp.float32)  # noqa: E731
    return RiskMetrics(keep(turn.probe.term), keep(turn.probe.gap), keep(turn.probe.flip))


def _iteration(s: _Setup, state: TrainState, _) -> tuple[TrainState, ChunkMetrics]:
    """One iteration of Algorithm 1 for all envs: act, step, store, learn, count."""
    keys = _split(state.rng)
    turn = _turn(s, state, keys)
    replay = _store(s, state.replay, state.env_state, turn)
    agents, learned = _learn(s, state, replay, keys)
    first = turn.state.info["first"] > 0  # new episodes draw new acting heads (per env, per agent)
    heads = {a.name: jnp.where(first, _draw_heads(s, a, keys.heads), state.heads[a.name]) for a in s.learners}
    met = turn.state.metrics
    episode = rollout.add_step(state.episode, met, (turn.actors != schedule.NO_ACTOR).astype(jnp.float32))
    episode, ended = rollout.finish_episodes(episode, turn.state.done)
    c = state.counters
    counters = Counters(
        env_steps=c.env_steps + s.config.env.num_envs,
        iterations=c.iterations + 1,
        episodes=c.episodes + jnp.sum(turn.state.done > 0).astype(jnp.int32),
        actor_steps=c.actor_steps + jnp.sum(turn.actors[:, None] == jnp.arange(3), axis=0, dtype=jnp.int32),
    )
    new_state = TrainState(turn.state, replay, agents, heads, episode, counters, state.hparams, keys.rng)
    out = ChunkMetrics(
        episodes_done=jnp.sum(turn.state.done.astype(jnp.float32)),
        ended=jax.tree.map(jnp.sum, ended),
        step_reward=jnp.mean(met["reward"]), damage=jnp.sum(met["damage"]), learn=learned,
        risk={a.name: _risk(a, turn) for a in s.learners if a.config.num_heads > 1},
    )
    return new_state, out


def make_train(config: Config, *, max_traces: int = 1, agents: build.Agents | None = None) -> TrainFns:
    """Build the pure ``init`` and ``train_chunk`` functions for ``config``.

    Args:
      config: a validated :class:`~rararl_jax.config.Config`.
      max_traces: how often ``train_chunk`` may be traced before it raises
        (the retrace guard; raise it when deliberately jitting it in several ways).
      agents: the agents to train instead of :func:`rararl_jax.build.agents`
        (e.g. a fixed scripted protagonist, :func:`rararl_jax.build.fixed_spec`,
        with the config's learned adversary).

    Returns:
      :class:`TrainFns`.
    """
    s = _setup(config, agents)
    traces = [0]

    def train_chunk(state: TrainState) -> tuple[TrainState, ChunkMetrics]:
        # Retrace guard (like chex.assert_max_traces, but per make_train call):
        # a chunk is traced once per trainer; a second trace means shapes or
        # static values changed between calls and every chunk would recompile.
        traces[0] += 1
        if traces[0] > max_traces:
            raise RuntimeError(
                f"train_chunk was traced {traces[0]} times (max {max_traces}): its input "
                "shapes/dtypes changed between calls, which recompiles every chunk"
            )
        return jax.lax.scan(lambda st, x: _iteration(s, st, x), state, None, length=config.chunk_iters)

    return TrainFns(lambda key, hparams=None: init(s, key, hparams), train_chunk, s.agents, lambda: traces[0])


def summarize_chunk(metrics: ChunkMetrics) -> dict[str, float]:
    """Reduce one chunk's per-iteration metrics (host NumPy arrays) to scalars.

    Per-episode means are over the episodes that ended during the chunk
    (NaN if none did); losses are means over the iterations that updated
    (NaN for an agent that did not learn).
    """
    import numpy as np

    m = jax.tree.map(np.asarray, metrics)
    eps = float(m.episodes_done.sum())
    per_ep = lambda x: float(x.sum() / eps) if eps else float("nan")  # noqa: E731
    nanmean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")  # noqa: E731
    out = {
        "episodes": int(eps),
        "episode_return": per_ep(m.ended.reward),
        "total_progress": per_ep(m.ended.total_progress),
        "pure_progress": per_ep(m.ended.pure_progress),
        "catastrophe": per_ep(m.ended.catastrophe),
        "episode_length": per_ep(m.ended.length),
        "step_reward": float(m.step_reward.mean()),
        "damage": float(m.damage.sum()),
    }
    for key, field in (("loss", "loss"), ("q", "q")):
        for name in AGENT_NAMES:
            out[f"{name}_{key}"] = nanmean(getattr(m.learn[name], field)) if name in m.learn else float("nan")
    out.update(risk_summary(m.risk))
    return out


#: The risk diagnostics of a metrics row, ``AGENT_KEY`` (issue 28): how each is reduced over its steps.
RISK_KEYS = ("risk_term", "action_gap", "risk_flip")


def risk_summary(risk: dict) -> dict[str, float]:
    """``{AGENT_risk_term, AGENT_action_gap, AGENT_risk_flip}`` of one chunk's :class:`RiskMetrics`.

    Over the agent's own acting steps (every env): the median of lambda Var_k of the chosen
    action, the median action gap, and the share of greedy choices the risk term changed. NaN
    for an agent without k > 1 heads, or one that did not act in the chunk.
    """
    import numpy as np

    out = {}
    for name in AGENT_NAMES:
        r = risk.get(name)
        acted = None if r is None else np.isfinite(np.asarray(r.term))
        if acted is None or not acted.any():
            out.update({f"{name}_{k}": float("nan") for k in RISK_KEYS})
            continue
        out[f"{name}_risk_term"] = float(np.median(np.asarray(r.term)[acted]))
        out[f"{name}_action_gap"] = float(np.median(np.asarray(r.gap)[acted]))
        out[f"{name}_risk_flip"] = float(np.mean(np.asarray(r.flip)[acted]))
    return out


__all__ = ["AGENT_NAMES", "ChunkMetrics", "Counters", "LearnMetrics", "RISK_KEYS", "RiskMetrics", "TrainFns",
           "TrainState", "init", "make_train", "risk_summary", "summarize_chunk"]

if __name__ == "__main__":  # ``python -m rararl_jax.train``: the CLI is rararl_jax.train_cli
    from rararl_jax.cliutil import exit_with
    from rararl_jax.train_cli import main

    exit_with(main)
