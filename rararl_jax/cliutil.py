"""What every command line shares: exit statuses, error lines, signals, and the argparse bits used by several.

The low floor of the command lines: it imports nothing of the package above
:mod:`rararl_jax.config`, :mod:`rararl_jax.checkpoint` and :mod:`rararl_jax.rundir`
(and the leaves :mod:`rararl_jax.signals` and, inside :func:`cpu_devices`, :mod:`rararl_jax.sweep`), so that every
entry point (``train_cli``, ``evaluate_cli``, ``reproduce_cli``, ``risk_cli``,
``results.main``) can use it without importing another one.

Every expected failure (bad config, unwritable output, missing or corrupt
checkpoint) prints one ``error: ...`` line on stderr and exits with status 2.
A command stopped by a signal exits with 128 + the signal's number: 130 for
Ctrl-C (SIGINT), 143 for SIGTERM (what ``kill`` and Slurm send), printing one line.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from typing import Any, Callable, NoReturn

from rararl_jax.checkpoint import CheckpointError
from rararl_jax.config import ConfigError
from rararl_jax.rundir import RunError
from rararl_jax.signals import Stop

EXIT_ERROR = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT  # 130
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143
EXPECTED_ERRORS = (ConfigError, RunError, CheckpointError, FileNotFoundError)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
LAUNCHERS = ("inline", "local", "slurm")


def exit_status(err: BaseException) -> int:
    """The exit status of a stop: 128 + its signal (130 for a plain KeyboardInterrupt)."""
    return err.status if isinstance(err, Stop) else EXIT_INTERRUPTED


def _ignore_stops() -> dict[int, Any]:
    """Ignore Ctrl-C and SIGTERM from now on (a second one while cleaning up); the previous handlers."""
    old = {}
    for sig in STOP_SIGNALS:
        try:
            old[sig] = signal.signal(sig, signal.SIG_IGN)
        except ValueError:  # not the main thread
            pass
    return old


def _raise_stop(signum: int, frame: Any) -> None:
    raise Stop(signum)


def guard(fn: Callable[[], int], interrupted: Callable[[], str] = lambda: "interrupted") -> int:
    """Run ``fn``; an expected error becomes one ``error:`` line and exit status 2, a stop by a signal
    (Ctrl-C, SIGTERM; at any point) the one line ``interrupted()`` and exit status 130 or 143.

    SIGTERM raises :class:`Stop` while ``fn`` runs (the trainer's chunk loop handles it as it
    handles Ctrl-C: it finishes the chunk and saves); the previous handler is restored after.
    """
    try:
        old_term = signal.signal(signal.SIGTERM, _raise_stop)
    except ValueError:  # not the main thread
        old_term = None
    try:
        return fn()
    except EXPECTED_ERRORS as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as err:
        old = _ignore_stops()
        try:
            print(interrupted(), file=sys.stderr)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
        return exit_status(err)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def exit_with(main: Callable[[], int]) -> NoReturn:
    """What each module's ``__main__`` shim calls: exit with ``main()``'s status.

    After a stop by a signal the process ends at once (``os._exit``, streams flushed,
    further signals ignored): everything worth keeping is on disk already (a
    checkpoint or snapshot is committed atomically or not at all), and a normal
    interpreter shutdown would wait for, or crash in, XLA's compile threads.
    """
    rc = main()
    if rc in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        _ignore_stops()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    raise SystemExit(rc)


def add_cpu_devices(p: argparse.ArgumentParser, what: str) -> None:
    """``--cpu-devices N``; ``what`` says which seeds are sharded."""
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help=f"split the CPU into N JAX devices and shard {what} over them (default: JAX's, 1)")


def cpu_devices(count: int | None, seeds: int | None) -> None:
    """``--cpu-devices``: before anything starts JAX's backend; a clear error for a count that cannot shard."""
    if count is None:
        return
    if count > 1 and seeds is not None and seeds % count:
        raise ConfigError(f"--cpu-devices {count} shards the seeds: --seeds must be a multiple of {count} "
                          f"(got {seeds})")
    from rararl_jax import sweep

    try:
        sweep.use_cpu_devices(count)
    except ValueError as err:  # a count below 1, or a backend already running with another count
        raise ConfigError(str(err)) from None


def add_tracking(p: argparse.ArgumentParser) -> None:
    """``--wandb PROJECT`` and ``--wandb-mode``: Weights & Biases beside metrics.jsonl and TensorBoard."""
    g = p.add_argument_group("Weights & Biases", "needs the cluster extra: pip install 'rararl_jax[cluster]'")
    g.add_argument("--wandb", default=None, metavar="PROJECT",
                   help="also log the metrics rows to this Weights & Biases project, one run per seed")
    g.add_argument("--wandb-mode", default=None, choices=("online", "offline", "disabled"),
                   help="wandb's mode (default: wandb's own, WANDB_MODE or online); offline writes files "
                        "to sync later with `wandb sync`")
    g.add_argument("--wandb-group", default=None, help=argparse.SUPPRESS)  # set by reproduce's jobs


def add_launcher(p: argparse.ArgumentParser, *, seeds_per_job: bool) -> None:
    """``--launcher {inline,local,slurm}`` and the Slurm options that map to submitit's parameters."""
    g = p.add_argument_group("launcher", "where the training runs (local and slurm need the cluster extra: "
                                         "pip install 'rararl_jax[cluster]')")
    g.add_argument("--launcher", default="inline", choices=LAUNCHERS,
                   help="inline: in this process (default); local: submitit jobs as local processes; "
                        "slurm: submitit jobs on a Slurm cluster")
    if seeds_per_job:
        g.add_argument("--seeds-per-job", type=int, default=None, metavar="B",
                       help="seeds of one config per training job (default: all of them in one job)")
        g.add_argument("--max-parallel", type=int, default=None, metavar="J",
                       help="jobs running at once (default: 1 with --launcher local, unlimited with slurm)")
    g.add_argument("--jobs-dir", default=None, help="submitit's folder of job files and logs "
                                                    "(default: OUT/jobs, or RUN_DIR/../jobs for train)")
    g.add_argument("--slurm-partition", default=None, help="Slurm partition (sbatch --partition)")
    g.add_argument("--slurm-gpus-per-job", type=int, default=None, metavar="G",
                   help="GPUs of one job (sbatch --gpus-per-node; default 1); its seeds are sharded over them")
    g.add_argument("--slurm-time", type=int, default=None, metavar="MINUTES",
                   help="time limit of one job in minutes (default 240); a job that reaches it is requeued "
                        "and resumes from its checkpoint")
    g.add_argument("--slurm-opt", dest="slurm_opts", action="append", default=[], metavar="KEY=VALUE",
                   help="any other submitit Slurm parameter (e.g. account=X, qos=Y, mem_gb=40, cpus_per_task=8) "
                        "or sbatch option (e.g. constraint=a100); repeatable")


__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXPECTED_ERRORS", "LAUNCHERS", "Stop",
           "add_cpu_devices", "add_launcher", "add_tracking", "cpu_devices", "exit_status", "exit_with", "guard"]
