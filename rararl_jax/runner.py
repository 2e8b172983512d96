"""The host loop around the jitted trainer: chunks, progress, metrics, checkpoints.

:func:`run` is what ``python -m rararl_jax.train`` calls, and what notebooks
and ``reproduce`` call too. A run directory holds::

    RUN/config.yaml        the resolved config
    RUN/run.json           seeds and other run-level facts
    RUN/metrics.jsonl      one row per chunk and seed
    RUN/checkpoints/STEP   full resumable state (latest `train.keep_checkpoints`), after every
                           chunk or every `train.checkpoint_every` steps
    RUN/snapshots/STEP     policy-only parameters every `train.snapshot_every` steps
    RUN/training.png       the learning curve, written at the end

Ctrl-C finishes the running chunk, saves a checkpoint and exits; a second
Ctrl-C stops at once (the previous checkpoint stays intact).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from rararl_jax import checkpoint as ckpt
from rararl_jax import sweep
from rararl_jax.config import Config, ConfigError, load_saved_config, save_config
from rararl_jax.train import TrainState, epsilon_at, make_train, summarize_chunk


class RunError(RuntimeError):
    """A problem with the run directory or its contents, in one line."""


def default_cache_dir() -> Path:
    """Where JAX's persistent compilation cache lives (``RARARL_CACHE_DIR`` overrides)."""
    env = os.environ.get("RARARL_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rararl_jax" / "xla"


def enable_compilation_cache(path: Path | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache so a second launch skips compiling."""
    path = default_cache_dir() if path is None else Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def _count_files(path: Path | None) -> int:
    if path is None or not path.exists():
        return 0
    return sum(1 for _ in path.rglob("*") if _.is_file())


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as err:
        raise RunError(f"output directory {out} is not writable ({err.strerror or err})") from None


def _fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _fmt(x: float, spec: str = ".2f") -> str:
    return format(x, spec) if math.isfinite(x) else "-"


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


def _seed_rows(config: Config, chunk: int, metrics: Any, counters: Any, seconds: float,
               steps_per_s: float, num_seeds: int) -> list[dict[str, Any]]:
    rows = []
    for s in range(num_seeds):
        m = jax.tree.map(lambda x: np.asarray(x)[s], metrics)
        c = jax.tree.map(lambda x: int(np.asarray(x)[s]), counters)
        step = c.env_steps
        eps_p, eps_a = epsilon_at(config, step)
        row = {
            "config": config.name,
            "scale": config.scale,
            "seed": config.seed + s,
            "chunk": chunk,
            "step": step,
            "wall_seconds": round(seconds, 3),
            "steps_per_s": round(steps_per_s, 1),
            "epsilon": round(eps_p, 4),
            "adversary_epsilon": round(eps_a, 4) if config.learns_adversary else None,
            **{k: v for k, v in dataclasses.asdict(c).items() if k != "env_steps"},
            **summarize_chunk(m),
        }
        rows.append(row)
    return rows


def _progress_line(config: Config, chunk: int, n_chunks: int, rows: list[dict], eta: float) -> str:
    def mean(key: str) -> float:
        vals = [r[key] for r in rows if r[key] is not None and math.isfinite(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    r0 = rows[0]
    total = n_chunks * config.chunk_iters * config.env.num_envs
    phase = "perturbed" if (config.perturbs and r0["step"] > config.schedule.xi) else "protagonist-only"
    return (
        f"[{config.name}] chunk {chunk}/{n_chunks} | steps {r0['step']:,}/{total:,} | "
        f"{r0['steps_per_s']:,.0f} steps/s | eps {r0['epsilon']:.3f} | "
        f"return {_fmt(mean('episode_return'))} | progress {_fmt(mean('total_progress'))} | "
        f"cat/ep {_fmt(mean('catastrophe'))} | loss {_fmt(mean('protagonist_loss'), '.4f')} | "
        f"{phase} | ETA {_fmt_time(eta)}"
    )


def _jsonable(value: Any) -> Any:
    """NaN/inf become null so that metrics.jsonl is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("a") as f:
        for r in rows:
            f.write(json.dumps({k: _jsonable(v) for k, v in r.items()}) + "\n")


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    """All rows of ``RUN/metrics.jsonl``."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _truncate_metrics(path: Path, last_chunk: int) -> None:
    """Drop rows written after the checkpoint we resume from."""
    if not path.exists():
        return
    keep = [line for line in path.read_text().splitlines()
            if line.strip() and json.loads(line)["chunk"] <= last_chunk]
    path.write_text("".join(line + "\n" for line in keep))


def policy_params(state: TrainState) -> dict[str, Any]:
    """The acting networks' parameters (what a policy snapshot holds)."""
    return {"protagonist": state.protagonist.params, "adversary": state.adversary.params}


def run(
    config: Config | None,
    out_dir: str | Path,
    *,
    num_seeds: int = 1,
    resume: bool = False,
    log: Callable[[str], None] = print,
    max_chunks: int | None = None,
    hparams: Any = None,
    plot: bool = True,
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
      hparams: optional stacked :class:`~rararl_jax.train.HParams` with a
        leading axis of ``num_seeds`` (a vmapped hyperparameter sweep).
      plot: write ``training.png`` at the end.

    Raises:
      RunError, ConfigError, CheckpointError: one-line descriptions.
    """
    out = Path(out_dir)
    ckpt_dir = out / "checkpoints"
    if resume:
        if not (out / "config.yaml").exists():
            raise RunError(f"cannot resume: {out} has no config.yaml (not a run directory)")
        saved = load_saved_config(out / "config.yaml")
        if config is not None and config != saved:
            raise RunError(f"cannot resume: the given config differs from {out / 'config.yaml'}")
        config = saved
        run_info = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
        num_seeds = int(run_info.get("num_seeds", num_seeds))
        _check_writable(out)
    else:
        if config is None:
            raise ConfigError("a config is needed unless resuming")
        if ckpt_dir.exists() and any(p.name.isdigit() for p in ckpt_dir.iterdir()):
            raise RunError(f"{out} already holds checkpoints; pass --resume or choose another --out")
        _check_writable(out)
    if num_seeds < 1:
        raise ConfigError(f"--seeds must be >= 1; got {num_seeds}")

    cache = enable_compilation_cache()
    fns = make_train(config)
    init_v, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
    sharding = sweep.seed_sharding(num_seeds)
    keys = sweep.seed_keys(config.seed, num_seeds)
    state = init_v(sweep.shard(keys, sharding), sweep.shard(hparams, sharding)) if hparams is not None \
        else init_v(sweep.shard(keys, sharding))
    state = sweep.shard(state, sharding)

    checkpointer = ckpt.Checkpointer(ckpt_dir, keep=config.train.keep_checkpoints)
    start_chunk = 0
    if resume:
        state, meta = checkpointer.restore(state)
        state = sweep.shard(state, sharding)
        start_chunk = int(meta["chunk"])
        _truncate_metrics(out / "metrics.jsonl", start_chunk)
        log(f"resumed {out} at chunk {start_chunk} (step {meta['step']:,})")
    else:
        save_config(config, out / "config.yaml")
        (out / "run.json").write_text(json.dumps({
            "config": config.name, "scale": config.scale, "num_seeds": num_seeds,
            "seeds": [config.seed + i for i in range(num_seeds)],
            "devices": [str(d) for d in jax.devices()],
            "sharded": sharding is not None,
        }, indent=2))

    files_before = _count_files(cache)
    t0 = time.perf_counter()
    compiled = chunk_v.lower(state).compile()
    compile_s = time.perf_counter() - t0
    cached = cache is not None and _count_files(cache) == files_before
    log(f"[{config.name}] compiled train_chunk in {compile_s:.1f}s "
        f"({'from the persistent cache' if cached else 'fresh compile, now cached'}"
        f"{': ' + str(cache) if cache else ''}); {num_seeds} seed(s) on "
        f"{len(jax.devices())} device(s){', sharded' if sharding is not None else ''}")

    n_chunks = config.num_chunks
    steps_per_chunk = config.chunk_iters * config.env.num_envs
    all_rows: list[dict[str, Any]] = []
    chunk = start_chunk
    interrupted = False
    times: list[float] = []
    with _Interrupt(log) as stop:
        while chunk < n_chunks and (max_chunks is None or chunk - start_chunk < max_chunks):
            t = time.perf_counter()
            state, metrics = compiled(state)
            metrics, counters = jax.device_get((metrics, state.counters))
            dt = time.perf_counter() - t
            times.append(dt)
            chunk += 1
            sps = steps_per_chunk * num_seeds / dt
            rows = _seed_rows(config, chunk, metrics, counters, dt, sps, num_seeds)
            _write_rows(out / "metrics.jsonl", rows)
            all_rows.extend(rows)
            eta = float(np.mean(times[-5:])) * (n_chunks - chunk)
            log(_progress_line(config, chunk, n_chunks, rows, eta))
            step = rows[0]["step"]
            prev = step - steps_per_chunk
            if step // config.train.snapshot_every > prev // config.train.snapshot_every or chunk == n_chunks:
                ckpt.save_snapshot(out / "snapshots", step, jax.device_get(policy_params(state)))
            every = config.train.checkpoint_every
            last = chunk == n_chunks or (max_chunks is not None and chunk - start_chunk >= max_chunks)
            if every == 0 or step // every > prev // every or last or stop.requested:
                checkpointer.save(step, state, {"chunk": chunk, "step": step, "num_seeds": num_seeds})
            if stop.requested:
                interrupted = True
                log(f"[{config.name}] stopped at chunk {chunk}; resume with --resume --out {out}")
                break
    checkpointer.close()
    if plot and not interrupted:
        from rararl_jax import figures

        figures.plot_training_curves(read_metrics(out), out / "training.png", xi=config.schedule.xi
                                    if config.perturbs else None)
    return RunResult(out, state, all_rows, compile_s, interrupted, chunk)

