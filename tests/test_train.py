"""The trainer end to end at smoke scale: CLI, phases, resume, seeds, sharding, bad input."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax import checkpoint as ckpt
from rararl_jax.cli import train_main
from rararl_jax.config import CONFIG_NAMES, ConfigError, load_config, load_saved_config
from rararl_jax.rundir import read_metrics

ROOT = Path(__file__).resolve().parents[1]


def _final_params(run_dir: Path):
    snaps = ckpt.list_snapshots(run_dir / "snapshots")
    return ckpt.load_snapshot(snaps[-1][1])


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _biggest(tree):
    """The largest leaf (a dense kernel, which differs across init keys; biases start at 0)."""
    return max(_leaves(tree), key=np.size)


@pytest.mark.parametrize("name", CONFIG_NAMES)
def test_each_config_writes_outputs_and_runs_every_phase(smoke_runs, name):
    run_dir = smoke_runs / name
    for f in ("config.yaml", "run.json", "metrics.jsonl", "training.png"):
        assert (run_dir / f).stat().st_size > 0, f
    assert ckpt.list_snapshots(run_dir / "snapshots")
    assert any(p.name.isdigit() for p in (run_dir / "checkpoints").iterdir())
    cfg = load_config(name, "smoke")
    rows = read_metrics(run_dir)
    assert len(rows) == cfg.num_chunks
    last = rows[-1]
    assert last["step"] == cfg.num_chunks * cfg.chunk_iters * cfg.env.num_envs
    assert last["protagonist_updates"] > 0
    # Protagonist-only phase: the first chunk ends at xi, before any perturbation.
    assert rows[0]["step"] <= cfg.schedule.xi
    assert rows[0]["adversary_steps"] == rows[0]["random_steps"] == 0
    if cfg.schedule.perturbation == "adversary":
        assert last["adversary_steps"] > 0 and last["adversary_updates"] > 0
        assert last["random_steps"] == 0
        # ~1 perturbation step per m + n = 11 steps after xi.
        after = last["step"] - cfg.schedule.xi
        assert abs(last["adversary_steps"] - after / 11) <= cfg.env.num_envs * 2
    elif cfg.schedule.perturbation == "random":
        assert last["random_steps"] > 0 and last["adversary_steps"] == 0
        assert last["adversary_updates"] == 0
    else:
        assert last["adversary_steps"] == last["random_steps"] == last["adversary_updates"] == 0
    assert all(np.isfinite(r["protagonist_loss"]) for r in rows[1:])


def test_risk_diagnostics_are_logged_per_chunk(smoke_runs):
    def col(name, key):
        return [r[key] for r in read_metrics(smoke_runs / name)]

    for name, agents in (("bsdqnrandriskaverse", ("protagonist",)),
                         ("bsdqnadvriskaverse", ("protagonist", "adversary"))):
        for agent in agents:
            # the adversary acts only after xi; every chunk where the agent acted has all three
            rows = [r for r in read_metrics(smoke_runs / name) if r[f"{agent}_steps"] > 0 and r["step"] > 160]
            assert rows, (name, agent)
            for r in rows:
                term, gap, flip = (r[f"{agent}_{k}"] for k in ("risk_term", "action_gap", "risk_flip"))
                assert term is not None and math.isfinite(term) and term >= 0, (name, agent, r)
                assert gap is not None and math.isfinite(gap) and gap >= 0, (name, agent, r)
                assert flip is not None and 0.0 <= flip <= 1.0, (name, agent, r)
    # lambda = 0: the term changes nothing
    assert all(v == 0.0 for v in col("bsdqnrand", "protagonist_risk_flip"))
    assert all(v == 0.0 for v in col("bsdqnrand", "protagonist_risk_term"))
    # k = 1: no ensemble, no diagnostics
    assert all(v is None or math.isnan(v) for v in col("dqn", "protagonist_risk_flip"))


def test_risk_summary_reduces_over_the_acting_steps_only():
    from rararl_jax.train import RiskMetrics, risk_summary

    nan = float("nan")
    term = np.array([[0.1, nan], [0.3, 0.2]], np.float32)  # [iterations, envs], NaN: did not act
    gap = np.array([[1.0, nan], [3.0, 2.0]], np.float32)
    flip = np.array([[1.0, nan], [0.0, 0.0]], np.float32)
    out = risk_summary({"protagonist": RiskMetrics(term, gap, flip)})
    assert out["protagonist_risk_term"] == pytest.approx(0.2)
    assert out["protagonist_action_gap"] == pytest.approx(2.0)
    assert out["protagonist_risk_flip"] == pytest.approx(1 / 3)
    assert math.isnan(out["adversary_risk_flip"])


@pytest.mark.slow
def test_resume_in_a_fresh_process_equals_uninterrupted(smoke_runs, tmp_path):
    name = "bsdqnadvriskaverse"
    out = tmp_path / "resumed"
    assert train_main(["--config", name, "--scale", "smoke", "--out", str(out), "--max-chunks", "1"]) == 0
    assert len(read_metrics(out)) == 1
    proc = subprocess.run(
        [sys.executable, "-m", "rararl_jax.train", "--resume", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "resumed" in proc.stdout
    ref, got = _final_params(smoke_runs / name), _final_params(out)
    for a, b in zip(_leaves(ref), _leaves(got)):
        np.testing.assert_array_equal(a, b)
    drop = ("wall_seconds", "steps_per_s")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in drop} for r in rows]  # noqa: E731
    assert strip(read_metrics(out)) == strip(read_metrics(smoke_runs / name))


@pytest.mark.slow
def test_seeds_differ_and_sharding_over_two_devices_matches(tmp_path):
    args = ["--config", "bsdqn", "--scale", "smoke", "--seeds", "4",
            "--set", "train.total_steps=160"]
    assert train_main(args + ["--out", str(tmp_path / "one")]) == 0
    rows = read_metrics(tmp_path / "one")
    assert sorted(r["seed"] for r in rows) == [0, 1, 2, 3]
    params = _final_params(tmp_path / "one")["protagonist"]
    kernel = _biggest(params)  # a dense kernel [4, ...]: differs by init across seeds
    assert kernel.shape[0] == 4
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.allclose(kernel[i], kernel[j])
    proc = subprocess.run(  # --cpu-devices 2: the CPU split into two JAX devices, the seeds sharded
        [sys.executable, "-m", "rararl_jax.train", *args, "--cpu-devices", "2", "--out", str(tmp_path / "two")],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    info = json.loads((tmp_path / "two" / "run.json").read_text())
    assert info["sharded"] and len(info["devices"]) == 2
    sharded = _final_params(tmp_path / "two")["protagonist"]
    # Per-device batches of 2 instead of 4 pick other CPU kernels, so floats differ in
    # the last bits, and Adam's first steps (about lr * sign(g)) can amplify that to a
    # few lr. Each seed must still match its own unsharded twin to that precision and
    # be far from every other seed (a seed mix-up would differ by the init scale).
    lr = load_config("bsdqn", "smoke").protagonist.learning_rate
    for a, b in zip(_leaves(params), _leaves(sharded)):
        np.testing.assert_allclose(a, b, atol=30 * lr, rtol=0)
    other = _biggest(sharded)
    for i in range(4):
        for j in range(4):
            if i != j:
                assert np.abs(kernel[i] - other[j]).max() > 100 * lr
    # The trajectories are the same: every env-side metric (returns, progress, catastrophes,
    # damage, step reward) and counter is exactly equal between the sharded and the
    # unsharded run; the network-side TD losses and Q means agree to float32 rounding.
    drop = ("wall_seconds", "steps_per_s")
    strip = lambda rs: [{k: v for k, v in r.items() if k not in drop} for r in rs]  # noqa: E731
    two = strip(read_metrics(tmp_path / "two"))

    def same(k, a, b):
        if k.endswith(("_loss", "_q")) and a is not None and b is not None:
            return abs(a - b) <= 1e-5 * max(abs(a), abs(b), 1e-3)
        return a == b

    diffs = [(i, k, a[k], b.get(k)) for i, (a, b) in enumerate(zip(strip(rows), two)) for k in a
             if not same(k, a[k], b.get(k))]
    assert len(two) == len(rows) and not diffs, diffs[:10]


def _cli(args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "rararl_jax.train", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--config", "nope"], "unknown config 'nope'"),
        (["--config", "dqn", "--set", "train.bogus=1"], "unknown config key 'train.bogus'"),
        (["--config", "dqn", "--set", "train.batch_size=big"], "must be an integer"),
        (["--config", "dqn", "--set", "env.num_envs=-2"], "must be > 0"),
        (["--config", "dqn", "--scale", "smoke", "--out", "/proc/nope"], "not writable"),
        (["--resume", "--out", "/nonexistent/run"], "cannot resume"),
    ],
)
def test_bad_input_gives_one_error_line(args, message):
    proc = _cli(args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr


@pytest.mark.parametrize("count, seeds, message", [
    (0, None, "--cpu-devices must be >= 1; got 0"),
    (2, 3, "--cpu-devices 2 shards the seeds: --seeds must be a multiple of 2 (got 3)"),
])
def test_cpu_devices_that_cannot_shard_are_one_error_before_jax_starts(count, seeds, message):
    from rararl_jax.cli import _cpu_devices

    with pytest.raises(ConfigError, match=re.escape(message)):
        _cpu_devices(count, seeds)


def _config_only_run(folder: Path, name: str, overrides=()) -> Path:
    """A run directory with only its config.yaml: every check of a resume's arguments happens before
    the checkpoints are read (a resume that went further would fail on the missing checkpoint instead)."""
    from rararl_jax.config import save_config

    folder.mkdir(parents=True)
    save_config(load_config(name, "smoke", overrides), folder / "config.yaml")
    return folder


@pytest.mark.parametrize(
    "name, saved, args, message",
    [
        ("bsdqn", (), ["--set", "train.batch_size=16"], "train.batch_size cannot change on resume"),
        ("bsdqn", (), ["--set", "train.total_steps=480"], "must be greater than the run's 480"),
        ("bsdqn", (), ["--set", "train.total_steps=big"], "must be an integer"),
        ("bsdqn", (), ["--seeds", "2"], "cannot resume with --seeds 2"),
        ("bsdqn", (), ["--config", "dqn"], "cannot resume with --config dqn"),
        ("bsdqn", (), ["--scale", "cpu"], "cannot resume with --scale cpu"),
        # The extended config is validated: the adversary's exploration must still end inside the run.
        ("bsdqnadv", ["train.total_steps=160"], ["--set", "train.total_steps=200"], "adversary_eps_finish"),
    ],
)
def test_resume_refuses_what_cannot_change(tmp_path, capsys, name, saved, args, message):
    run = _config_only_run(tmp_path / "run", name, saved)
    before = (run / "config.yaml").read_text()
    assert train_main(["--resume", "--out", str(run), *args]) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], captured.err
    assert captured.out == "" and (run / "config.yaml").read_text() == before


@pytest.mark.slow
def test_resuming_a_complete_run_says_so_and_extending_it_equals_a_longer_run(tmp_path, capsys):
    """A finished run is not compiled again: one line says it is complete and how to extend it.
    ``--set train.total_steps=N`` extends it, bit for bit the same as a run of N steps from the start."""
    short, longer = tmp_path / "short", tmp_path / "long"
    base = ["--config", "bsdqn", "--scale", "smoke"]
    assert train_main(base + ["--set", "train.total_steps=160", "--out", str(short)]) == 0
    capsys.readouterr()
    assert train_main(["--resume", "--out", str(short)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "is complete at 160 steps" in lines[0], lines
    assert "--set train.total_steps=N" in lines[0]
    assert len(read_metrics(short)) == 1
    assert train_main(["--resume", "--out", str(short), "--set", "train.total_steps=320"]) == 0
    out = capsys.readouterr().out
    assert "extended to 320 steps" in out and "compiled train_chunk" in out
    assert load_saved_config(short / "config.yaml") == load_config("bsdqn", "smoke", ["train.total_steps=320"])
    assert [r["step"] for r in read_metrics(short)] == [160, 320]
    assert train_main(base + ["--set", "train.total_steps=320", "--out", str(longer)]) == 0
    for a, b in zip(_leaves(_final_params(longer)), _leaves(_final_params(short))):
        np.testing.assert_array_equal(a, b)
    drop = ("wall_seconds", "steps_per_s")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in drop} for r in rows]  # noqa: E731
    assert strip(read_metrics(short)) == strip(read_metrics(longer))


@pytest.mark.slow
def test_corrupt_checkpoint_is_reported_and_not_damaged(smoke_runs, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_runs / "dqn", run)
    ckpts = run / "checkpoints"
    # Every checkpoint broken (a corrupt latest alone falls back to the previous one,
    # tests/test_checkpoint.py); nothing is left to resume from.
    for step_dir in (p for p in ckpts.iterdir() if p.name.isdigit()):
        for p in step_dir.rglob("*"):
            if p.is_file() and p.stat().st_size > 0 and "state" in str(p.relative_to(step_dir)):
                p.write_bytes(b"garbage")
    before = {p: p.read_bytes() for p in ckpts.rglob("*") if p.is_file()}
    proc = _cli(["--resume", "--out", str(run)])
    assert proc.returncode == 2
    assert "corrupt or incomplete" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert before == {p: p.read_bytes() for p in ckpts.rglob("*") if p.is_file()}
    # A fresh run into a directory that already holds checkpoints is refused too.
    proc = _cli(["--config", "dqn", "--scale", "smoke", "--out", str(run)])
    assert proc.returncode == 2 and "already holds checkpoints" in proc.stderr


@pytest.mark.slow
def test_train_chunk_retrace_guard_and_determinism():
    from rararl_jax.train import make_train

    cfg = load_config("bsdqnrand", "smoke", ["train.chunk_steps=16"])
    fns = make_train(cfg)
    chunk = jax.jit(fns.train_chunk)
    s1, m1 = chunk(fns.init(jax.random.key(3)))
    s2, m2 = chunk(fns.init(jax.random.key(3)))
    assert fns.trace_count() == 1  # same shapes: no retrace
    for a, b in zip(_leaves((s1.agents["protagonist"], m1)), _leaves((s2.agents["protagonist"], m2))):
        np.testing.assert_array_equal(a, b)
    s3, _ = chunk(fns.init(jax.random.key(4)))
    assert not np.array_equal(_biggest(s3.agents["protagonist"].params), _biggest(s1.agents["protagonist"].params))
    with pytest.raises(RuntimeError, match="traced 2 times"):
        jax.jit(jax.vmap(fns.train_chunk))(jax.vmap(fns.init)(jax.random.split(jax.random.key(0), 2)))


def test_checkpoint_every_skips_chunks_but_keeps_the_last(tmp_path):
    # chunks end at 160, 320, 480: every 320 steps saves at 320, and the last chunk always saves.
    args = ["--config", "bsdqn", "--scale", "smoke", "--set", "train.checkpoint_every=320",
            "--set", "train.keep_checkpoints=5", "--out", str(tmp_path / "run")]
    assert train_main(args) == 0
    saved = sorted(int(p.name) for p in (tmp_path / "run" / "checkpoints").iterdir() if p.name.isdigit())
    assert saved == [320, 480]
    assert load_config("bsdqn", "paper").train.checkpoint_every == 100_000


@pytest.mark.slow
def test_ctrl_c_saves_a_checkpoint_and_the_run_resumes(tmp_path, signal_at_chunk):
    import signal

    out = tmp_path / "interrupted"
    status, text = signal_at_chunk(["--config", "bsdqn", "--scale", "smoke", "--set", "train.total_steps=64000"],
                                   out, signal.SIGINT)
    assert status == 130, text
    assert "stopped at chunk" in text and "Traceback" not in text
    done = len(read_metrics(out))
    assert done >= 2
    steps = [int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit()]
    assert max(steps) == read_metrics(out)[-1]["step"]
    # An orbax write that was killed half-way leaves a temporary folder; resuming ignores it.
    (out / "checkpoints" / f"{max(steps) + 999}.orbax-checkpoint-tmp-1").mkdir()
    assert train_main(["--resume", "--out", str(out), "--max-chunks", "1"]) == 0
    rows = read_metrics(out)
    assert len(rows) == done + 1 and rows[-1]["chunk"] == done + 1


@pytest.mark.slow
def test_ctrl_c_during_the_first_compile_exits_quietly(tmp_path):
    """Two Ctrl-C while train_chunk compiles (an empty compilation cache, so it compiles afresh):
    status 130, one line, no traceback, promptly (not only once the compile is done)."""
    import signal
    import time

    out = tmp_path / "run"
    env = dict(os.environ, RARARL_CACHE_DIR=str(tmp_path / "xla-cache"))
    # A shell that runs pytest in the background starts it with SIGINT ignored, and an ignored signal
    # stays ignored in a child; a handled one is reset to the default: the trainer gets it as a user does.
    ours = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "rararl_jax.train", "--config", "bsdqn", "--scale", "smoke",
             "--out", str(out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )
    finally:
        signal.signal(signal.SIGINT, ours)
    deadline = time.time() + 120
    while not (out / "run.json").exists():  # written just before the compile starts
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    for _ in range(2):
        try:
            proc.send_signal(signal.SIGINT)
        except ProcessLookupError:  # already gone after the first
            break
        time.sleep(0.2)
    sent = time.time()
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr + stdout and "compiled train_chunk" not in stdout, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted"), stderr
    assert time.time() - sent < 10


def test_the_eta_leaves_out_the_first_chunk_once_later_ones_are_timed():
    from rararl_jax.runner import eta_seconds

    # The first chunk of a call paid one-time costs (30 s); the others take 2 s each.
    assert eta_seconds([30.0], 10) == pytest.approx(300.0)  # nothing better known yet
    assert eta_seconds([30.0, 2.0], 10) == pytest.approx(20.0)
    assert eta_seconds([30.0, 2.0, 4.0], 5) == pytest.approx(15.0)
    # The latest `window` chunks after the first: speed changes (e.g. the perturbation phase) show.
    assert eta_seconds([30.0, 1.0, 1.0, 3.0, 3.0], 2, window=2) == pytest.approx(6.0)
    assert eta_seconds([30.0, 2.0], 0) == 0.0
    assert math.isnan(eta_seconds([], 3))


@pytest.mark.slow
def test_pixel_trainer_stores_the_newest_frame_of_each_obs():
    """The pixel trainer writes ``env.frame(state)`` (the stack's last three
    channels) into the replay: after a chunk, each env's newest replay frame
    is the frame before the last step, i.e. channels 6:9 of the final stack
    (for envs whose last step did not restart the episode)."""
    from rararl_jax.train import make_train

    cfg = load_config("bsdqnadvriskaverse", "smoke", ["env.obs_type=pixels", "train.chunk_steps=16"])
    fns = make_train(cfg)
    state, metrics = jax.jit(fns.train_chunk)(fns.init(jax.random.key(0)))
    obs = np.asarray(state.env_state.obs)
    assert obs.shape == (cfg.env.num_envs, 84, 84, 12) and obs.dtype == np.uint8
    newest = np.asarray(state.replay.frames)[:, (int(state.replay.step) - 1) % state.replay.frames.shape[1]]
    kept = np.asarray(state.env_state.info["first"]) == 0
    assert kept.any()
    np.testing.assert_array_equal(newest[kept], obs[kept][..., 6:9])
    learned = metrics.learn["protagonist"]
    updated = np.asarray(learned.updated) > 0
    assert np.isfinite(np.asarray(learned.loss)[updated]).all()


@pytest.mark.slow
def test_a_fixed_scripted_protagonist_trains_a_learning_adversary():
    """Agents are data: the scripted driver as a protagonist that acts but never learns, against the
    config's learned adversary. Only the adversary is carried, updated and counted."""
    from rararl_jax import build, rollout
    from rararl_jax.env import scripted_driver
    from rararl_jax.schedule import ADVERSARY, PROTAGONIST
    from rararl_jax.train import make_train, summarize_chunk

    cfg = load_config("bsdqnadv", "smoke", ["train.chunk_steps=480"])
    driver = build.fixed_spec(PROTAGONIST, rollout.scripted_actor(scripted_driver, build.build_env(cfg)))
    fns = make_train(cfg, agents=build.Agents(driver, build.learner_spec(cfg, ADVERSARY)))
    state = fns.init(jax.random.key(0))
    assert set(state.agents) == set(state.heads) == set(state.hparams) == {"adversary"}
    state, metrics = jax.jit(fns.train_chunk)(state)
    steps = np.asarray(state.counters.actor_steps)
    assert steps[PROTAGONIST] > 10 * steps[ADVERSARY] > 0 and steps[2] == 0  # no random perturber
    assert int(state.agents["adversary"].num_updates) > 0 and set(metrics.learn) == {"adversary"}
    summary = summarize_chunk(jax.device_get(metrics))
    assert np.isnan(summary["protagonist_loss"]) and np.isfinite(summary["adversary_loss"])


def test_advscripted_trains_from_the_cli_like_the_six(tmp_path):
    """The reference configuration: the adversary learns against the scripted driver; only it is carried,
    updated and snapshotted; its epsilon runs on its own clock from xi and ends inside the run."""
    out = tmp_path / "advscripted"
    assert train_main(["--config", "advscripted", "--scale", "smoke", "--out", str(out)]) == 0
    cfg = load_config("advscripted", "smoke")
    rows = read_metrics(out)
    assert len(rows) == cfg.num_chunks and (out / "training.png").stat().st_size > 0
    assert set(_final_params(out)) == {"adversary"}
    last = rows[-1]
    assert last["protagonist_updates"] == 0 and last["adversary_updates"] > 0
    assert last["epsilon"] is None and rows[0]["adversary_epsilon"] == 1.0 and last["adversary_epsilon"] == 0.02
    assert rows[0]["adversary_steps"] == 0 and last["adversary_steps"] > 0 and last["random_steps"] == 0
    assert np.isfinite(last["adversary_loss"]) and last["protagonist_loss"] is None
