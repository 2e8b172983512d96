"""Trained agents read from run directories: a seed's adversary, the lambdas each seed trained with.

:func:`final_adversary` is the perturber of the ``adversarial`` condition (the last snapshot of a
run with a learned adversary, read as ``eval.average_snapshots`` weight average, one seed);
:func:`run_hparams` the per-seed hyperparameters a run saved. :mod:`rararl_jax.evaluate` re-exports
both and :class:`TrainedAgent`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import build
from rararl_jax.config import Config
from rararl_jax.rundir import RunDir, RunError

SCRIPTED_ADVERSARY_NAMES = ("wall_seeker",)  # evaluate.SCRIPTED_ADVERSARIES' keys, named in error messages


class TrainedAgent(NamedTuple):
    """One seed of a trained agent: its run's config, its parameters and the lambda it trained with.

    ``source`` names where it came from (run directory, snapshot step, seed), for
    tables and for the evaluation cache.
    """

    config: Config
    params: Any
    risk_lambda: Any
    source: str = ""


def seed_slice(tree: Any, i: int) -> Any:
    """Seed ``i`` of a pytree whose leaves carry a leading seed axis."""
    return jax.tree.map(lambda x: jnp.asarray(x)[i], tree)


def run_hparams(run: RunDir, config: Config | None = None) -> dict[str, build.AgentHParams]:
    """The hparams each seed of ``run`` trained with, leaves [S] (the saved ones; the config's if none)."""
    config = run.config() if config is None else config
    return run.hparams(build.default_hparams(config), len(run.seeds(config)))


def final_adversary(run_dir: str | Path, seed_index: int = 0) -> TrainedAgent:
    """The trained adversary of a run's last snapshot (one seed), with the lambda that seed trained with.

    Raises:
      RunError: the run's config has no learned adversary.
      FileNotFoundError: ``run_dir`` is not a run directory, or has no snapshots.
    """
    run = RunDir(run_dir)
    config = run.config()
    if not config.learns_adversary:
        raise RunError(f"{run_dir} is a {config.name} run, which has no learned adversary "
                       f"(give a run of a config with schedule.perturbation: adversary, or one of: "
                       f"{', '.join(SCRIPTED_ADVERSARY_NAMES)})")
    snaps = run.snapshot_list()
    step = snaps[-1][0] if snaps else None  # None: load_evaluated raises FileNotFoundError
    params = run.load_evaluated(step, config=config)["adversary"]
    lam = run_hparams(run, config)["adversary"].risk_lambda[seed_index]
    seed = run.seeds(config)[seed_index]
    return TrainedAgent(config, seed_slice(params, seed_index), np.float32(lam),
                        source=f"{config.name} adversary, snapshot {step}"
                               f"{averaged_note(run, step, config.eval.average_snapshots)}, "
                               f"seed {seed} ({Path(run_dir).resolve()})")


def averaged_note(run: RunDir, step: int | None, average: int) -> str:
    """``", weights averaged over snapshots A-B (N)"`` where ``eval.average_snapshots`` averages more than one; else ``""``."""
    if step is None or average <= 1:
        return ""
    steps = run.averaged_steps(step, average)
    return "" if len(steps) == 1 else f", weights averaged over snapshots {steps[0]}-{steps[-1]} ({len(steps)})"


__all__ = ["TrainedAgent", "averaged_note", "final_adversary", "run_hparams", "seed_slice"]
