"""Checks of configuration values: the one-line :class:`ConfigError`, field coercion, and
:func:`validate`, which checks what each field's type cannot express.

Kept apart from :mod:`rararl_jax.config` (the dataclasses, YAML layers and ``--set``
overrides) so that each stays small; it works on any object with the
:class:`~rararl_jax.config.Config` attributes and imports nothing of the package.
"""

from __future__ import annotations

import typing
from typing import Any


class ConfigError(ValueError):
    """A configuration problem, described in one line."""


# Allowed values of the string fields, checked on every load.
CHOICES = {
    "env.obs_type": ("pixels", "state"),
    "env.view": ("first_person", "top_down"),
    "schedule.perturbation": ("none", "random", "adversary"),
    "schedule.protagonist": ("learned", "scripted"),
}


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true/false"
    return "a list of integers"


def coerce(key: str, tp: Any, value: Any) -> Any:
    """Check ``value`` against the field type ``tp``; return it in canonical form."""
    bad = ConfigError(f"config key '{key}' must be {_type_name(tp)}, got {value!r}")
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad
        allowed = CHOICES.get(key)
        if allowed is not None and value not in allowed:
            raise ConfigError(f"config key '{key}' must be one of {', '.join(allowed)}; got {value!r}")
        return value
    if typing.get_origin(tp) is tuple:
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise bad
        return tuple(value)
    raise TypeError(f"unsupported config field type {tp!r} for {key}")  # pragma: no cover


def validate(config):
    """Check values that each field's type cannot express; return ``config``.

    Raises:
      ConfigError: naming the first offending key.
    """
    _check_agents(config)
    _check_signs(config)
    _check_schedules(config)
    _check_turns(config)
    _check_sizes(config)
    return config


def _check_agents(config) -> None:
    for agent in ("protagonist", "adversary"):
        a = getattr(config, agent)
        if a.heads_per_update > a.num_heads:
            raise ConfigError(
                f"config key '{agent}.heads_per_update' must be <= {agent}.num_heads "
                f"({a.num_heads}); got {a.heads_per_update}"
            )
        for key in ("learning_rate", "mask_rate", "adam_eps"):
            if getattr(a, key) <= 0:
                raise ConfigError(f"config key '{agent}.{key}' must be > 0; got {getattr(a, key)}")
        if a.max_grad_norm < 0:
            raise ConfigError(f"config key '{agent}.max_grad_norm' must be >= 0 (0 = off); got {a.max_grad_norm}")
        if a.risk_lambda < 0:
            raise ConfigError(f"config key '{agent}.risk_lambda' must be >= 0; got {a.risk_lambda}")


def _check_signs(config) -> None:
    """Counts and sizes that must be positive, and those that must not be negative."""
    positive = [f"env.{k}" for k in ("max_steps", "num_envs")] + ["schedule.m"]
    positive += [f"train.{k}" for k in ("total_steps", "batch_size", "replay_capacity", "train_every",
                                        "target_period", "chunk_steps", "snapshot_every", "keep_checkpoints")]
    positive += [f"eval.{k}" for k in ("episodes", "max_steps", "perturb_every", "average_snapshots")]
    positive += [f"{a}.{k}" for a in ("protagonist", "adversary") for k in ("num_heads", "heads_per_update", "hidden")]
    values = {key: _get(config, key) for key in positive}
    for agent in ("protagonist", "adversary"):
        for i, width in enumerate(getattr(config, agent).mlp_features):
            values[f"{agent}.mlp_features[{i}]"] = width
    for key, value in values.items():
        if value <= 0:
            raise ConfigError(f"config key '{key}' must be > 0; got {value}")
    nonneg = ["seed", "schedule.xi", "schedule.n", "protagonist.head_hidden", "adversary.head_hidden"] + [
        f"train.{k}" for k in ("learning_starts", "eps_begin", "adversary_eps_begin", "frame_capacity",
                               "checkpoint_every")]
    for key in nonneg:
        if _get(config, key) < 0:
            raise ConfigError(f"config key '{key}' must be >= 0; got {_get(config, key)}")


def _get(config, key: str):
    obj = config
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _check_schedules(config) -> None:
    """Perturbation turns, the discount, and both epsilon schedules."""
    if config.perturbs and config.schedule.n == 0:
        raise ConfigError("config key 'schedule.n' must be > 0 when schedule.perturbation is not none")
    if not 0.0 < config.train.gamma <= 1.0:
        raise ConfigError(f"config key 'train.gamma' must be in (0, 1]; got {config.train.gamma}")
    for key in ("eps_start", "eps_end"):
        value = getattr(config.train, key)
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"config key 'train.{key}' must be in [0, 1]; got {value}")
    for prefix in ("", "adversary_"):
        begin, finish = getattr(config.train, f"{prefix}eps_begin"), getattr(config.train, f"{prefix}eps_finish")
        if finish <= begin:
            raise ConfigError(
                f"config key 'train.{prefix}eps_finish' must be > train.{prefix}eps_begin ({begin}); got {finish}"
            )


def _check_turns(config) -> None:
    """Who learns, and the adversary's exploration ending inside the run (its clock starts at xi)."""
    if not config.learns_protagonist and not config.learns_adversary:
        raise ConfigError("config key 'schedule.protagonist' is scripted, so schedule.perturbation must be "
                          "adversary (a learned adversary): otherwise nothing learns")
    xi, total, finish = config.schedule.xi, config.train.total_steps, config.train.adversary_eps_finish
    if config.learns_adversary and xi < total and xi + finish > total:
        raise ConfigError(
            f"config key 'train.adversary_eps_finish' ({finish}) counts env steps from the adversary's first "
            f"turn (schedule.xi = {xi}) and must end inside the run: at most train.total_steps - xi = {total - xi}"
        )


def _check_sizes(config) -> None:
    """Envs against the update period, the frame ring, and the batch against the replay."""
    n = config.env.num_envs
    if n % config.train.train_every and config.train.train_every % n:
        raise ConfigError(
            f"config key 'env.num_envs' ({n}) must be a multiple or a divisor of "
            f"train.train_every ({config.train.train_every})"
        )
    frames = config.train.frame_capacity
    if frames and frames // n < 4 * config.horizon + 8:
        raise ConfigError(
            f"config key 'train.frame_capacity' ({frames}) is too small for {n} envs: "
            f"need 0 (derived) or at least {(4 * config.horizon + 8) * n}"
        )
    if config.train.batch_size > config.train.replay_capacity:
        raise ConfigError("config key 'train.batch_size' must be <= train.replay_capacity")
