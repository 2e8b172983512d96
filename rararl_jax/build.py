"""What a config describes, built: the env, the networks, the agents that take turns, their hparams.

The trainer, the evaluator and the benchmarks all build from a
:class:`~rararl_jax.config.Config` through this module, so they cannot
disagree about what a config means.

Agents are data. An :class:`AgentSpec` is the static description of one agent
taking turns: its actor id, its risk sign (-1, risk-averse: eq:computeq1; +1, risk-seeking:
eq:computeq2), its epsilon schedule, and either a network and optimiser (a
learning agent) or a fixed :class:`~rararl_jax.rollout.Actor` (a policy that
acts but never learns: the random perturber, or a scripted driver).
:func:`agents` gives a config's protagonist and perturber. What may differ
between vmapped runs of one program (lambda, the bootstrap rate) is an
:class:`AgentHParams` per learning agent (:func:`default_hparams`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from rararl_jax import rollout, schedule
from rararl_jax.agent import dqn, ensemble, replay as replay_lib
from rararl_jax.agent.network import EnsembleQNetwork
from rararl_jax.config import AgentConfig, Config, ConfigError
from rararl_jax.env import NUM_ACTIONS, DrivingEnv, make_env, scripted_driver

Array = jax.Array


def build_env(config: Config, *, max_steps: int | None = None) -> DrivingEnv:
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
    """The ensemble Q network of one agent: Nature torso for pixels, MLP for states (paper Fig. 2)."""
    return EnsembleQNetwork(
        num_heads=agent.num_heads,
        num_actions=NUM_ACTIONS,
        torso="nature" if obs_type == "pixels" else "mlp",
        mlp_features=tuple(agent.mlp_features),
        hidden=agent.hidden,
        layer_norm=agent.layer_norm,
        dueling=agent.dueling,
        head_hidden=agent.head_hidden,
    )


def describe_network(agent: AgentConfig, obs_type: str) -> str:
    """One line naming the network of :func:`build_network`, e.g. ``MLP [128, 128] + Dense 128, LayerNorm``."""
    torso = "Nature-DQN torso" if obs_type == "pixels" else f"MLP {list(agent.mlp_features)}"
    extras = [name for name, on in (("LayerNorm", agent.layer_norm and obs_type != "pixels"),
                                    ("dueling heads", agent.dueling),
                                    (f"a hidden {agent.head_hidden} per head", agent.head_hidden)) if on]
    return f"{torso} + Dense {agent.hidden}" + "".join(f", {e}" for e in extras) + f", k = {agent.num_heads}"


@dataclasses.dataclass(frozen=True, eq=False)
class AgentSpec:
    """One agent that takes turns, as static data (the trainer and evaluator close over it).

    Attributes:
      name: ``"protagonist"``, ``"adversary"`` or ``"random"`` (:data:`schedule.ACTOR_NAMES`).
      actor_id: ``schedule.PROTAGONIST``, ``ADVERSARY`` or ``RANDOM``.
      risk_sign: ``ensemble.RISK_AVERSE`` (eq:computeq1) or ``RISK_SEEKING`` (eq:computeq2).
      config: the agent's config section (learning agents).
      network, optimizer: the ensemble Q network and its Adam (learning agents).
      epsilon: the exploration schedule (learning agents).
      policy: a fixed :class:`~rararl_jax.rollout.Actor` for an agent that acts
        but does not learn (then ``network`` is None).
    """

    name: str
    actor_id: int
    risk_sign: float = ensemble.RISK_AVERSE
    config: AgentConfig | None = None
    network: EnsembleQNetwork | None = None
    optimizer: optax.GradientTransformation | None = None
    epsilon: schedule.Epsilon | None = None
    policy: rollout.Actor | None = None

    @property
    def learns(self) -> bool:
        """Whether this agent has a network that trains (else it acts by ``policy``)."""
        return self.network is not None


class Agents(NamedTuple):
    """The two sides of schedule Xi: the protagonist and the perturber (None: no perturbation)."""

    protagonist: AgentSpec
    perturber: AgentSpec | None

    @property
    def learners(self) -> tuple[AgentSpec, ...]:
        """The learning agents, protagonist first."""
        return tuple(a for a in self if a is not None and a.learns)


def learner_spec(config: Config, actor_id: int) -> AgentSpec:
    """The learning protagonist (``PROTAGONIST``) or adversary (``ADVERSARY``) of ``config``."""
    name = schedule.ACTOR_NAMES[actor_id]
    agent = getattr(config, name)
    t = config.train
    if actor_id == schedule.ADVERSARY:  # its own clock: env steps since its first turn, xi
        epsilon = schedule.Epsilon(t.eps_start, t.eps_end, t.adversary_eps_begin, t.adversary_eps_finish,
                                   config.schedule.xi)
    else:
        epsilon = schedule.Epsilon(t.eps_start, t.eps_end, t.eps_begin, t.eps_finish)
    return AgentSpec(
        name=name, actor_id=actor_id,
        risk_sign=ensemble.RISK_SEEKING if actor_id == schedule.ADVERSARY else ensemble.RISK_AVERSE,
        config=agent, network=build_network(agent, config.env.obs_type),
        optimizer=dqn.make_optimizer(agent.learning_rate, agent.adam_eps, agent.max_grad_norm),
        epsilon=epsilon,
    )


def agents(config: Config) -> Agents:
    """The config's protagonist (learning, or the fixed scripted driver) and perturber (a learning
    adversary, the random one, or None)."""
    perturber = {
        "none": None,
        "random": AgentSpec("random", schedule.RANDOM, policy=rollout.random_actor()),
        "adversary": learner_spec(config, schedule.ADVERSARY),
    }[config.schedule.perturbation]
    if config.learns_protagonist:
        protagonist = learner_spec(config, schedule.PROTAGONIST)
    else:
        protagonist = fixed_spec(schedule.PROTAGONIST, rollout.scripted_actor(scripted_driver, build_env(config)))
    return Agents(protagonist, perturber)


def fixed_spec(actor_id: int, policy: rollout.Actor) -> AgentSpec:
    """An agent that acts by ``policy`` and never learns (e.g. the scripted driver as protagonist)."""
    return AgentSpec(schedule.ACTOR_NAMES[actor_id], actor_id, policy=policy)


@flax.struct.dataclass
class AgentHParams:
    """One learning agent's sweepable values (float32 scalars, or [S] with a seed axis)."""

    risk_lambda: Array
    """lambda of eq:computeq1 / eq:computeq2."""
    mask_rate: Array
    """Poisson rate of the bootstrap mask."""


def default_hparams(config: Config, specs: Agents | None = None) -> dict[str, AgentHParams]:
    """``{name: AgentHParams}`` of every learning agent, from the config."""
    specs = agents(config) if specs is None else specs
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return {a.name: AgentHParams(f(a.config.risk_lambda), f(a.config.mask_rate)) for a in specs.learners}


def own_share(config: Config, actor_id: int) -> float:
    """The share of env steps on which ``actor_id`` acts once perturbations run (schedule Xi)."""
    m, n = config.schedule.m, config.schedule.n
    if actor_id == schedule.PROTAGONIST:
        return m / (m + n) if config.perturbs else 1.0
    return n / (m + n)


def frame_slots(config: Config, specs: Agents | None = None, stack: int = 1) -> int:
    """Frame-ring slots per env: ``train.frame_capacity // num_envs``, or (0) as many as the learning
    agent that acts least needs to keep its whole ``replay_capacity`` (``replay.frames_needed``)."""
    n = config.env.num_envs
    if config.train.frame_capacity:
        return config.train.frame_capacity // n
    specs = agents(config) if specs is None else specs
    return max(replay_lib.frames_needed(config.train.replay_capacity, own_share(config, a.actor_id), n,
                                        config.horizon, stack) for a in specs.learners)


def build_replay(config: Config, env: Any, specs: Agents | None = None) -> replay_lib.Replay:
    """The replay for ``config``'s envs and learning agents: a shared frame ring (one frame per env
    step, stacks at sample time) and a ring of ``replay_capacity`` transitions per learning agent."""
    specs = agents(config) if specs is None else specs
    probe = jax.eval_shape(env.reset, jax.random.key(0))
    frame_spec = jax.eval_shape(env.frame, probe)
    stack = probe.obs.shape[-1] // frame_spec.shape[-1] if config.env.obs_type == "pixels" else 1
    return replay_lib.make_replay(
        num_envs=config.env.num_envs,
        frame_slots=frame_slots(config, specs, stack),
        capacity=config.train.replay_capacity,
        agents=tuple(a.actor_id for a in specs.learners),
        frame_shape=tuple(frame_spec.shape),
        frame_dtype=frame_spec.dtype,
        stack=stack,
        horizon=config.horizon,
        gamma=config.train.gamma,
        batch_size=config.train.batch_size,
    )
