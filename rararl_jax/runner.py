"""The host loop around the jitted trainer: chunks, progress, metrics rows, checkpoints, snapshots.

:func:`run` is what ``python -m rararl_jax.train`` calls, and what notebooks
and ``reproduce`` call too. What it writes, and where, is
:class:`rararl_jax.rundir.RunDir`'s business.

Ctrl-C or SIGTERM finishes the running chunk, saves a checkpoint and stops
(:attr:`RunResult.stopped_by`; the command then exits with 130 or 143); a second
signal stops at once, and so does a SIGTERM's grace time running out (the
previous checkpoint stays intact; :mod:`rararl_jax.signals`).

Besides metrics.jsonl and TensorBoard, every chunk's metrics rows go to the
*row sinks* of :func:`row_sinks` (e.g. :class:`rararl_jax.tracking.WandbLog`):
the runner only calls their ``write(rows)`` and ``close()``, and imports none.
"""

from __future__ import annotations

import dataclasses
import contextlib
import contextvars
import math
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from rararl_jax import build, schedule, sweep, tblog
from rararl_jax._xla import enable_compilation_cache, program_cached
from rararl_jax.compiling import chunk_fingerprint, compile_chunk, startup_line  # re-exported
from rararl_jax.config import Config, ConfigError, override, parse_override, validate
from rararl_jax.rundir import RunDir, RunError, final_step
from rararl_jax.signals import Interrupt
from rararl_jax.train import AGENT_NAMES, TrainState, make_train, summarize_chunk


def _print(line: str) -> None:
    """The default ``log``: print and flush (a piped stdout would hold the start-up line back)."""
    print(line, flush=True)


def _fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def eta_seconds(chunk_seconds: Sequence[float], chunks_left: int, window: int = 5) -> float:
    """Seconds the remaining ``chunks_left`` chunks should take, from this call's chunk times so far.

    The mean of the latest ``window`` chunk times, leaving out the first chunk
    whenever a later one has been timed: the first call of the compiled chunk
    also pays one-time costs (buffers allocated, thread pools and caches warmed),
    and its time is no guide to the others. With only the first chunk timed,
    that time is all there is. NaN before any chunk.
    """
    if chunks_left <= 0:
        return 0.0
    timed = list(chunk_seconds[1:] if len(chunk_seconds) > 1 else chunk_seconds)[-window:]
    return float(np.mean(timed)) * chunks_left if timed else float("nan")


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return format(x, spec) if x is not None and math.isfinite(x) else "-"


@dataclasses.dataclass
class RunResult:
    """What :func:`run` leaves behind (paths and the final state)."""

    out_dir: Path
    state: Any
    rows: list[dict[str, Any]]
    compile_seconds: float
    interrupted: bool
    chunks_done: int
    complete: bool = False  # resumed a run that had already finished: nothing compiled or trained
    stopped_by: int | None = None  # the signal (SIGINT, SIGTERM) that stopped it after a chunk, if any


RowSinks = Callable[[Config, RunDir, int], Sequence[Any]]
"""``(config, run directory, purge step or None) -> sinks``, each with ``write(rows)`` and ``close()``."""
_ROW_SINKS: contextvars.ContextVar[tuple[RowSinks, ...]] = contextvars.ContextVar("row_sinks", default=())


@contextlib.contextmanager
def row_sinks(factory: RowSinks):
    """Within the block, every :func:`run` also hands its metrics rows to ``factory(config, run_dir, purge)``'s
    sinks (``purge``: a resumed run's first step after its checkpoint, else None). How ``--wandb`` reaches
    the runs that ``reproduce`` trains without the runner importing a tracker."""
    token = _ROW_SINKS.set(_ROW_SINKS.get() + (factory,))
    try:
        yield
    finally:
        _ROW_SINKS.reset(token)


def policy_params(state: TrainState) -> dict[str, Any]:
    """The learning agents' acting parameters ``{name: params}`` (what a policy snapshot holds)."""
    return {name: agent.params for name, agent in state.agents.items()}


def _seed_row(config: Config, agents: build.Agents, chunk: int, m: Any, c: Any,
              updates: dict[str, Any]) -> dict[str, Any]:
    """One seed's metrics row from host values: chunk metrics ``m``, counters ``c``, learners' update counts."""
    step = int(c.env_steps)
    eps = {a.name: round(float(a.epsilon(step)), 4) for a in agents.learners}
    return {
        "config": config.name,
        "scale": config.scale,
        "chunk": chunk,
        "step": step,
        "epsilon": eps.get("protagonist"),
        "adversary_epsilon": eps.get("adversary"),
        "iterations": int(c.iterations),
        "episodes": int(c.episodes),
        **{f"{name}_steps": int(c.actor_steps[i]) for i, name in enumerate(schedule.ACTOR_NAMES)},
        **{f"{name}_updates": int(updates.get(name, 0)) for name in AGENT_NAMES},
        **summarize_chunk(m),
    }


def _rows(config: Config, agents: build.Agents, chunk: int, host: tuple, seconds: float,
          steps_per_s: float, num_seeds: int, first_seed: int = 0) -> list[dict[str, Any]]:
    """One metrics row per seed; ``host`` = (metrics, counters, update counts) with a leading seed axis."""
    rows = []
    for s in range(num_seeds):
        m, c, updates = jax.tree.map(lambda x: np.asarray(x)[s], host)
        rows.append({"seed": config.seed + first_seed + s, "wall_seconds": round(seconds, 3),
                     "steps_per_s": round(steps_per_s, 1), **_seed_row(config, agents, chunk, m, c, updates)})
    return rows


def _progress_line(config: Config, chunk: int, n_chunks: int, rows: list[dict], eta: float) -> str:
    def mean(key: str) -> float:
        vals = [r[key] for r in rows if r[key] is not None and math.isfinite(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    r0 = rows[0]
    phase = "perturbed" if (config.perturbs and r0["step"] > config.schedule.xi) else "protagonist-only"
    # the protagonist's epsilon and loss; the adversary's where the protagonist is scripted
    who, eps = ("", "epsilon") if config.learns_protagonist else ("adv ", "adversary_epsilon")
    return (
        f"[{config.name}] chunk {chunk}/{n_chunks} | steps {r0['step']:,}/{final_step(config):,} | "
        f"{r0['steps_per_s']:,.0f} steps/s | {who}eps {_fmt(r0[eps], '.3f')} | "
        f"return {_fmt(mean('episode_return'))} | progress {_fmt(mean('total_progress'))} | "
        f"cat/ep {_fmt(mean('catastrophe'))} | {who}loss "
        f"{_fmt(mean('protagonist_loss' if not who else 'adversary_loss'), '.4f')} | {phase} | ETA {_fmt_time(eta)}"
    )


RESUMABLE_KEY = "train.total_steps"
"""The one config key a resume may change (raised: the run is extended)."""


def _saved_num_seeds(run: RunDir, saved: Config) -> int:
    return int(run.info().get("num_seeds", len(run.seeds(saved))))


def _saved_first_seed(run: RunDir) -> int:
    """The sweep index of a run's first seed (run.json's ``first_seed``; 0 for runs written before it existed)."""
    return int(run.info().get("first_seed", 0))


def resume_changes(out_dir: str | Path, *, name: str | None = None, scale: str | None = None,
                   seed: int | None = None, num_seeds: int | None = None,
                   overrides: Sequence[str] = ()) -> int | None:
    """Check what a resume of ``out_dir`` was asked to change; the ``train.total_steps`` to extend it to, if any.

    ``name``, ``scale``, ``seed`` and ``num_seeds`` (None: not given) must be the
    saved run's; ``overrides`` (``--set`` strings) may only raise ``train.total_steps``.

    Raises:
      RunError: not a run directory, or something that cannot change on resume differs, named.
      ConfigError: a malformed ``--set``, or a ``train.total_steps`` that does not extend the run.
    """
    run = RunDir(out_dir)
    if not run.is_run():
        raise RunError(f"cannot resume: {run.path} has no config.yaml (not a run directory)")
    saved = run.config()
    fixed = {"--config": (name, saved.name), "--scale": (scale, saved.scale), "--seed": (seed, saved.seed),
             "--seeds": (num_seeds, _saved_num_seeds(run, saved))}
    for flag, (given, kept) in fixed.items():
        if given is not None and given != kept:
            raise RunError(f"cannot resume with {flag} {given}: {run.path} is a run of {flag} {kept}, which cannot "
                           f"change on resume (only --set {RESUMABLE_KEY}=N can, to extend the run)")
    total = None
    for text in overrides:
        update = parse_override(text)
        section, body = next(iter(update.items()))
        key = f"{section}.{next(iter(body))}" if isinstance(body, dict) and body else section
        if key != RESUMABLE_KEY:
            raise RunError(f"cannot resume with --set {text}: {key} cannot change on resume "
                           f"(only {RESUMABLE_KEY}, raised, to extend the run; saved config: {run.config_file})")
        total = override(saved, [text]).train.total_steps
    if total is not None:
        _extended(saved, total)
    return total


def _extended(saved: Config, total_steps: int) -> Config:
    """``saved`` with ``train.total_steps`` raised to ``total_steps``, validated (schedules must still fit)."""
    if total_steps <= saved.train.total_steps:
        raise ConfigError(f"cannot resume with {RESUMABLE_KEY}={total_steps}: to extend the run it must be greater "
                          f"than the run's {saved.train.total_steps}")
    return validate(dataclasses.replace(saved, train=dataclasses.replace(saved.train, total_steps=total_steps)))


def _open(config: Config | None, run: RunDir, resume: bool, num_seeds: int | None,
          total_steps: int | None, first_seed: int | None = None) -> tuple[Config, int, int]:
    """Check the run directory for a fresh run or a resume; the config, seed count and first seed index to run."""
    if resume:
        if not run.is_run():
            raise RunError(f"cannot resume: {run.path} has no config.yaml (not a run directory)")
        saved = run.config()
        if config is not None and config != saved:
            raise RunError(f"cannot resume: the given config differs from {run.config_file}")
        kept = _saved_num_seeds(run, saved)
        if num_seeds is not None and num_seeds != kept:
            raise RunError(f"cannot resume with {num_seeds} seed(s): {run.path} is a run of {kept}, "
                           "and the seeds cannot change on resume")
        first = _saved_first_seed(run)
        if first_seed is not None and first_seed != first:
            raise RunError(f"cannot resume with first seed index {first_seed}: {run.path} starts at seed index "
                           f"{first}, and the seeds cannot change on resume")
        config, num_seeds, first_seed = saved, kept, first
        if total_steps is not None:
            config = _extended(saved, total_steps)
    else:
        if config is None:
            raise ConfigError("a config is needed unless resuming")
        if total_steps is not None:
            raise ConfigError("total_steps is for extending a resumed run; set train.total_steps in the config")
        if run.has_checkpoints():
            raise RunError(f"{run.path} already holds checkpoints; pass --resume or choose another --out")
        num_seeds = 1 if num_seeds is None else num_seeds
        first_seed = 0 if first_seed is None else first_seed
    run.check_writable()
    if num_seeds < 1:
        raise ConfigError(f"--seeds must be >= 1; got {num_seeds}")
    if first_seed < 0:
        raise ConfigError(f"the first seed index must be >= 0; got {first_seed}")
    return config, num_seeds, first_seed


def _place(state: Any, sharding: Any) -> Any:
    """``state`` sharded over the seed axis, or committed to the first device: a restored state is
    committed, a fresh one would not be, and the chunk would lower (and compile) as another program."""
    return sweep.shard(state, sharding) if sharding is not None else jax.device_put(state, jax.devices()[0])


def _start(config: Config, run: RunDir, fns: Any, num_seeds: int, resume: bool, hparams: Any,
           checkpointer: Any, log: Callable[[str], None], first_seed: int = 0) -> tuple[Any, int, bool]:
    """The first state: fresh (and the run directory created), or restored; its chunk; sharded or not."""
    init_v, _ = sweep.vmap_seeds(fns.init, fns.train_chunk)
    sharding = sweep.seed_sharding(num_seeds)
    keys = sweep.shard(sweep.seed_keys(config.seed, num_seeds, first_seed), sharding)
    state = init_v(keys) if hparams is None else init_v(keys, sweep.shard(hparams, sharding))
    state = _place(state, sharding)
    if not resume:
        run.create(config, {
            "config": config.name, "scale": config.scale, "num_seeds": num_seeds, "first_seed": first_seed,
            "seeds": [config.seed + first_seed + i for i in range(num_seeds)],
            "devices": [str(d) for d in jax.devices()],
            "sharded": sharding is not None,
        }, state.hparams)
        return state, 0, sharding is not None
    state, meta = checkpointer.restore(state)
    run.truncate_metrics(int(meta["chunk"]))
    return _place(state, sharding), int(meta["chunk"]), sharding is not None


def _save_due(config: Config, step: int, every: int) -> bool:
    """Whether the chunk that ended at ``step`` crossed a multiple of ``every`` env steps."""
    per_chunk = config.chunk_iters * config.env.num_envs
    return step // every > (step - per_chunk) // every


def _save(config: Config, run_dir: RunDir, checkpointer: Any, state: Any, chunk: int, step: int,
          num_seeds: int, force: bool) -> None:
    """After a chunk: a policy snapshot every ``snapshot_every`` steps and at the end, a checkpoint
    every ``checkpoint_every`` steps (0: every chunk) and whenever ``force``d (last chunk, Ctrl-C)."""
    if _save_due(config, step, config.train.snapshot_every) or chunk == config.num_chunks:
        run_dir.save_snapshot(step, jax.device_get(policy_params(state)))
    every = config.train.checkpoint_every
    if every == 0 or _save_due(config, step, every) or force:
        checkpointer.save(step, state, {"chunk": chunk, "step": step, "num_seeds": num_seeds})


def run(
    config: Config | None,
    out_dir: str | Path,
    *,
    num_seeds: int | None = None,
    resume: bool = False,
    total_steps: int | None = None,
    log: Callable[[str], None] = _print,
    max_chunks: int | None = None,
    hparams: Any = None,
    first_seed: int | None = None,
) -> RunResult:
    """Train ``config`` for ``num_seeds`` vmapped seeds into ``out_dir``.

    Before it lowers the training chunk it empties JAX's in-memory caches (``jax.clear_caches()``),
    so that the chunk lowers as in a fresh process and loads from the persistent cache; jitted
    functions of your own then trace again on their next call (and load from that cache when they
    are in it).

    Args:
      config: the run's config; with ``resume`` it may be None (read from
        ``out_dir/config.yaml``) and must otherwise equal the saved one.
      out_dir: run directory (created).
      num_seeds: seeds ``config.seed + first_seed .. config.seed + first_seed + num_seeds - 1``,
        vmapped (default 1; with ``resume``: the saved run's, which a given value must equal).
      resume: continue from the latest complete checkpoint in ``out_dir``. A
        run that is already complete is restored and returned without
        compiling or training (``RunResult.complete``).
      total_steps: with ``resume``, extend the run to this many env steps
        (more than its saved ``train.total_steps``); config.yaml is updated
        once its checkpoint has been restored.
      log: where the start-up line (:func:`startup_line`, before anything compiles) and the
        progress lines go (default: printed and flushed).
      max_chunks: stop after this many chunks in this call (for tests and
        notebooks; the run can be resumed later).
      hparams: optional ``{name: AgentHParams}`` with leaves of leading axis
        ``num_seeds`` (a vmapped hyperparameter sweep; saved in hparams.json).
      first_seed: the sweep index of the run's first seed (default 0; with ``resume``:
        the saved run's). A run of ``num_seeds`` from index ``f`` trains seeds
        ``config.seed + f ..`` with exactly the keys (:func:`rararl_jax.sweep.seed_keys`)
        they have in one sweep of ``f + num_seeds`` seeds: how ``reproduce`` adds
        seeds to a finished sweep.

    Raises:
      RunError, ConfigError, CheckpointError: one-line descriptions.
    """
    run_dir = RunDir(out_dir)
    config, num_seeds, first_seed = _open(config, run_dir, resume, num_seeds, total_steps, first_seed)
    cache = enable_compilation_cache()
    fingerprint = chunk_fingerprint(config, num_seeds)
    if not (resume and final_step(config) in run_dir.checkpoint_steps()):  # else: complete, nothing compiles
        log(startup_line(config, run_dir.path, num_seeds, resume=resume, cache=cache,
                         cached=program_cached(cache, fingerprint), first_seed=first_seed))
    fns = make_train(config)
    checkpointer = run_dir.checkpointer(config.train.keep_checkpoints)
    state, start_chunk, sharded = _start(config, run_dir, fns, num_seeds, resume, hparams, checkpointer, log,
                                         first_seed)
    if total_steps is not None:
        run_dir.update_config(config)
    if start_chunk >= config.num_chunks:
        checkpointer.close()
        log(f"[{config.name}] {run_dir.path} is complete at {final_step(config):,} steps; to train it further: "
            f"--resume --out {run_dir.path} --set {RESUMABLE_KEY}=N (N > {config.train.total_steps:,})")
        return RunResult(run_dir.path, state, [], 0.0, False, start_chunk, complete=True)
    if resume:
        step = start_chunk * config.chunk_iters * config.env.num_envs
        log(f"resumed {run_dir.path} at chunk {start_chunk} (step {step:,})"
            + (f"; extended to {final_step(config):,} steps" if total_steps is not None else ""))
    _, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
    compiled, compile_s = compile_chunk(config, chunk_v, state, num_seeds, sharded, cache, fingerprint, log)
    # A resumed run hides the events written after its checkpoint, as metrics.jsonl drops those rows.
    purge = start_chunk * config.chunk_iters * config.env.num_envs + 1 if resume else None
    with contextlib.ExitStack() as stack:
        sinks = [stack.enter_context(tblog.EventLog(run_dir.tensorboard, purge_step=purge))]
        for factory in _ROW_SINKS.get():
            for sink in factory(config, run_dir, purge):
                stack.callback(sink.close)
                sinks.append(sink)
        state, chunk, all_rows, stopped = _train_chunks(config, run_dir, fns, compiled, state, start_chunk,
                                                        num_seeds, checkpointer, max_chunks, log, sinks, first_seed)
    checkpointer.close()
    return RunResult(run_dir.path, state, all_rows, compile_s, stopped is not None, chunk, stopped_by=stopped)


def _train_chunks(config, run_dir, fns, compiled, state, start_chunk, num_seeds, checkpointer, max_chunks, log,
                  sinks, first_seed=0):
    """The chunk loop of :func:`run`: train, log, write metrics (metrics.jsonl and the row ``sinks``:
    TensorBoard, any others) and checkpoints; stop after a chunk on Ctrl-C or SIGTERM.

    Returns:
      (state, chunks done in all, this call's metric rows, the signal that stopped it or None).
    """
    n_chunks, chunk, times, all_rows = config.num_chunks, start_chunk, [], []
    with Interrupt(log) as stop:
        while chunk < n_chunks and (max_chunks is None or chunk - start_chunk < max_chunks):
            t = time.perf_counter()
            state, metrics = compiled(state)
            updates = {name: agent.num_updates for name, agent in state.agents.items()}
            host = jax.device_get((metrics, state.counters, updates))
            times.append(time.perf_counter() - t)
            chunk += 1
            sps = config.chunk_iters * config.env.num_envs * num_seeds / times[-1]
            rows = _rows(config, fns.agents, chunk, host, times[-1], sps, num_seeds, first_seed)
            run_dir.append_metrics(rows)
            for sink in sinks:
                sink.write(rows)
            all_rows.extend(rows)
            log(_progress_line(config, chunk, n_chunks, rows, eta_seconds(times, n_chunks - chunk)))
            last = chunk == n_chunks or (max_chunks is not None and chunk - start_chunk >= max_chunks)
            asked = stop.requested is not None
            _save(config, run_dir, checkpointer, state, chunk, rows[0]["step"], num_seeds, last or asked)
            if asked:
                stop.done()
                log(f"[{config.name}] stopped at chunk {chunk}; resume with --resume --out {run_dir.path}")
                break
    return state, chunk, all_rows, stop.requested


__all__ = ["RESUMABLE_KEY", "RowSinks", "RunError", "RunResult", "chunk_fingerprint", "eta_seconds", "policy_params",
           "resume_changes", "row_sinks", "run", "startup_line"]
