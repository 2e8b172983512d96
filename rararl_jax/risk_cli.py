"""``python -m rararl_jax.risk RESULTS_DIR [--runs RUNS_DIR] [--episodes N]``: does the variance see the risk?

Only parses arguments and calls :func:`rararl_jax.risk_report.write_risk_report` (with
:func:`rararl_jax.reproduce.seed_runs`, so every seed run of a config is scored); nothing
imports it but ``risk.py``'s ``__main__`` shim (and the :mod:`rararl_jax.cli` names).
"""

from __future__ import annotations

import argparse
from typing import Sequence

from rararl_jax.cliutil import guard
from rararl_jax.config import ConfigError


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.risk RESULTS_DIR [--runs RUNS_DIR] [--episodes N]``: does the variance see the risk?"""
    p = argparse.ArgumentParser(prog="python -m rararl_jax.risk",
                                description="Write RESULTS_DIR/risk.md (+ risk.json, risk_episode.png, "
                                            "risk_auc.png): the ROC AUC of the ensemble's head variance as a "
                                            "predictor of catastrophes, on the final snapshots of a reproduction.")
    p.add_argument("results_dir")
    p.add_argument("--runs", default=None,
                   help="the reproduction's runs folder (default RESULTS_DIR/runs, else RESULTS_DIR/../runs)")
    p.add_argument("--episodes", type=int, default=None,
                   help="fixed evaluation episodes (default each config's eval.episodes)")
    args = p.parse_args(argv)

    def go() -> int:
        from rararl_jax._xla import enable_compilation_cache
        from rararl_jax.reproduce import seed_runs
        from rararl_jax.risk_report import write_risk_report

        enable_compilation_cache()
        if args.episodes is not None and args.episodes < 1:
            raise ConfigError(f"--episodes must be a positive number; got {args.episodes}")
        print(f"wrote {write_risk_report(args.results_dir, args.runs, episodes=args.episodes, runs_of=seed_runs)}")
        return 0

    return guard(go)


__all__ = ["main"]
