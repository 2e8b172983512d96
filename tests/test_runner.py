"""The host loop's start-up line (before anything compiles) and its TensorBoard events across a resume."""

from __future__ import annotations

from pathlib import Path

import pytest

from rararl_jax import _xla, runner, tblog
from rararl_jax.config import load_config
from rararl_jax.rundir import RunDir


def test_the_index_knows_what_the_cache_holds(tmp_path):
    cache = tmp_path / "xla"
    cache.mkdir()
    assert not _xla.program_cached(cache, "f1")
    (cache / "jit_chunk-abc-cache").write_bytes(b"x")
    _xla.remember_program(cache, "f1", {"jit_chunk-abc-cache"})  # a fresh compile added this file
    assert _xla.program_cached(cache, "f1") and not _xla.program_cached(cache, "f2")
    assert _xla.cache_files(cache) == {"jit_chunk-abc-cache"}  # the index itself is not JAX's
    (cache / "jit_chunk-abc-cache").unlink()  # evicted or deleted: a fresh compile again
    assert not _xla.program_cached(cache, "f1")
    _xla.remember_program(cache, "f3", set(), loaded=True)  # loaded from the cache before the index knew it
    assert _xla.program_cached(cache, "f3")
    _xla.remember_program(cache, "f4", set())  # compiled, too fast to be cached: still not in the cache
    assert not _xla.program_cached(cache, "f4")
    assert not _xla.program_cached(None, "f3")


def test_the_cache_watch_tells_a_load_from_a_fresh_compile(tmp_path):
    import jax
    import jax.numpy as jnp

    from rararl_jax._xla import enable_compilation_cache

    cache = enable_compilation_cache()
    fn = jax.jit(lambda x: jnp.sin(x) * 3.0)
    with _xla.CacheWatch(cache, "jit_no_such_program") as watch:
        fn.lower(jnp.ones(3)).compile()
    assert watch.added == set()  # files of other programs (or processes) are not this program's
    if cache is not None:
        (cache / "jit_no_such_program-0-cache").write_bytes(b"")
        with _xla.CacheWatch(cache, "jit_no_such_program") as watch:
            pass
        assert watch.added == set()  # it was there before the block
        (cache / "jit_no_such_program-0-cache").unlink()


def test_fingerprints_leave_out_the_seed_and_length_and_nothing_else():
    config = load_config("bsdqn", "smoke")
    fp = runner.chunk_fingerprint(config, 1)
    assert runner.chunk_fingerprint(load_config("bsdqn", "smoke", seed=7), 1) == fp
    assert runner.chunk_fingerprint(load_config("bsdqn", "smoke", ["train.total_steps=960"]), 1) == fp
    assert runner.chunk_fingerprint(config, 2) != fp
    assert runner.chunk_fingerprint(load_config("bsdqn", "smoke", ["train.batch_size=16"]), 1) != fp


@pytest.mark.parametrize("cache, cached, says", [
    ("xla", False, "compiling train_chunk: a fresh compile, which can take minutes; cached afterwards in"),
    ("xla", True, "compiling train_chunk: loading it from the persistent cache in"),
    (None, False, "compiling train_chunk: a fresh compile (no persistent cache:"),
])
def test_the_startup_line_says_what_trains_where_and_how_it_compiles(tmp_path, cache, cached, says):
    config = load_config("bsdqnadvriskaverse", "cpu", seed=3)
    line = runner.startup_line(config, tmp_path / "run", 4, resume=False, cache=cache and tmp_path / cache,
                               cached=cached)
    assert line.startswith("[bsdqnadvriskaverse] scale cpu | 4 seeds (3-6) | 16 envs | "
                           "200,000 env steps (20 chunks of 10,000) | perturbations from step 120,000 | ")
    assert f"| run directory {tmp_path / 'run'} | " in line and says in line
    assert "\n" not in line and "chunk 1/" not in line  # one line, which the notebooks' bar does not take


def test_a_run_prints_the_startup_line_first_and_resumes_its_events(smoke_runs, tmp_path, read_scalars):
    # The smoke_runs fixture compiled this program in this process, so both launches load it from the cache,
    # whatever other tests traced before (runner.run empties JAX's trace caches before it lowers the chunk).
    config = load_config("bsdqnadvriskaverse", "smoke")
    out = tmp_path / "run"
    lines: list[str] = []
    runner.run(config, out, max_chunks=2, log=lines.append)
    assert lines[0].startswith("[bsdqnadvriskaverse] scale smoke | 1 seed (0) | 4 envs | 480 env steps")
    assert f"run directory {out} |" in lines[0] and "compiling train_chunk" in lines[0]
    assert lines[1].startswith("[bsdqnadvriskaverse] compiled train_chunk")
    forecast = "loading it from the persistent cache" in lines[0]
    assert forecast and forecast == ("(from the persistent cache" in lines[1])
    run = RunDir(out)
    # A kill after chunk 2 whose checkpoint is at chunk 1: metrics.jsonl and the events go back to it.
    for step_dir in run.checkpoints.iterdir():
        if step_dir.name == str(2 * 160):
            step_dir.rename(run.checkpoints / "tmp-killed")
    resumed: list[str] = []
    runner.run(None, out, resume=True, log=resumed.append)
    assert resumed[0].startswith("[bsdqnadvriskaverse] scale smoke") and f"resuming {out} |" in resumed[0]
    # The restored state lowers the same program as a fresh one: the resumed launch loads it too.
    assert "loading it from the persistent cache" in resumed[0]
    assert any(line.startswith("[bsdqnadvriskaverse] compiled train_chunk") and "(from the persistent cache" in line
               for line in resumed)
    rows = run.read_metrics()
    assert [r["step"] for r in rows] == [160, 320, 480]
    events = read_scalars(tblog.seed_folder(run.tensorboard, 0))
    assert sorted(events["protagonist/loss"]) == [160, 320, 480]
    for r in rows:
        assert events["protagonist/loss"][r["step"]] == pytest.approx(r["protagonist_loss"], rel=1e-6)
        assert events["adversary/steps"][r["step"]] == r["adversary_steps"]
    assert len(list(tblog.seed_folder(run.tensorboard, 0).iterdir())) == 2
