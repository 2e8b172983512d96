"""The two-agent RARARL trainer as one jitted ``jax.lax.scan`` (DESIGN.md Sec. 5).

``make_train(config)`` closes over everything static (the env, the networks,
the replay layout, the optimizer) and returns pure functions:

* ``init(key, hparams=None) -> TrainState``: envs reset, replay empty, both
  agents initialised, counters at zero;
* ``train_chunk(state) -> (state, ChunkMetrics)``: ``config.chunk_iters``
  iterations of one ``jax.lax.scan``. Each iteration picks the acting agent
  from the schedule Xi, acts for all envs (vmapped), steps the envs (next-step
  auto-reset), writes replay, updates each learning agent when due (one
  batch update per agent per ``train.train_every`` env steps overall), syncs
  targets when due, and accumulates metrics. No host round trip inside.

The host loop (``run``) lives in :mod:`rararl_jax.runner`; the CLI
(``python -m rararl_jax.train``) only parses arguments and calls it.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from rararl_jax import rollout, schedule
from rararl_jax.agent import dqn, ensemble, replay as replay_lib
from rararl_jax.agent.network import EnsembleQNetwork
from rararl_jax.config import AgentConfig, Config, ConfigError
from rararl_jax.env import AutoReset, NUM_ACTIONS, make_env

Array = jax.Array


@flax.struct.dataclass
class HParams:
    """Values that may differ between vmapped runs (sweepable without recompiling)."""

    protagonist_lambda: Array
    adversary_lambda: Array
    protagonist_mask_rate: Array
    adversary_mask_rate: Array


@flax.struct.dataclass
class Counters:
    """Step and update counts (int32 scalars)."""

    env_steps: Array
    iterations: Array
    protagonist_steps: Array
    adversary_steps: Array
    random_steps: Array
    protagonist_updates: Array
    adversary_updates: Array
    episodes: Array


@flax.struct.dataclass
class EpisodeStats:
    """Running sums of the current episode, per env [N]."""

    reward: Array
    total_progress: Array
    pure_progress: Array
    catastrophe: Array
    length: Array


@flax.struct.dataclass
class TrainState:
    """The scan carry: everything a run needs to continue bit for bit."""

    env_state: Any
    replay: Any
    protagonist: dqn.AgentState
    adversary: dqn.AgentState
    heads: Array  # [N, 2] int32: the episode's drawn head, protagonist and adversary
    episode: EpisodeStats
    counters: Counters
    hparams: HParams
    rng: Array


@flax.struct.dataclass
class ChunkMetrics:
    """Per-iteration outputs of one chunk (leading axis: iterations)."""

    episodes_done: Array
    ep_return: Array  # sums over the episodes that ended this iteration
    ep_total_progress: Array
    ep_pure_progress: Array
    ep_catastrophe: Array
    ep_length: Array
    step_reward: Array
    damage: Array
    protagonist_loss: Array
    adversary_loss: Array
    protagonist_q: Array
    adversary_q: Array
    protagonist_updated: Array
    adversary_updated: Array


class TrainFns(NamedTuple):
    """What :func:`make_train` returns."""

    init: Callable[..., TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, ChunkMetrics]]
    network_protagonist: EnsembleQNetwork
    network_adversary: EnsembleQNetwork
    env: Any
    replay: Any
    trace_count: Callable[[], int]


def build_env(config: Config, *, max_steps: int | None = None):
    """The config's env (without auto-reset); a bad track name becomes a ConfigError."""
    try:
        return make_env(
            track=config.env.track,
            obs_type=config.env.obs_type,
            view=config.env.view,
            max_steps=max_steps or config.env.max_steps,
        )
    except ValueError as err:
        raise ConfigError(f"config key 'env': {err}") from None


def build_network(agent: AgentConfig, obs_type: str) -> EnsembleQNetwork:
    """The ensemble Q network of one agent."""
    return EnsembleQNetwork(
        num_heads=agent.num_heads,
        num_actions=NUM_ACTIONS,
        torso="nature" if obs_type == "pixels" else "mlp",
        mlp_features=tuple(agent.mlp_features),
        hidden=agent.hidden,
    )


def default_hparams(config: Config) -> HParams:
    """The config's sweepable values as float32 scalars."""
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return HParams(
        protagonist_lambda=f(config.protagonist.risk_lambda),
        adversary_lambda=f(config.adversary.risk_lambda),
        protagonist_mask_rate=f(config.protagonist.mask_rate),
        adversary_mask_rate=f(config.adversary.mask_rate),
    )


def _epsilon(config: Config, step: Array, offset: int) -> Array:
    t = config.train
    return schedule.linear_epsilon(
        step - offset, t.eps_start, t.eps_end, t.eps_begin, t.eps_finish
    )


def make_train(config: Config, *, max_traces: int = 1) -> TrainFns:
    """Build the pure ``init`` and ``train_chunk`` functions for ``config``.

    Args:
      config: a validated :class:`~rararl_jax.config.Config`.
      max_traces: how often ``train_chunk`` may be traced before it raises
        (the retrace guard; raise it when deliberately jitting it in several ways).

    Returns:
      :class:`TrainFns`.
    """
    cfg = config
    n_envs = cfg.env.num_envs
    env = AutoReset(build_env(cfg))
    net_p = build_network(cfg.protagonist, cfg.env.obs_type)
    net_a = build_network(cfg.adversary, cfg.env.obs_type)
    opt_p = dqn.make_optimizer(cfg.protagonist.learning_rate)
    opt_a = dqn.make_optimizer(cfg.adversary.learning_rate)
    learn_adv = cfg.learns_adversary
    perturber = rollout.perturbation_actor(cfg.schedule.perturbation)
    xi, m, n = cfg.schedule.xi, cfg.schedule.m, cfg.schedule.n

    probe = jax.eval_shape(env.reset, jax.random.key(0))
    frame_spec = jax.eval_shape(env.frame, probe)
    pixels = cfg.env.obs_type == "pixels"
    stack = probe.obs.shape[-1] // frame_spec.shape[-1] if pixels else 1
    buffer = replay_lib.make_replay(
        num_envs=n_envs,
        capacity=cfg.train.replay_capacity,
        frame_shape=tuple(frame_spec.shape),
        frame_dtype=frame_spec.dtype,
        stack=stack,
        horizon=cfg.horizon,
        gamma=cfg.train.gamma,
        batch_size=cfg.train.batch_size,
    )
    # One update per learning agent per `train_every` env steps overall.
    updates_per_iter = max(1, n_envs // cfg.train.train_every)
    update_period = max(1, cfg.train.train_every // n_envs)

    def _draw_heads(key: Array) -> Array:
        """Each env's acting head for a new episode: [N, 2] int32 (protagonist, adversary)."""
        kh_p, kh_a = jax.random.split(key)
        return jnp.stack(
            [
                ensemble.draw_heads(kh_p, n_envs, cfg.protagonist.num_heads),
                ensemble.draw_heads(kh_a, n_envs, cfg.adversary.num_heads),
            ],
            axis=1,
        )

    def init(key: Array, hparams: HParams | None = None) -> TrainState:
        k_env, k_p, k_a, k_heads, k_run = jax.random.split(key, 5)
        env_state = jax.vmap(env.reset)(jax.random.split(k_env, n_envs))
        sample_obs = env_state.obs[:1]
        prot = dqn.init_agent(k_p, net_p, sample_obs, opt_p)
        adv = dqn.init_agent(k_a, net_a, sample_obs, opt_a)
        heads = _draw_heads(k_heads)
        zeros_n = jnp.zeros((n_envs,), jnp.float32)
        zero = jnp.zeros((), jnp.int32)
        return TrainState(
            env_state=env_state,
            replay=buffer.init(),
            protagonist=prot,
            adversary=adv,
            heads=heads,
            episode=EpisodeStats(zeros_n, zeros_n, zeros_n, zeros_n, zeros_n),
            counters=Counters(*([zero] * 8)),
            hparams=default_hparams(cfg) if hparams is None else hparams,
            rng=k_run,
        )

    def _mask(key, agent_cfg: AgentConfig, rate):
        b, k = cfg.train.batch_size, agent_cfg.num_heads
        if k == 1:  # vanilla DQN: plain minibatch, no bootstrap weights
            return jnp.ones((b, 1), jnp.float32)
        return ensemble.bootstrap_mask(key, b, k, rate, agent_cfg.heads_per_update)

    def _updates(agent_state, key, replay_state, agent_id, agent_cfg, rate, net, opt):
        """`updates_per_iter` sequential batch updates of one agent."""

        def one(agent_state, key):
            k_sample, k_mask = jax.random.split(key)
            batch = buffer.sample(replay_state, k_sample, agent_id)
            mask = _mask(k_mask, agent_cfg, rate)
            agent_state, info = dqn.update(agent_state, batch, mask, net.apply, opt)
            return agent_state, (info["loss"], info["q_mean"])

        agent_state, (loss, q) = jax.lax.scan(one, agent_state, jax.random.split(key, updates_per_iter))
        return agent_state, loss.mean(), q.mean()

    def _maybe_update(due, agent_state, key, replay_state, agent_id, agent_cfg, rate, net, opt):
        def yes(operand):
            a, k = operand
            return _updates(a, k, replay_state, agent_id, agent_cfg, rate, net, opt)

        def no(operand):
            return operand[0], jnp.float32(jnp.nan), jnp.float32(jnp.nan)

        return jax.lax.cond(due, yes, no, (agent_state, key))

    def _iteration(state: TrainState, _):
        c = state.counters
        rng, k_act_p, k_act_a, k_rand, k_heads, k_up_p, k_up_a = jax.random.split(state.rng, 7)
        env_state = state.env_state
        obs = env_state.obs
        # The schedule counts each env's own steps: xi is given in env steps summed over envs.
        actor = rollout.turn_actor(c.iterations, xi // n_envs, m, n, perturber)

        # --- act -----------------------------------------------------------
        eps_p = _epsilon(cfg, c.env_steps, 0)
        pol_p = rollout.Policy(state.protagonist.params, state.hparams.protagonist_lambda, -1.0)
        if learn_adv:
            eps_a = _epsilon(cfg, c.env_steps, xi)
            pol_a = rollout.Policy(state.adversary.params, state.hparams.adversary_lambda, 1.0)
            actions = jax.lax.cond(
                actor == schedule.ADVERSARY,
                lambda o: rollout.agent_actions(k_act_a, net_a.apply, pol_a, o, state.heads[:, 1], eps_a, False),
                lambda o: rollout.agent_actions(k_act_p, net_p.apply, pol_p, o, state.heads[:, 0], eps_p, False),
                obs,
            )
        else:
            actions = rollout.agent_actions(k_act_p, net_p.apply, pol_p, obs, state.heads[:, 0], eps_p, False)
            if perturber == schedule.RANDOM:
                rand = rollout.random_actions(k_rand, n_envs, NUM_ACTIONS)
                actions = jnp.where(actor == schedule.RANDOM, rand, actions)
        actors = rollout.env_actors(actor, env_state.done)

        # --- env step and replay ------------------------------------------
        next_state = rollout.step_envs(env, env_state, actions)
        replay_state = buffer.add(
            state.replay,
            env.frame(env_state),
            actions,
            next_state.reward,
            next_state.info["terminated"],
            next_state.info["truncated"],
            actors,
            env_state.info["first"],
        )

        # New episodes draw new acting heads (per env, per agent).
        first = next_state.info["first"] > 0
        heads = jnp.where(first[:, None], _draw_heads(k_heads), state.heads)

        # --- episode statistics -------------------------------------------
        met = next_state.metrics
        acted = (actors != schedule.NO_ACTOR).astype(jnp.float32)
        ep = rollout.add_step(state.episode, met, acted)
        ended = next_state.done.astype(jnp.float32)
        ended_sum = lambda x: jnp.sum(x * ended)  # noqa: E731
        ep_out = (ended_sum(ep.reward), ended_sum(ep.total_progress), ended_sum(ep.pure_progress),
                  ended_sum(ep.catastrophe), ended_sum(ep.length))
        keep = 1.0 - ended
        ep = jax.tree.map(lambda x: x * keep, ep)

        # --- updates and target sync --------------------------------------
        steps_after = c.env_steps + n_envs
        warm = steps_after >= cfg.train.learning_starts
        period_ok = (c.iterations % update_period) == 0
        due_p = warm & period_ok & buffer.can_sample(replay_state, schedule.PROTAGONIST)
        prot, loss_p, q_p = _maybe_update(
            due_p, state.protagonist, k_up_p, replay_state, schedule.PROTAGONIST,
            cfg.protagonist, state.hparams.protagonist_mask_rate, net_p, opt_p)
        if learn_adv:
            due_a = warm & period_ok & buffer.can_sample(replay_state, schedule.ADVERSARY)
            adv, loss_a, q_a = _maybe_update(
                due_a, state.adversary, k_up_a, replay_state, schedule.ADVERSARY,
                cfg.adversary, state.hparams.adversary_mask_rate, net_a, opt_a)
        else:
            due_a = jnp.bool_(False)
            adv, loss_a, q_a = state.adversary, jnp.float32(jnp.nan), jnp.float32(jnp.nan)
        period = cfg.train.target_period
        sync = (steps_after // period) > (c.env_steps // period)
        prot = dqn.maybe_sync_target(prot, sync)
        if learn_adv:
            adv = dqn.maybe_sync_target(adv, sync)

        count = lambda who: c_step(actors, who)  # noqa: E731
        counters = Counters(
            env_steps=steps_after,
            iterations=c.iterations + 1,
            protagonist_steps=c.protagonist_steps + count(schedule.PROTAGONIST),
            adversary_steps=c.adversary_steps + count(schedule.ADVERSARY),
            random_steps=c.random_steps + count(schedule.RANDOM),
            protagonist_updates=c.protagonist_updates + due_p.astype(jnp.int32) * updates_per_iter,
            adversary_updates=c.adversary_updates + due_a.astype(jnp.int32) * updates_per_iter,
            episodes=c.episodes + jnp.sum(next_state.done > 0).astype(jnp.int32),
        )
        new_state = TrainState(
            env_state=next_state, replay=replay_state, protagonist=prot, adversary=adv,
            heads=heads, episode=ep, counters=counters, hparams=state.hparams, rng=rng,
        )
        out = ChunkMetrics(
            episodes_done=jnp.sum(ended),
            ep_return=ep_out[0], ep_total_progress=ep_out[1], ep_pure_progress=ep_out[2],
            ep_catastrophe=ep_out[3], ep_length=ep_out[4],
            step_reward=jnp.mean(met["reward"]), damage=jnp.sum(met["damage"]),
            protagonist_loss=loss_p, adversary_loss=loss_a,
            protagonist_q=q_p, adversary_q=q_a,
            protagonist_updated=due_p.astype(jnp.float32),
            adversary_updated=due_a.astype(jnp.float32),
        )
        return new_state, out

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
        return jax.lax.scan(_iteration, state, None, length=cfg.chunk_iters)

    return TrainFns(init, train_chunk, net_p, net_a, env, buffer, lambda: traces[0])


def c_step(actors: Array, who: int) -> Array:
    """How many envs the actor ``who`` acted in this iteration (int32)."""
    return jnp.sum(actors == who).astype(jnp.int32)


def summarize_chunk(metrics: ChunkMetrics) -> dict[str, float]:
    """Reduce one chunk's per-iteration metrics (host NumPy arrays) to scalars.

    Per-episode means are over the episodes that ended during the chunk
    (NaN if none did); losses are means over the iterations that updated.
    """
    import numpy as np

    m = jax.tree.map(np.asarray, metrics)
    eps = float(m.episodes_done.sum())
    per_ep = lambda x: float(x.sum() / eps) if eps else float("nan")  # noqa: E731
    nanmean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")  # noqa: E731
    return {
        "episodes": int(eps),
        "episode_return": per_ep(m.ep_return),
        "total_progress": per_ep(m.ep_total_progress),
        "pure_progress": per_ep(m.ep_pure_progress),
        "catastrophe": per_ep(m.ep_catastrophe),
        "episode_length": per_ep(m.ep_length),
        "step_reward": float(m.step_reward.mean()),
        "damage": float(m.damage.sum()),
        "protagonist_loss": nanmean(m.protagonist_loss),
        "adversary_loss": nanmean(m.adversary_loss),
        "protagonist_q": nanmean(m.protagonist_q),
        "adversary_q": nanmean(m.adversary_q),
    }


def epsilon_at(config: Config, step: int) -> tuple[float, float]:
    """Host-side (protagonist, adversary) epsilon at env step ``step``."""
    return (float(_epsilon(config, jnp.int32(step), 0)),
            float(_epsilon(config, jnp.int32(step), config.schedule.xi)))


def main(argv: list[str] | None = None) -> int:
    """CLI: ``python -m rararl_jax.train --config NAME [--scale S] [--seeds S] ...``."""
    from rararl_jax import cli

    return cli.train_main(argv)


__all__ = [
    "ChunkMetrics",
    "Counters",
    "EpisodeStats",
    "HParams",
    "TrainFns",
    "TrainState",
    "build_env",
    "build_network",
    "default_hparams",
    "epsilon_at",
    "make_train",
    "summarize_chunk",
]

if __name__ == "__main__":
    raise SystemExit(main())
