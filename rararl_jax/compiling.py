"""The trainer's compiled program: what it is compiled from, the start-up line that says so, the compile.

:func:`chunk_fingerprint` names the seed-vmapped ``train_chunk`` of a config in
the project's index of JAX's persistent cache (:mod:`rararl_jax._xla`), so that
:func:`startup_line` can say before anything compiles whether the chunk will
load from the cache or compile afresh; :func:`compile_chunk` compiles it (in a
worker thread, so that a signal reaches the main thread at once) and records
what the compile added to the cache. Used by :mod:`rararl_jax.runner`.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any, Callable

import jax

from rararl_jax._xla import CacheWatch, default_cache_dir, program_fingerprint, remember_program
from rararl_jax.config import Config
from rararl_jax.rundir import final_step


def _in_thread(fn: Callable[[], Any]) -> Any:
    """``fn()``, run in a worker thread so that a signal (Ctrl-C, SIGTERM) reaches the main thread at once.

    A long XLA compile holds the main thread in C++, where Python only sees a
    Ctrl-C once it returns; waiting on a thread instead raises the
    KeyboardInterrupt right away (the CLI then exits; the abandoned compile
    thread is a daemon and dies with the process).
    """
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 (re-raised in the caller's thread)
            box["error"] = err

    worker = threading.Thread(target=target, name="rararl-compile", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.1)
    if "error" in box:
        raise box["error"]
    return box["value"]


def chunk_fingerprint(config: Config, num_seeds: int) -> str:
    """What the seed-vmapped ``train_chunk`` of ``config`` is compiled from (:func:`program_fingerprint`).

    The seed and ``train.total_steps`` are left out: the seeds' keys are data, and the
    chunk does not depend on how many chunks run.
    """
    fields = dataclasses.asdict(config)
    fields["seed"], fields["train"]["total_steps"] = None, None
    return program_fingerprint("train_chunk", fields, int(num_seeds), len(jax.devices()))


def _seeds_text(config: Config, num_seeds: int, first_seed: int = 0) -> str:
    first = config.seed + first_seed
    last = first + num_seeds - 1
    return f"1 seed ({first})" if num_seeds == 1 else f"{num_seeds} seeds ({first}-{last})"


def startup_line(config: Config, run_path: Path, num_seeds: int, *, resume: bool, cache: Path | None,
                 cached: bool, first_seed: int = 0) -> str:
    """The line :func:`rararl_jax.runner.run` prints before anything compiles: what trains where, and what the compile will be.

    Args:
      config: the run's config (extended, for a resume that extends it).
      run_path: the run directory.
      num_seeds: vmapped seeds.
      resume: whether the run continues from its last checkpoint.
      cache: JAX's persistent cache folder (None: there is none).
      cached: whether ``train_chunk`` is expected to load from ``cache`` (``_xla.program_cached``).
      first_seed: the sweep index of the first seed (a continued sweep, see :func:`rararl_jax.runner.run`).
    """
    per_chunk = config.chunk_iters * config.env.num_envs
    steps = f"{final_step(config):,} env steps ({config.num_chunks} chunks of {per_chunk:,})"
    xi = f" | perturbations from step {config.schedule.xi:,}" if config.perturbs else ""
    devices = jax.devices()
    where = f"{'resuming' if resume else 'run directory'} {run_path}"
    if cache is None:
        compiling = f"a fresh compile (no persistent cache: {default_cache_dir()} cannot be created)"
    elif cached:
        compiling = f"loading it from the persistent cache in {cache}"
    else:
        compiling = f"a fresh compile, which can take minutes; cached afterwards in {cache}"
    return (f"[{config.name}] scale {config.scale} | {_seeds_text(config, num_seeds, first_seed)} | "
            f"{config.env.num_envs} envs | {steps}{xi} | {len(devices)} {devices[0].platform} device(s) | {where} | "
            f"compiling train_chunk: {compiling} ...")


def compile_chunk(config: Config, chunk_v: Callable, state: Any, num_seeds: int, sharded: bool,
             cache: Path | None, fingerprint: str, log: Callable[[str], None]) -> tuple[Any, float]:
    """Compile the seed-vmapped chunk (from JAX's persistent cache when it is there); the time taken."""
    t0 = time.perf_counter()
    # JAX's lowering depends on what its bounded in-memory trace caches hold (an inner jit whose
    # trace was evicted mid-way is lowered as a second function), so after other programs in this
    # process (a notebook, the test suite, reproduce's seven configs) the same chunk could lower to
    # another module, miss the persistent cache and compile afresh while the start-up line announced a
    # load. Emptied, the caches make every launch lower the module a fresh process lowers.
    jax.clear_caches()
    with CacheWatch(cache, "jit_train_chunk") as watch:  # the program's name: jit of train.py's train_chunk
        compiled = _in_thread(lambda: chunk_v.lower(state).compile())
    compile_s = time.perf_counter() - t0
    cached = watch.loaded
    remember_program(cache, fingerprint, watch.added, loaded=watch.loaded)
    log(f"[{config.name}] compiled train_chunk in {compile_s:.1f}s "
        f"({'from the persistent cache' if cached else 'fresh compile, now cached'}"
        f"{': ' + str(cache) if cache else ''}); {num_seeds} seed(s) on "
        f"{len(jax.devices())} device(s){', sharded' if sharded else ''}")
    return compiled, compile_s


__all__ = ["chunk_fingerprint", "compile_chunk", "startup_line"]
