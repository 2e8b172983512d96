"""``python -m rararl_jax.reproduce``: train the six configs, evaluate them, write Table 1 and figures.

* ``python -m rararl_jax.reproduce --scale {smoke,cpu,paper,...} [--seeds S] [--out DIR] [--stress-every K]``
* ``... --launcher local|slurm [--seeds-per-job B] [--max-parallel J] [--slurm-partition P] ...``: every training
  run (one config x one block of B seeds) as a submitit job, then the evaluation and the report as one more
  (:func:`rararl_jax.launch.reproduce_jobs`); ``--launcher inline`` (the default) runs all of it here.
* ``--wandb PROJECT [--wandb-mode offline]``: the metrics rows to Weights & Biases, one run per seed grouped by
  reproduction and config, the figures at the end (:mod:`rararl_jax.tracking`).

Only parses arguments and calls library functions; nothing imports it but ``reproduce.py``'s
``__main__`` shim (and the :mod:`rararl_jax.cli` names).
"""

from __future__ import annotations

import argparse
import contextlib
from typing import Sequence

from rararl_jax.cliutil import EXIT_INTERRUPTED, add_launcher, add_tracking, cpu_devices, guard
from rararl_jax.config import SCALE_NAMES, ConfigError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m rararl_jax.reproduce",
                                description="Train the six configs, evaluate them, write Table 1 and figures. "
                                            "Run it again on the same --out to resume a killed reproduction, "
                                            "or with a larger --seeds to add seeds to it.")
    p.add_argument("--scale", default="cpu", help=f"one of {', '.join(SCALE_NAMES)} (default cpu)")
    p.add_argument("--seeds", type=int, default=5,
                   help="seeds per config, vmapped (default 5); more than --out holds trains only the new ones "
                        "(seed numbers continue, in runs/NAME+seedsA-B), fewer is an error")
    p.add_argument("--out", default=None, help="results directory (default results/SCALE)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--stress-every", type=int, default=None, metavar="K",
                   help="also evaluate with one perturbation after every K protagonist actions")
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="split the CPU into N JAX devices and shard each config's seeds over them "
                        "(the seeds to train, --seeds less those --out holds, a multiple of N; default: JAX's, 1)")
    add_tracking(p)
    add_launcher(p, seeds_per_job=True)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.reproduce``: train the six configs, evaluate them, write Table 1 and figures."""
    args = parser().parse_args(argv)

    def go() -> int:
        if args.scale not in SCALE_NAMES:
            raise ConfigError(f"unknown scale '{args.scale}'; allowed: {', '.join(SCALE_NAMES)}")
        out = args.out or f"results/{args.scale}"
        if args.launcher != "inline":
            from rararl_jax import launch

            index = launch.reproduce_jobs(
                args.scale, args.seeds, out, options=launch.options_from_args(args), overrides=args.overrides,
                stress_every=args.stress_every, cpu_devices=args.cpu_devices, seeds_per_job=args.seeds_per_job,
                max_parallel=args.max_parallel, jobs_dir=args.jobs_dir,
                wandb=(args.wandb, args.wandb_mode) if args.wandb else None)
            print(f"wrote {index}")
            return 0
        if args.seeds_per_job is not None or args.max_parallel is not None:
            raise ConfigError("--seeds-per-job and --max-parallel split the training into jobs: they need "
                              "--launcher local or slurm")
        from rararl_jax.reproduce import reproduce

        cpu_devices(args.cpu_devices, None)  # the seeds to add are checked by reproduce, which knows --out's
        tracker, sinks = None, contextlib.nullcontext()
        if args.wandb:
            from rararl_jax import tracking
            from rararl_jax.runner import row_sinks

            tracker = tracking.Tracking(args.wandb, mode=args.wandb_mode,
                                        group=args.wandb_group or tracking.reproduction_group(out))
            sinks = row_sinks(tracker.sinks)
        with sinks:
            index = reproduce(args.scale, args.seeds, out, overrides=args.overrides,
                              stress_every=args.stress_every, cpu_devices=args.cpu_devices)
        if index is not None and tracker is not None:
            tracker.log_reproduction(out)
        return EXIT_INTERRUPTED if index is None else 0

    return guard(go, lambda: "interrupted; run the same command again to resume")


__all__ = ["main", "parser"]
