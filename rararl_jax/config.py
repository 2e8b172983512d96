"""Experiment configuration: frozen dataclasses, YAML loading, overrides, validation.

A run is described by one :class:`Config`, built in three layers:

1. the dataclass defaults below, which are the paper's hyperparameters
   (Pan et al. 2019, Sec. V-B);
2. ``configs/NAME.yaml``: one of the six algorithm configurations
   (``dqn`` ... ``bsdqnadvriskaverse``) or a reference configuration
   (``advscripted``: an adversary trained against the scripted driver), which
   set algorithm fields only;
3. ``configs/scales/SCALE.yaml``: a scale preset (``paper``, ``paper_state``,
   ``cpu``, ``smoke``) that changes sizes only (step counts, number of envs, replay
   size, observation type, network width), never the algorithm;

and finally ``--set section.key=value`` overrides. Every layer is validated
the same way: unknown sections or keys and wrong types raise
:class:`ConfigError` with one line naming the key and what is allowed. How one
layer is read and applied (YAML, ``--set`` parsing, the checked update) is
:mod:`rararl_jax.config_layers`; the checks of values that a field's type
cannot express are :mod:`rararl_jax.config_checks`.

All step counts count environment steps summed over the parallel envs, as the
paper's single env counted them (DESIGN.md Sec. 5).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import typing
from pathlib import Path
from typing import Any, Mapping

import yaml

from rararl_jax.config_checks import ConfigError, validate
from rararl_jax.config_layers import apply_updates, parse_override, read_yaml, to_dict  # the last two re-exported

CONFIG_NAMES = (
    "dqn",
    "bsdqn",
    "bsdqnrand",
    "bsdqnrandriskaverse",
    "bsdqnadv",
    "bsdqnadvriskaverse",
)
#: Reference configurations: trained like the six, but not the paper's (e.g. an adversary against the scripted driver).
REFERENCE_CONFIGS = ("advscripted",)
SCALE_NAMES = ("paper", "paper_state", "cpu", "smoke")

CONFIG_DIR = importlib.resources.files("rararl_jax.configs")
"""The YAML files: the repository's ``configs/``, installed as the package ``rararl_jax.configs``."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Simulator settings (see rararl_jax.env and docs/env.md)."""

    track: str = "michigan"
    """Track name (``rararl_jax.env.TRACK_NAMES``)."""
    obs_type: str = "pixels"
    """``pixels`` (uint8 [84, 84, 12], 4 stacked RGB frames) or ``state`` (float vector)."""
    view: str = "first_person"
    """Camera of the pixel observation: ``first_person`` or ``top_down``."""
    max_steps: int = 1000
    """Episode length limit (truncation)."""
    num_envs: int = 16
    """Parallel environments stepped in lockstep (vmapped)."""


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """One ensemble-DQN learner (protagonist or adversary), paper Sec. IV."""

    num_heads: int = 10
    """k, the number of Q heads (``dqn`` uses 1)."""
    risk_lambda: float = 0.0
    """lambda in eq:computeq1 / eq:computeq2: protagonist Q - lambda Var, adversary Q + lambda Var."""
    learning_rate: float = 1e-4
    """Adam learning rate."""
    adam_eps: float = 1e-8
    """Adam's epsilon (a stabiliser: a larger one damps the steps of parameters whose gradients are small)."""
    max_grad_norm: float = 0.0
    """Clip each update's gradient to this global norm before Adam (a stabiliser, not part of the
    paper's algorithm); 0 = off."""
    mask_rate: float = 1.0
    """Poisson rate of the bootstrap mask (1.0 = true bootstrap; the paper's literal q is 0.03)."""
    heads_per_update: int = 5
    """How many of the k heads one update trains (a random subset per update)."""
    mlp_features: tuple[int, ...] = (256, 256)
    """Hidden sizes of the MLP torso used for ``state`` observations."""
    hidden: int = 512
    """Width of the dense layer after the torso."""
    layer_norm: bool = False
    """LayerNorm before each ReLU of the MLP torso and the dense layer after it (``state``
    observations only; a stabiliser, not part of the paper's algorithm)."""
    dueling: bool = False
    """Each head as value + advantage, Q = V + A - mean A (Wang et al. 2016): the network's
    parameterisation only; the loss and targets are the paper's."""
    head_hidden: int = 0
    """Width of a hidden Dense of each head's own (Osband et al. 2016); 0: linear heads."""


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """The turn schedule Xi (xi, m, n), paper Sec. IV-C."""

    perturbation: str = "none"
    """Who takes the perturbation turns: ``none``, ``random`` or ``adversary`` (learned)."""
    protagonist: str = "learned"
    """Who takes the protagonist's turns: ``learned`` (an ensemble DQN) or ``scripted`` (the fixed
    scripted limit driver, ``rararl_jax.env.scripted_driver``, which never learns)."""
    xi: int = 550_000
    """Env steps during which only the protagonist acts."""
    m: int = 10
    """Protagonist steps per cycle after xi."""
    n: int = 1
    """Perturbation steps per cycle after xi."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training loop sizes and DQN hyperparameters (paper Sec. V-B)."""

    total_steps: int = 1_500_000
    """Env steps (summed over envs) to train for."""
    batch_size: int = 32
    gamma: float = 0.99
    replay_capacity: int = 100_000
    """Transitions held per learning agent (each agent's own; the paper's 100k per DQN)."""
    frame_capacity: int = 0
    """Frames held in the shared frame ring, summed over envs; 0: as many as every agent's
    ``replay_capacity`` transitions need (``build.frame_slots``). A smaller ring caps how many of
    its transitions an agent can sample (never a transition whose frames are gone)."""
    learning_starts: int = 10_000
    """Env steps before the first update."""
    train_every: int = 4
    """One batch update per learning agent per this many env steps."""
    target_period: int = 1000
    """Env steps between target-network syncs."""
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_begin: int = 10_000
    """Env step at which the protagonist's epsilon starts to decay."""
    eps_finish: int = 500_000
    """Env step at which the protagonist's epsilon reaches eps_end."""
    adversary_eps_begin: int = 10_000
    """The adversary's eps_begin, on its own clock: env steps since its first turn (xi)."""
    adversary_eps_finish: int = 500_000
    """The adversary's eps_finish on its own clock; xi + this must be <= total_steps."""
    chunk_steps: int = 20_000
    """Env steps per jitted ``train_chunk`` call (one progress line and checkpoint per chunk)."""
    snapshot_every: int = 50_000
    """Env steps between policy-only snapshots (for evaluation curves)."""
    keep_checkpoints: int = 2
    """How many full resumable checkpoints to keep."""
    checkpoint_every: int = 0
    """Env steps between full checkpoints (0: after every chunk). The last chunk and a
    Ctrl-C always save. A pixel checkpoint holds the whole replay (~2 GB per seed), so
    the ``paper`` preset saves every 100k steps."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluation under the three test conditions (paper Sec. V-C)."""

    episodes: int = 10
    """Episodes per condition and seed (vmapped)."""
    max_steps: int = 1000
    """Episode length at test time."""
    perturb_every: int = 10
    """One perturbation action after every this many protagonist actions."""
    average_snapshots: int = 1
    """The policy evaluated at a snapshot is the weight average of this many consecutive
    snapshots ending at it (stochastic weight averaging: Izmailov et al. 2018; in deep RL,
    Nikishin et al. 2018), fewer where the run has fewer; 1: the snapshot itself. Every learned
    network that is evaluated (protagonists, trained adversaries) is read this way. Training
    does not change (docs/evaluation.md)."""
    risk_term_at_test: bool = False
    """How evaluated networks act. False (the paper's Sec. IV-B, "at test time, the mean value
    Q~(s,a) is used for selecting actions"): greedy on the head mean alone. True: on the head mean
    with the training risk term, Q~ - lambda Var for the protagonist (eq:computeq1) and
    Q~ + lambda Var for a learned adversary (eq:computeq2). Where lambda = 0 both are the same."""


@dataclasses.dataclass(frozen=True)
class Config:
    """A whole experiment."""

    name: str = "bsdqnadvriskaverse"
    scale: str = "paper"
    seed: int = 0
    env: EnvConfig = EnvConfig()
    protagonist: AgentConfig = AgentConfig()
    adversary: AgentConfig = AgentConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()

    @property
    def learns_adversary(self) -> bool:
        """True when a learned adversary takes the perturbation turns."""
        return self.schedule.perturbation == "adversary"

    @property
    def learns_protagonist(self) -> bool:
        """True when the protagonist is a learning ensemble DQN (not the scripted driver)."""
        return self.schedule.protagonist == "learned"

    @property
    def perturbs(self) -> bool:
        """True when the turn schedule hands out perturbation turns at all."""
        return self.schedule.perturbation != "none"

    @property
    def horizon(self) -> int:
        """Longest gap between two own actions of one agent, plus one (replay look-ahead)."""
        return self.schedule.m + self.schedule.n + 1

    @property
    def chunk_iters(self) -> int:
        """Scan iterations per ``train_chunk`` call."""
        return max(1, self.train.chunk_steps // self.env.num_envs)

    @property
    def num_chunks(self) -> int:
        """Chunks needed to reach ``train.total_steps``."""
        per_chunk = self.chunk_iters * self.env.num_envs
        return max(1, math.ceil(self.train.total_steps / per_chunk))


# Fields a scale preset may set: sizes only, never the algorithm.
SCALE_KEYS = frozenset(
    {
        "env.obs_type",
        "env.view",
        "env.max_steps",
        "env.num_envs",
        "protagonist.mlp_features",
        "protagonist.hidden",
        "adversary.mlp_features",
        "adversary.hidden",
        "protagonist.layer_norm",
        "adversary.layer_norm",
        "protagonist.dueling",
        "adversary.dueling",
        "protagonist.head_hidden",
        "adversary.head_hidden",
        "protagonist.adam_eps",
        "adversary.adam_eps",
        "protagonist.max_grad_norm",
        "adversary.max_grad_norm",
        "schedule.xi",
        "train.total_steps",
        "train.replay_capacity",
        "train.learning_starts",
        "train.target_period",
        "train.frame_capacity",
        "train.eps_begin",
        "train.eps_finish",
        "train.adversary_eps_begin",
        "train.adversary_eps_finish",
        "train.chunk_steps",
        "train.snapshot_every",
        "train.checkpoint_every",
        "train.batch_size",
        "eval.episodes",
        "eval.max_steps",
        "eval.average_snapshots",
    }
)


def load_config(name: str, scale: str = "paper", overrides: typing.Sequence[str] = (),
                seed: int | None = None) -> Config:
    """Build the validated :class:`Config` for ``name`` at ``scale`` with ``--set`` overrides.

    Args:
      name: one of :data:`CONFIG_NAMES` or :data:`REFERENCE_CONFIGS`.
      scale: one of :data:`SCALE_NAMES`.
      overrides: strings ``section.key=value``.
      seed: if given, replaces ``seed``.

    Raises:
      ConfigError: unknown name, scale, key, wrong type or impossible value.
    """
    if name not in CONFIG_NAMES + REFERENCE_CONFIGS:
        raise ConfigError(f"unknown config '{name}'; allowed: {', '.join(CONFIG_NAMES + REFERENCE_CONFIGS)}")
    if scale not in SCALE_NAMES:
        raise ConfigError(f"unknown scale '{scale}'; allowed: {', '.join(SCALE_NAMES)}")
    config = Config(name=name, scale=scale)
    algo = read_yaml(CONFIG_DIR / f"{name}.yaml")
    config = apply_updates(config, algo, source=f"configs/{name}.yaml")
    preset = read_yaml(CONFIG_DIR / "scales" / f"{scale}.yaml")
    config = apply_updates(config, preset, source=f"configs/scales/{scale}.yaml", allowed=SCALE_KEYS)
    for text in overrides:
        config = apply_updates(config, parse_override(text), source=f"--set {text}")
    if seed is not None:
        config = dataclasses.replace(config, seed=seed)
    return validate(config)


def override(config: Config, overrides: typing.Sequence[str]) -> Config:
    """``config`` with ``--set`` strings ``section.key=value`` applied, validated.

    Raises:
      ConfigError: unknown key, wrong type or impossible value.
    """
    for text in overrides:
        config = apply_updates(config, parse_override(text), source=f"--set {text}")
    return validate(config)


def from_dict(data: Mapping[str, Any]) -> Config:
    """Inverse of :func:`to_dict`, validated (used when resuming a run)."""
    return validate(apply_updates(Config(), data, source="saved config"))


def save_config(config: Config, path: str | Path) -> None:
    """Write the resolved config as YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))


def load_saved_config(path: str | Path) -> Config:
    """Read a config written by :func:`save_config`."""
    return from_dict(read_yaml(Path(path)))


__all__ = [
    "AgentConfig",
    "CONFIG_NAMES",
    "Config",
    "ConfigError",
    "EnvConfig",
    "EvalConfig",
    "REFERENCE_CONFIGS",
    "SCALE_NAMES",
    "ScheduleConfig",
    "TrainConfig",
    "load_config",
    "load_saved_config",
    "override",
    "parse_override",
    "save_config",
    "to_dict",
    "from_dict",
    "validate",
]
