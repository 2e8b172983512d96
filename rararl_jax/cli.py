"""Command-line entry points. Each ``main`` only parses arguments and calls library functions.

* ``python -m rararl_jax.train --config NAME [--scale S] [--seeds S] [--set k=v ...] [--out DIR] [--resume]``
* ``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR]``
* ``python -m rararl_jax.reproduce --scale {smoke,cpu,paper} [--seeds S]``

Every expected failure (bad config, unwritable output, missing or corrupt
checkpoint) prints one ``error: ...`` line on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from rararl_jax.config import CONFIG_NAMES, SCALE_NAMES, ConfigError, load_config

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


def _expected_errors() -> tuple[type[BaseException], ...]:
    from rararl_jax.checkpoint import CheckpointError
    from rararl_jax.runner import RunError

    return (ConfigError, RunError, CheckpointError, FileNotFoundError)


def _guard(fn: Callable[[], int]) -> int:
    try:
        return fn()
    except _expected_errors() as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_ERROR


def train_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m rararl_jax.train",
        description="Train a RARARL configuration (protagonist and, where configured, adversary).",
    )
    p.add_argument("--config", default=None, help=f"one of: {', '.join(CONFIG_NAMES)}")
    p.add_argument("--scale", default="cpu", help=f"size preset: {', '.join(SCALE_NAMES)} (default cpu)")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds, vmapped (default 1)")
    p.add_argument("--seed", type=int, default=None, help="first seed (default: the config's, 0)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set train.total_steps=50000 (repeatable)")
    p.add_argument("--out", default=None, help="run directory (default runs/CONFIG-SCALE)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--max-chunks", type=int, default=None, help=argparse.SUPPRESS)
    return p


def train_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.train``."""
    args = train_parser().parse_args(argv)

    def go() -> int:
        from rararl_jax.runner import run

        if args.resume:
            if args.out is None:
                raise ConfigError("--resume needs --out RUN_DIR")
            config = None
            if args.config is not None:
                config = load_config(args.config, args.scale, args.overrides, seed=args.seed)
            result = run(config, args.out, resume=True, max_chunks=args.max_chunks)
        else:
            if args.config is None:
                raise ConfigError(f"--config is required; one of: {', '.join(CONFIG_NAMES)}")
            config = load_config(args.config, args.scale, args.overrides, seed=args.seed)
            out = args.out or str(Path("runs") / f"{config.name}-{config.scale}")
            result = run(config, out, num_seeds=args.seeds, max_chunks=args.max_chunks)
        out = result.out_dir
        print(f"outputs in {out}: config.yaml, metrics.jsonl, checkpoints/, snapshots/"
              + ("" if result.interrupted else ", training.png"))
        return EXIT_INTERRUPTED if result.interrupted else 0

    return _guard(go)
