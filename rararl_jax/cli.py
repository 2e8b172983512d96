"""The command-line entry points under their old names, for notebooks, tests and scripts that import them.

Each command owns its ``main`` in its own module, the top floor of its command
(``python -m rararl_jax.X`` runs ``X.py``, whose two-line ``__main__`` shim calls it):

* ``python -m rararl_jax.train`` -> :func:`rararl_jax.train_cli.main` (``train_main`` here)
* ``python -m rararl_jax.evaluate`` -> :func:`rararl_jax.evaluate_cli.main` (``evaluate_main``)
* ``python -m rararl_jax.reproduce`` -> :func:`rararl_jax.reproduce_cli.main` (``reproduce_main``)
* ``python -m rararl_jax.results`` -> :func:`rararl_jax.results_cli.main` (``results_main``)
* ``python -m rararl_jax.risk`` -> :func:`rararl_jax.risk_cli.main` (``risk_main``)

What they share (exit statuses, one ``error:`` line per expected failure, signals,
argparse bits) is :mod:`rararl_jax.cliutil`, on a low floor. Nothing in the package
imports this module.
"""

from __future__ import annotations

from rararl_jax.cliutil import (  # noqa: F401 (re-exported)
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    EXPECTED_ERRORS,
    exit_with,
    guard,
)
from rararl_jax.cliutil import cpu_devices as _cpu_devices  # noqa: F401 (the old private name, used by tests)
from rararl_jax.evaluate_cli import main as evaluate_main
from rararl_jax.reproduce_cli import main as reproduce_main
from rararl_jax.results_cli import main as results_main
from rararl_jax.risk_cli import main as risk_main
from rararl_jax.train_cli import main as train_main
from rararl_jax.train_cli import parser as train_parser

__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXPECTED_ERRORS", "evaluate_main", "exit_with",
           "guard", "reproduce_main", "results_main", "risk_main", "train_main", "train_parser"]
