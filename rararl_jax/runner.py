"""The host loop around the jitted trainer: chunks, progress, metrics rows, checkpoints, snapshots.

:func:`run` is what ``python -m rararl_jax.train`` calls, and what notebooks
and ``reproduce`` call too. What it writes, and where, is
:class:`rararl_jax.rundir.RunDir`'s business.

Ctrl-C finishes the running chunk, saves a checkpoint and exits; a second
Ctrl-C stops at once (the previous checkpoint stays intact).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from rararl_jax import build, schedule, sweep
from rararl_jax._xla import enable_compilation_cache
from rararl_jax.config import Config, ConfigError
from rararl_jax.rundir import RunDir, RunError, final_step
from rararl_jax.train import AGENT_NAMES, TrainState, make_train, summarize_chunk


def _count_files(path: Path | None) -> int:
    if path is None or not path.exists():
        return 0
    return sum(1 for _ in path.rglob("*") if _.is_file())


def _fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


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


class _Interrupt:
    """SIGINT handler: the first Ctrl-C asks the loop to stop after this chunk."""

    def __init__(self, log: Callable[[str], None]):
        self.requested = False
        self._log = log
        self._old = None

    def __enter__(self):
        try:
            self._old = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread (e.g. some notebook runners)
            self._old = None
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self._log("Ctrl-C: finishing this chunk, then saving a checkpoint (Ctrl-C again to abort)")

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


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
          steps_per_s: float, num_seeds: int) -> list[dict[str, Any]]:
    """One metrics row per seed; ``host`` = (metrics, counters, update counts) with a leading seed axis."""
    rows = []
    for s in range(num_seeds):
        m, c, updates = jax.tree.map(lambda x: np.asarray(x)[s], host)
        rows.append({"seed": config.seed + s, "wall_seconds": round(seconds, 3),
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


def _open(config: Config | None, run: RunDir, resume: bool, num_seeds: int) -> tuple[Config, int]:
    """Check the run directory for a fresh run or a resume; the config and seed count to run."""
    if resume:
        if not run.is_run():
            raise RunError(f"cannot resume: {run.path} has no config.yaml (not a run directory)")
        saved = run.config()
        if config is not None and config != saved:
            raise RunError(f"cannot resume: the given config differs from {run.config_file}")
        config, num_seeds = saved, int(run.info().get("num_seeds", num_seeds))
    else:
        if config is None:
            raise ConfigError("a config is needed unless resuming")
        if run.has_checkpoints():
            raise RunError(f"{run.path} already holds checkpoints; pass --resume or choose another --out")
    run.check_writable()
    if num_seeds < 1:
        raise ConfigError(f"--seeds must be >= 1; got {num_seeds}")
    return config, num_seeds


def _compile(config: Config, chunk_v: Callable, state: Any, num_seeds: int, sharded: bool,
             log: Callable[[str], None]) -> tuple[Any, float]:
    """Compile the seed-vmapped chunk (from JAX's persistent cache when it is there); the time taken."""
    cache = enable_compilation_cache()
    files_before = _count_files(cache)
    t0 = time.perf_counter()
    compiled = chunk_v.lower(state).compile()
    compile_s = time.perf_counter() - t0
    cached = cache is not None and _count_files(cache) == files_before
    log(f"[{config.name}] compiled train_chunk in {compile_s:.1f}s "
        f"({'from the persistent cache' if cached else 'fresh compile, now cached'}"
        f"{': ' + str(cache) if cache else ''}); {num_seeds} seed(s) on "
        f"{len(jax.devices())} device(s){', sharded' if sharded else ''}")
    return compiled, compile_s


def _start(config: Config, run: RunDir, fns: Any, num_seeds: int, resume: bool, hparams: Any,
           checkpointer: Any, log: Callable[[str], None]) -> tuple[Any, int, bool]:
    """The first state: fresh (and the run directory created), or restored; its chunk; sharded or not."""
    init_v, _ = sweep.vmap_seeds(fns.init, fns.train_chunk)
    sharding = sweep.seed_sharding(num_seeds)
    keys = sweep.shard(sweep.seed_keys(config.seed, num_seeds), sharding)
    state = init_v(keys) if hparams is None else init_v(keys, sweep.shard(hparams, sharding))
    state = sweep.shard(state, sharding)
    if not resume:
        run.create(config, {
            "config": config.name, "scale": config.scale, "num_seeds": num_seeds,
            "seeds": [config.seed + i for i in range(num_seeds)],
            "devices": [str(d) for d in jax.devices()],
            "sharded": sharding is not None,
        }, state.hparams)
        return state, 0, sharding is not None
    state, meta = checkpointer.restore(state)
    run.truncate_metrics(int(meta["chunk"]))
    log(f"resumed {run.path} at chunk {int(meta['chunk'])} (step {meta['step']:,})")
    return sweep.shard(state, sharding), int(meta["chunk"]), sharding is not None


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
    num_seeds: int = 1,
    resume: bool = False,
    log: Callable[[str], None] = print,
    max_chunks: int | None = None,
    hparams: Any = None,
) -> RunResult:
    """Train ``config`` for ``num_seeds`` vmapped seeds into ``out_dir``.

    Args:
      config: the run's config; with ``resume`` it may be None (read from
        ``out_dir/config.yaml``) and must otherwise equal the saved one.
      out_dir: run directory (created).
      num_seeds: seeds ``config.seed .. config.seed + num_seeds - 1``, vmapped.
      resume: continue from the latest complete checkpoint in ``out_dir``.
      log: where progress lines go.
      max_chunks: stop after this many chunks in this call (for tests and
        notebooks; the run can be resumed later).
      hparams: optional ``{name: AgentHParams}`` with leaves of leading axis
        ``num_seeds`` (a vmapped hyperparameter sweep; saved in hparams.json).

    Raises:
      RunError, ConfigError, CheckpointError: one-line descriptions.
    """
    run_dir = RunDir(out_dir)
    config, num_seeds = _open(config, run_dir, resume, num_seeds)
    fns = make_train(config)
    checkpointer = run_dir.checkpointer(config.train.keep_checkpoints)
    state, start_chunk, sharded = _start(config, run_dir, fns, num_seeds, resume, hparams, checkpointer, log)
    _, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
    compiled, compile_s = _compile(config, chunk_v, state, num_seeds, sharded, log)
    n_chunks, chunk, times, all_rows, interrupted = config.num_chunks, start_chunk, [], [], False
    with _Interrupt(log) as stop:
        while chunk < n_chunks and (max_chunks is None or chunk - start_chunk < max_chunks):
            t = time.perf_counter()
            state, metrics = compiled(state)
            updates = {name: agent.num_updates for name, agent in state.agents.items()}
            host = jax.device_get((metrics, state.counters, updates))
            times.append(time.perf_counter() - t)
            chunk += 1
            sps = config.chunk_iters * config.env.num_envs * num_seeds / times[-1]
            rows = _rows(config, fns.agents, chunk, host, times[-1], sps, num_seeds)
            run_dir.append_metrics(rows)
            all_rows.extend(rows)
            log(_progress_line(config, chunk, n_chunks, rows, float(np.mean(times[-5:])) * (n_chunks - chunk)))
            last = chunk == n_chunks or (max_chunks is not None and chunk - start_chunk >= max_chunks)
            _save(config, run_dir, checkpointer, state, chunk, rows[0]["step"], num_seeds, last or stop.requested)
            if stop.requested:
                interrupted = True
                log(f"[{config.name}] stopped at chunk {chunk}; resume with --resume --out {run_dir.path}")
                break
    checkpointer.close()
    return RunResult(run_dir.path, state, all_rows, compile_s, interrupted, chunk)


__all__ = ["RunError", "RunResult", "policy_params", "run"]
