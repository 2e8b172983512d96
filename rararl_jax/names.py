"""The names the tables, figures and risk report share: configurations, test conditions, labels, colours.

One place for what the reporting modules (:mod:`rararl_jax.report`, :mod:`rararl_jax.paper_table`,
:mod:`rararl_jax.power`, :mod:`rararl_jax.claims`, :mod:`rararl_jax.results`,
:mod:`rararl_jax.curves`, :mod:`rararl_jax.risk`) and the pipeline (:mod:`rararl_jax.reproduce`)
call things and in which order they show them. Pure Python; imports only :mod:`rararl_jax.config`.
"""

from __future__ import annotations

from typing import Iterable

from rararl_jax.config import CONFIG_NAMES

# The paper's six configurations, Table 1's rows in display order (a reference configuration
# such as ``advscripted`` is trained by ``reproduce`` but is an attacker, not a row).
CONFIG_ORDER = tuple(c for c in CONFIG_NAMES if c != "advscripted")
REFERENCE_ROW = "scripted_driver"  # the scripted limit driver: a fixed victim of every attacker
PAPER_CONDITIONS = ("none", "random", "adversarial")  # the paper's three test conditions
# ... and the two fixed attackers of every driver: the scripted wall seeker and an
# adversary trained against the scripted driver (the ``advscripted`` reference run).
CONDITION_ORDER = PAPER_CONDITIONS + ("wall_seeker", "advscripted")
CONDITION_LABELS = {
    "none": "No Perturb",
    "random": "Random Perturb",
    "adversarial": "Adv. Perturb",
    "wall_seeker": "Wall seeker",
    "advscripted": "Adv. vs scripted",
}
ROW_LABELS = {REFERENCE_ROW: "*scripted driver*"}
METRICS = ("total_progress", "pure_progress", "catastrophe")
METRIC_LABELS = {
    "total_progress": "Total progress / episode",
    "pure_progress": "Pure progress / episode",
    "catastrophe": "Catastrophe reward / episode",
}
CONFIG_COLORS = {
    "dqn": "tab:gray",
    "bsdqn": "tab:brown",
    "bsdqnrand": "tab:orange",
    "bsdqnrandriskaverse": "tab:red",
    "bsdqnadv": "tab:green",
    "bsdqnadvriskaverse": "tab:purple",
}


def ordered_configs(configs: Iterable[str]) -> list[str]:
    """Known configs in CONFIG_ORDER, then any others alphabetically, the reference row last."""
    present = set(configs)
    known = [c for c in CONFIG_ORDER if c in present]
    ref = [REFERENCE_ROW] if REFERENCE_ROW in present else []
    return known + sorted(present - set(CONFIG_ORDER) - {REFERENCE_ROW}) + ref


def ordered_conditions(conditions: Iterable[str]) -> list[str]:
    """Conditions in CONDITION_ORDER, then any others alphabetically."""
    present = set(conditions)
    return [c for c in CONDITION_ORDER if c in present] + sorted(present - set(CONDITION_ORDER))


def row_label(config: str) -> str:
    """How a table names a config's row (the reference row in italics)."""
    return ROW_LABELS.get(config, config)


# The lambda sweep's configs and run folders (rararl_jax.lambda_sweep trains them, rararl_jax.lambda_report
# reads them): the risk-averse config of each perturbation, one run per lambda.
SWEEP_RAND_CONFIG = "bsdqnrandriskaverse"
SWEEP_ADV_CONFIG = "bsdqnadvriskaverse"


def sweep_run_name(config: str, lam: float) -> str:
    """The lambda sweep's run folder of ``config`` at ``lam`` (``bsdqnrandriskaverse-lam0.03``)."""
    return f"{config}-lam{lam:g}"


__all__ = ["CONDITION_LABELS", "CONDITION_ORDER", "CONFIG_COLORS", "CONFIG_ORDER", "METRICS",
           "METRIC_LABELS", "PAPER_CONDITIONS", "REFERENCE_ROW", "ROW_LABELS", "SWEEP_ADV_CONFIG",
           "SWEEP_RAND_CONFIG", "ordered_conditions", "ordered_configs", "row_label", "sweep_run_name"]
