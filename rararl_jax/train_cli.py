"""``python -m rararl_jax.train``: train (or resume) one run, then draw its training.png; or submit it as a job.

* ``python -m rararl_jax.train --config NAME [--scale S] [--seeds S] [--set k=v ...] [--out DIR] [--resume]``
* ``... --launcher slurm [--slurm-partition P] [--slurm-gpus-per-job G] [--slurm-time MIN] [--slurm-opt k=v]``:
  submit the run as one Slurm job through submitit (its seeds vmapped and sharded over the job's
  GPUs) and print the job id and its log (:mod:`rararl_jax.launch`); ``--launcher local`` the same
  as a local process.
* ``--wandb PROJECT [--wandb-mode offline]``: the metrics rows to Weights & Biases too, one wandb run
  per seed (:mod:`rararl_jax.tracking`).

Only parses arguments and calls library functions (:func:`rararl_jax.runner.run`). The
top floor of training: nothing imports it but ``train.py``'s ``__main__`` shim (and the
:mod:`rararl_jax.cli` names kept for notebooks and tests).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from rararl_jax.cliutil import EXIT_INTERRUPTED, add_launcher, add_tracking, cpu_devices, guard
from rararl_jax.config import CONFIG_NAMES, REFERENCE_CONFIGS, SCALE_NAMES, ConfigError, load_config
from rararl_jax.rundir import RunDir


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m rararl_jax.train",
        description="Train a RARARL configuration (protagonist and, where configured, adversary).",
    )
    p.add_argument("--config", default=None, help=f"one of: {', '.join(CONFIG_NAMES)}; or the reference "
                   f"{', '.join(REFERENCE_CONFIGS)} (an adversary trained against the scripted driver)")
    p.add_argument("--scale", default=None, help=f"size preset: {', '.join(SCALE_NAMES)} (default cpu)")
    p.add_argument("--seeds", type=int, default=None, help="number of seeds, vmapped (default 1)")
    p.add_argument("--seed", type=int, default=None, help="first seed (default: the config's, 0)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set train.total_steps=50000 (repeatable)")
    p.add_argument("--out", default=None, help="run directory (default runs/CONFIG-SCALE)")
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="split the CPU into N JAX devices and shard the seeds over them (seeds a multiple "
                        "of N; 2 on a 2-core machine trains ~1.9x faster; default: JAX's, 1)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint; only --set train.total_steps=N "
                        "(more than the run's) may change, to extend it")
    p.add_argument("--max-chunks", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--first-seed-index", type=int, default=None, help=argparse.SUPPRESS)  # reproduce's seed blocks
    p.add_argument("--or-resume", action="store_true", help=argparse.SUPPRESS)  # a job: resume --out if it has a checkpoint
    add_tracking(p)
    add_launcher(p, seeds_per_job=False)
    return p


def _submit(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``--launcher local|slurm``: the same command, less the launcher's options, as one job."""
    from rararl_jax import launch

    if args.resume and args.out is None:
        raise ConfigError("--resume needs --out RUN_DIR")
    if args.config is None and not args.resume:
        raise ConfigError(f"--config is required; one of: {', '.join(CONFIG_NAMES + REFERENCE_CONFIGS)}")
    if args.resume:
        out = args.out
    else:  # the default folder, resolved here: the job may start in another directory
        out = args.out or str(Path("runs") / f"{load_config(args.config, args.scale or 'cpu', args.overrides).name}"
                                            f"-{args.scale or 'cpu'}")
    job = launch.submit_train(launch.train_argv(argv, out), out, launch.options_from_args(args),
                              jobs_dir=args.jobs_dir)
    print(f"submitted job {job.job_id} ({args.launcher}): training {Path(out).resolve()}; "
          f"log {job.paths.stdout} (and {job.paths.stderr.name} beside it)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.train``: train (or resume) one run, then draw its training.png."""
    args = parser().parse_args(argv)
    out_dir: list[str] = [args.out] if args.out else []

    def interrupted() -> str:
        if out_dir and RunDir(out_dir[0]).has_checkpoints():
            return f"interrupted; resume with --resume --out {out_dir[0]}"
        return "interrupted before the first checkpoint; nothing to resume (run the same command again)"

    def go() -> int:
        if args.launcher != "inline":
            return _submit(args, sys.argv[1:] if argv is None else list(argv))
        from rararl_jax import figures
        from rararl_jax.runner import resume_changes, run

        cpu_devices(args.cpu_devices, args.seeds)
        tracker = None
        if args.wandb:
            from rararl_jax import tracking

            tracker = tracking.Tracking(args.wandb, mode=args.wandb_mode, group=args.wandb_group)
        if args.or_resume and args.out and RunDir(args.out).has_checkpoints():  # a requeued or resubmitted job
            with tracking_of(tracker):
                result = run(None, args.out, resume=True, max_chunks=args.max_chunks)
        elif args.resume:
            if args.out is None:
                raise ConfigError("--resume needs --out RUN_DIR")
            total = resume_changes(args.out, name=args.config, scale=args.scale, seed=args.seed,
                                   num_seeds=args.seeds, overrides=args.overrides)
            with tracking_of(tracker):
                result = run(None, args.out, resume=True, total_steps=total, max_chunks=args.max_chunks)
            if result.complete:
                return 0  # run() said so, and how to extend it
        else:
            if args.config is None:
                raise ConfigError(f"--config is required; one of: {', '.join(CONFIG_NAMES + REFERENCE_CONFIGS)}")
            config = load_config(args.config, args.scale or "cpu", args.overrides, seed=args.seed)
            out = args.out or str(Path("runs") / f"{config.name}-{config.scale}")
            out_dir[:] = [out]
            with tracking_of(tracker):
                result = run(config, out, num_seeds=1 if args.seeds is None else args.seeds,
                             max_chunks=args.max_chunks, first_seed=args.first_seed_index)
        if not result.interrupted:
            figures.plot_run(result.out_dir)
            if tracker is not None:
                tracker.log_training_figure(result.out_dir)
        print(f"outputs in {result.out_dir}: config.yaml, metrics.jsonl, tensorboard/, checkpoints/, snapshots/"
              + ("" if result.interrupted else ", training.png"))
        return 128 + result.stopped_by if result.stopped_by else (EXIT_INTERRUPTED if result.interrupted else 0)

    return guard(go, interrupted)


def tracking_of(tracker):
    """``runner.row_sinks(tracker.sinks)`` with a tracker, else a block that does nothing."""
    import contextlib

    if tracker is None:
        return contextlib.nullcontext()
    from rararl_jax.runner import row_sinks

    return row_sinks(tracker.sinks)


__all__ = ["main", "parser"]
