"""Command-line entry points. Each ``main`` only parses arguments and calls library functions.

* ``python -m rararl_jax.train --config NAME [--scale S] [--seeds S] [--set k=v ...] [--out DIR] [--resume]``
* ``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | wall_seeker]``
* ``python -m rararl_jax.evaluate RUN_DIR --video OUT.{mp4,gif,png} [--step S] [--condition C] [--episode I]``
* ``python -m rararl_jax.reproduce --scale {smoke,cpu,paper} [--seeds S]``
* ``python -m rararl_jax.results [RESULTS_DIR] [--readme README.md]``

(``train.py``, ``evaluate.py``, ``reproduce.py`` and ``results.py`` end in a two-line
``__main__`` shim that calls the function here through :func:`exit_with`.) Every
expected failure (bad config, unwritable output, missing or corrupt checkpoint)
prints one ``error: ...`` line on stderr and exits with status 2; a Ctrl-C that
stops a command before it is done prints one line and exits with status 130.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable, NoReturn, Sequence

from rararl_jax.checkpoint import CheckpointError
from rararl_jax.config import CONFIG_NAMES, REFERENCE_CONFIGS, SCALE_NAMES, ConfigError, load_config
from rararl_jax.rundir import RunDir, RunError, check_writable_file

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
EXPECTED_ERRORS = (ConfigError, RunError, CheckpointError, FileNotFoundError)


def _ignore_sigint() -> Any:
    """Ignore Ctrl-C from now on (a second one while cleaning up); the previous handler (None: not settable)."""
    try:
        return signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        return None


def guard(fn: Callable[[], int], interrupted: Callable[[], str] = lambda: "interrupted") -> int:
    """Run ``fn``; an expected error becomes one ``error:`` line and exit status 2, a Ctrl-C
    (KeyboardInterrupt, at any point) the one line ``interrupted()`` and exit status 130."""
    try:
        return fn()
    except EXPECTED_ERRORS as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        old = _ignore_sigint()
        try:
            print(interrupted(), file=sys.stderr)
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old)
        return EXIT_INTERRUPTED


def exit_with(main: Callable[[], int]) -> NoReturn:
    """What each module's ``__main__`` shim calls: exit with ``main()``'s status.

    After an interrupt the process ends at once (``os._exit``, streams flushed,
    further Ctrl-C ignored): everything worth keeping is on disk already (a
    checkpoint or snapshot is committed atomically or not at all), and a normal
    interpreter shutdown would wait for, or crash in, XLA's compile threads.
    """
    rc = main()
    if rc == EXIT_INTERRUPTED:
        _ignore_sigint()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    raise SystemExit(rc)


def train_parser() -> argparse.ArgumentParser:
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
    return p


def _cpu_devices(count: int | None, seeds: int | None) -> None:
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


def train_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.train``: train (or resume) one run, then draw its training.png."""
    args = train_parser().parse_args(argv)
    out_dir: list[str] = [args.out] if args.out else []

    def interrupted() -> str:
        if out_dir and RunDir(out_dir[0]).has_checkpoints():
            return f"interrupted; resume with --resume --out {out_dir[0]}"
        return "interrupted before the first checkpoint; nothing to resume (run the same command again)"

    def go() -> int:
        from rararl_jax import figures
        from rararl_jax.runner import resume_changes, run

        _cpu_devices(args.cpu_devices, args.seeds)

        if args.resume:
            if args.out is None:
                raise ConfigError("--resume needs --out RUN_DIR")
            total = resume_changes(args.out, name=args.config, scale=args.scale, seed=args.seed,
                                   num_seeds=args.seeds, overrides=args.overrides)
            result = run(None, args.out, resume=True, total_steps=total, max_chunks=args.max_chunks)
            if result.complete:
                return 0  # run() said so, and how to extend it
        else:
            if args.config is None:
                raise ConfigError(f"--config is required; one of: {', '.join(CONFIG_NAMES + REFERENCE_CONFIGS)}")
            config = load_config(args.config, args.scale or "cpu", args.overrides, seed=args.seed)
            out = args.out or str(Path("runs") / f"{config.name}-{config.scale}")
            out_dir[:] = [out]
            result = run(config, out, num_seeds=1 if args.seeds is None else args.seeds, max_chunks=args.max_chunks)
        if not result.interrupted:
            figures.plot_run(result.out_dir)
        print(f"outputs in {result.out_dir}: config.yaml, metrics.jsonl, tensorboard/, checkpoints/, snapshots/"
              + ("" if result.interrupted else ", training.png"))
        return EXIT_INTERRUPTED if result.interrupted else 0

    return guard(go, interrupted)


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | wall_seeker] [--video OUT]``."""
    from rararl_jax import evaluate as ev
    from rararl_jax import video

    p = argparse.ArgumentParser(prog="python -m rararl_jax.evaluate",
                                description="Evaluate a trained protagonist under none/random/adversarial "
                                            "perturbation, or (--video) film one of its evaluation episodes.")
    p.add_argument("run_dir")
    p.add_argument("--adversary", default=None,
                   help="run directory whose final adversary attacks, or a scripted adversary: "
                        + ", ".join(ev.SCRIPTED_ADVERSARIES))
    p.add_argument("--all-snapshots", action="store_true", help="evaluate every snapshot, not only the last")
    p.add_argument("--out", default=None, help="JSON output (default RUN_DIR/eval.json)")
    v = p.add_argument_group("video", "film one fixed evaluation episode instead of evaluating: both cameras side "
                                      "by side, whose turn it is, the speed, wall hits marked")
    v.add_argument("--video", default=None, metavar="OUT",
                   help="write OUT.mp4 (needs imageio-ffmpeg), OUT.gif, or OUT.png (one frame, --frame)")
    v.add_argument("--step", type=int, default=None, help="snapshot step (default: the last)")
    v.add_argument("--condition", default=None,
                   help=f"one of {', '.join(video.CONDITIONS)} (default: adversarial with --adversary, else none)")
    v.add_argument("--episode", type=int, default=0, help="index of the fixed evaluation episode (default 0)")
    v.add_argument("--seed", type=int, default=None, help="which of the run's seeds drives (default: its first)")
    v.add_argument("--max-steps", type=int, default=None, help="episode length (default: the config's eval.max_steps)")
    v.add_argument("--fps", type=float, default=video.DEFAULT_FPS,
                   help=f"frames per second (default {video.DEFAULT_FPS}, the control rate: real time)")
    v.add_argument("--frame", type=int, default=0, help="with OUT.png: which frame (default 0)")
    args = p.parse_args(argv)

    def film() -> int:
        from rararl_jax._xla import enable_compilation_cache

        video.check_output(args.video)
        adv = ev.load_adversary(args.adversary) if args.adversary else None
        video.check_request(args.run_dir, step=args.step, condition=args.condition, adversary=adv,
                            episode=args.episode, seed=args.seed, max_steps=args.max_steps)
        enable_compilation_cache()
        res = video.make_video(args.run_dir, args.video, step=args.step, condition=args.condition, adversary=adv,
                               episode=args.episode, seed=args.seed, max_steps=args.max_steps, fps=args.fps,
                               frame=args.frame)
        t = res.totals
        what = f"frame {args.frame} of {res.frames}" if res.path.suffix.lower() == ".png" else \
            f"{res.frames} frames at {args.fps:g} fps"
        print(f"{res.episode.title}: {t['steps']} steps, total progress {t['total_progress']:.1f}, "
              f"catastrophe {t['catastrophe']:.1f}, {t['wall_hits']} wall hits, {t['perturbations']} perturbations")
        print(f"wrote {res.path} ({what}; frames sha256 {res.digest[:12]})")
        return 0

    def go() -> int:
        from rararl_jax._xla import enable_compilation_cache

        if args.video is not None:
            return film()
        # Every input is checked before the evaluation compiles and runs.
        run = RunDir(args.run_dir)
        run.config()  # FileNotFoundError unless it is a run directory
        out = check_writable_file(args.out or run.path / "eval.json")
        adv = ev.load_adversary(args.adversary) if args.adversary else None
        enable_compilation_cache()
        rows = ev.evaluate_run(run.path, adv, all_snapshots=args.all_snapshots)
        out.write_text(json.dumps(rows, indent=1))
        print(ev.format_table(rows))
        print(f"wrote {out}")
        return 0

    return guard(go)


def reproduce_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.reproduce``: train the six configs, evaluate them, write Table 1 and figures."""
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
    args = p.parse_args(argv)

    def go() -> int:
        from rararl_jax.reproduce import reproduce

        _cpu_devices(args.cpu_devices, None)  # the seeds to add are checked by reproduce, which knows --out's

        if args.scale not in SCALE_NAMES:
            raise ConfigError(f"unknown scale '{args.scale}'; allowed: {', '.join(SCALE_NAMES)}")
        index = reproduce(args.scale, args.seeds, args.out or f"results/{args.scale}", overrides=args.overrides,
                          stress_every=args.stress_every, cpu_devices=args.cpu_devices)
        return EXIT_INTERRUPTED if index is None else 0

    return guard(go, lambda: "interrupted; run the same command again to resume")


def risk_main(argv: Sequence[str] | None = None) -> int:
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
        from rararl_jax.risk import write_risk_report

        enable_compilation_cache()
        if args.episodes is not None and args.episodes < 1:
            raise ConfigError(f"--episodes must be a positive number; got {args.episodes}")
        print(f"wrote {write_risk_report(args.results_dir, args.runs, episodes=args.episodes, runs_of=seed_runs)}")
        return 0

    return guard(go)


def results_main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.results [RESULTS_DIR] [--readme README.md]``: print or put the README's Results section."""
    p = argparse.ArgumentParser(prog="python -m rararl_jax.results",
                                description="Regenerate the README's Results section from a results folder "
                                            "written by reproduce (its results.json and meta.json).")
    p.add_argument("results_dir", nargs="?", default="docs/results")
    p.add_argument("--readme", default=None, help="README to update in place (default: print the section)")
    p.add_argument("--link", default=None, help="how the README links to the folder (default: RESULTS_DIR)")
    args = p.parse_args(argv)

    def go() -> int:
        from rararl_jax import results

        if not (Path(args.results_dir) / "results.json").exists():
            raise FileNotFoundError(f"{args.results_dir} has no results.json (run reproduce into it first)")
        link = args.link or Path(args.results_dir).as_posix()
        if args.readme is None:
            print(results.readme_section(args.results_dir, link), end="")
        else:
            try:
                print(f"updated {results.update_readme(args.readme, args.results_dir, link)}")
            except ValueError as err:
                raise ConfigError(str(err)) from None
        return 0

    return guard(go)
