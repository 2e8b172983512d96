"""Evaluation under the three conditions, and the reproduction pipeline at smoke scale."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax import names
from rararl_jax.cli import evaluate_main
from rararl_jax.build import build_env
from rararl_jax.config import load_config
from rararl_jax.env import make_env, scripted_driver, wall_seeker

EPISODES, STEPS = 6, 300


@pytest.fixture(scope="module")
def env():
    return make_env("michigan", obs_type="state", max_steps=STEPS)


def _run(env, perturber):
    driver = ev.scripted_actor(scripted_driver, env)
    return ev.evaluate_actors(env, driver, perturber, num_episodes=EPISODES, max_steps=STEPS)


def test_scripted_driver_has_no_catastrophe_unperturbed(env):
    res = _run(env, None)
    assert res["catastrophe"] == 0.0 and res["catastrophe_std"] == 0.0
    assert res["perturbations"] == 0.0
    assert res["length"] == STEPS
    # It makes real progress: a good driver's step reward is positive on average.
    assert res["total_progress"] > 0.3 * STEPS * 0.1
    assert res["pure_progress"] >= res["total_progress"]


@pytest.mark.slow
def test_wall_seeker_as_adversary_is_worse_than_random():
    """Full 1000-step episodes, 64 of them (the premise is statistical: with 16 the two tied at
    -1.25; tests/test_premise.py has it with 256, benchmarks/premise.py with 512)."""
    env = make_env("michigan", obs_type="state", max_steps=1000)
    driver = ev.scripted_actor(scripted_driver, env)
    rand, seek = (ev.evaluate_actors(env, driver, pert, num_episodes=64, max_steps=1000)
                  for pert in (ev.random_actor(), ev.scripted_actor(wall_seeker, env)))
    # one perturbation after every 10 protagonist steps (a car stuck at the wall ends its episode early)
    assert 900 < rand["length"] <= 1000 and abs(rand["perturbations"] - rand["length"] / 11) <= 1
    assert seek["catastrophe"] < rand["catastrophe"] - 0.25, (seek["catastrophe"], rand["catastrophe"])
    assert seek["crashed"] > rand["crashed"], (seek["crashed"], rand["crashed"])  # a share of episodes


@pytest.mark.slow
def test_recorded_frames_are_images(env):
    driver = ev.scripted_actor(scripted_driver, env)
    _, rec = ev.run_episodes(env, driver, ev.random_actor(), jax.random.key(0),
                             num_episodes=1, max_steps=23, record=True)
    assert rec.frames.shape == (23, 1, 84, 84, 3) and rec.frames.dtype == np.uint8
    assert list(np.asarray(rec.actors)[:, 0]).count(1) == 2  # steps 10 and 21


def test_fixed_starts_are_spread_around_the_lap_and_shared_by_every_model():
    cfg_a, cfg_b = load_config("dqn", "smoke"), load_config("bsdqnadvriskaverse", "smoke")
    a, b = ev.Evaluator(cfg_a, episodes=8), ev.Evaluator(cfg_b, episodes=8)
    np.testing.assert_array_equal(jax.random.key_data(a.starts), jax.random.key_data(b.starts))
    # An env built separately, as another process would, gets the same keys.
    other = make_env(cfg_b.env.track, obs_type=cfg_b.env.obs_type, max_steps=cfg_b.eval.max_steps)
    np.testing.assert_array_equal(jax.random.key_data(ev.start_keys(other, 8)), jax.random.key_data(a.starts))
    start = jax.jit(jax.vmap(a.env.reset))(a.starts).pipeline_state
    # One start in each eighth of the lap; the other start draws differ by episode.
    length = float(a.env.track.length)
    assert sorted((np.asarray(start.car.s) % length // (length / 8)).astype(int)) == list(range(8))
    assert len(np.unique(np.asarray(start.car.speed))) == 8


def test_two_models_drive_the_same_episodes(env):
    """Different drivers get the same random perturbation steps on the same starts, and drive differently."""
    starts = ev.start_keys(env, 3)

    @jax.jit
    def episodes(key, action):
        const = ev.Actor(lambda k, s: jnp.full((s.obs.shape[0],), action, jnp.int32))
        return ev.run_episodes(env, const, ev.random_actor(), key, num_episodes=3, max_steps=12,
                               starts=starts, record=True, frames=False)[1]

    one, other = (episodes(jax.random.key(ev.EVAL_SEED), a) for a in (1, 4))
    np.testing.assert_array_equal(one.actors, other.actors)
    assert not np.array_equal(one.metrics["speed"], other.metrics["speed"])


def test_the_scripted_victim_and_named_attackers(smoke_runs):
    cfg = load_config("bsdqn", "smoke")
    adv = ev.final_adversary(smoke_runs / "bsdqnadvriskaverse")
    assert "bsdqnadvriskaverse adversary, snapshot 480, seed 0" in adv.source
    e = ev.Evaluator(cfg, adv, attackers={"wall_seeker": "wall_seeker"}, episodes=3, max_steps=40)
    assert e.conditions() == ("none", "random", "adversarial", "wall_seeker")
    alone = e.evaluate_fixed(ev.REFERENCE_DRIVER, "none")
    driver = ev.scripted_actor(scripted_driver, e.env)
    want = ev.evaluate_actors(e.env, driver, None, num_episodes=3, max_steps=40)
    for k in ("total_progress", "catastrophe", "crashed", "length"):
        assert alone[k] == pytest.approx(want[k]), k
    seek = e.evaluate_fixed(ev.REFERENCE_DRIVER, "wall_seeker")
    assert seek["perturbations"] == pytest.approx(40 // 11 + (40 % 11 == 10))
    assert e.evaluate_fixed(ev.REFERENCE_DRIVER, "adversarial")["perturbations"] == seek["perturbations"]
    with pytest.raises(ValueError, match="unknown scripted perturber 'wall_seker'"):
        ev.Evaluator(cfg, attackers={"typo": "wall_seker"})


def test_evaluate_cli_on_a_trained_run(smoke_runs, capsys):
    run = smoke_runs / "bsdqn"
    rc = evaluate_main([str(run), "--adversary", str(smoke_runs / "bsdqnadvriskaverse")])
    assert rc == 0
    out = capsys.readouterr().out
    for cond in names.PAPER_CONDITIONS:
        assert cond in out
    rows = json.loads((run / "eval.json").read_text())
    assert {r["condition"] for r in rows} == set(names.PAPER_CONDITIONS)
    assert all(np.isfinite(r["catastrophe"]) for r in rows)


def test_evaluate_cli_with_the_scripted_wall_seeker(smoke_runs, tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = evaluate_main([str(smoke_runs / "bsdqn"), "--adversary", "wall_seeker", "--out", str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    adv = [r for r in rows if r["condition"] == "adversarial"]
    assert adv and all(np.isfinite(r["catastrophe"]) for r in adv)
    # A scripted adversary has no value function, so no TD_A / TD_P.
    assert all(r["td_a"] == 0.0 and r["td_p"] == 0.0 for r in adv)
    assert all(r["perturbations"] > 0 for r in adv)


def test_evaluate_cli_errors_on_missing_run(tmp_path, capsys):
    assert evaluate_main([str(tmp_path / "nothing")]) == 2
    assert "error: " in capsys.readouterr().err


def _config_only_run(folder, name):
    """A folder with only a config.yaml: enough for every check the evaluate CLI makes before evaluating
    (anything that evaluated would fail on its missing snapshots with another message)."""
    from rararl_jax.config import save_config

    folder.mkdir(parents=True)
    save_config(load_config(name, "smoke"), folder / "config.yaml")
    return folder


@pytest.mark.parametrize("case, message", [
    ("adversary_without_one", "has no learned adversary"),
    ("out_is_a_directory", "is a directory"),
    ("out_not_writable", "is not writable"),
])
def test_evaluate_cli_bad_input_is_one_error_line_before_evaluating(tmp_path, capsys, case, message):
    run = _config_only_run(tmp_path / "bsdqn", "bsdqn")
    args = {
        "adversary_without_one": [str(run), "--adversary", str(_config_only_run(tmp_path / "dqn", "dqn"))],
        "out_is_a_directory": [str(run), "--out", str(tmp_path)],
        "out_not_writable": [str(run), "--out", "/proc/eval.json"],
    }[case]
    assert evaluate_main(args) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], captured.err
    assert captured.out == ""  # nothing was evaluated
    assert not (run / "eval.json").exists()


@pytest.mark.slow
def test_a_lambda_sweep_is_scored_with_each_seeds_own_lambda(tmp_path):
    """Two seeds trained with lambda 0 and 1000: each is evaluated with its own lambda (hparams.json),
    exactly as if its config had said so, and not with the config's 0.1."""
    import dataclasses

    from rararl_jax import build, sweep
    from rararl_jax.rundir import RunDir
    from rararl_jax.runner import run

    # 8 episodes, not the smoke scale's 2: on those two, a car that brakes and stands still
    # ends both episodes alike whatever the lambda, and the test could not tell the lambdas apart
    cfg = load_config("bsdqnrandriskaverse", "smoke", ["eval.episodes=8", "eval.risk_term_at_test=true"])
    base = build.default_hparams(cfg)
    lams = (0.0, 1000.0)
    hp = sweep.stack_hparams([{**base, "protagonist": base["protagonist"].replace(risk_lambda=lam)} for lam in lams])
    out = tmp_path / "sweep"
    run(cfg, out, num_seeds=2, hparams=hp, max_chunks=1, log=lambda line: None)
    rows = [r for r in ev.evaluate_run(out, None, log=lambda line: None) if r["condition"] == "none"]
    assert [r["seed"] for r in rows] == [0, 1]
    params = RunDir(out).load_snapshot()["protagonist"]
    env = build_env(cfg, max_steps=cfg.eval.max_steps)

    def alone(i, lam):
        """Seed i evaluated on its own, with a config whose protagonist lambda is ``lam``."""
        own = dataclasses.replace(cfg, protagonist=dataclasses.replace(cfg.protagonist, risk_lambda=lam))
        actor = ev.trained_actor(own, "protagonist", jax.tree.map(lambda x: np.asarray(x)[i], params))
        return ev.evaluate_actors(env, actor, None, num_episodes=cfg.eval.episodes, max_steps=cfg.eval.max_steps)

    keys = ("total_progress", "pure_progress", "catastrophe", "reward")
    for i, lam in enumerate(lams):
        want = alone(i, lam)
        for k in keys:
            assert rows[i][k] == pytest.approx(want[k], rel=1e-5, abs=1e-5), (i, k)
    wrong = alone(1, cfg.protagonist.risk_lambda)  # what the config's lambda would have scored
    assert any(abs(wrong[k] - rows[1][k]) > 1e-3 for k in keys), (wrong, rows[1])

    # The paper's reading (eval.risk_term_at_test: false, the default) acts on the head mean alone:
    # the same snapshot then drives alike whatever its lambda, and differs from the term's reading
    # only where lambda > 0; the evaluation cache keys on the reading.
    cache = tmp_path / "cache"
    mean = ev.evaluate_run(out, None, log=lambda line: None, risk_term_at_test=False, cache=cache)
    term = ev.evaluate_run(out, None, log=lambda line: None, risk_term_at_test=True, cache=cache)
    assert json.loads(next(cache.iterdir()).read_text())["spec"]["risk_term_at_test"] is True
    by = lambda rs, seed, cond: next(r for r in rs if r["seed"] == seed and r["condition"] == cond)  # noqa: E731
    for cond in ("none", "random"):
        assert {k: by(mean, 0, cond)[k] for k in keys} == {k: by(term, 0, cond)[k] for k in keys}  # lambda 0
    assert any(by(mean, 1, "none")[k] != by(term, 1, "none")[k] for k in keys)  # lambda 1000
    assert by(term, 1, "none")["protagonist_risk_flip"] > 0  # the term flipped choices it acted on
    assert by(mean, 0, "none")["protagonist_risk_flip"] == 0 and by(mean, 0, "none")["protagonist_risk_term"] == 0
    obs = jax.vmap(env.reset)(jax.random.split(jax.random.key(5), 64)).obs  # 64 start states
    state = type("S", (), {"obs": obs})()
    for i, lam in enumerate(lams):
        seed = jax.tree.map(lambda x: np.asarray(x)[i], params)
        acts = [np.asarray(ev.trained_actor(cfg, "protagonist", seed, lam, risk_term=t).act(jax.random.key(0), state))
                for t in (False, True)]
        assert (acts[0] != acts[1]).any() == (lam > 0), lam
