"""Evaluation under the three conditions, and the reproduction pipeline at smoke scale."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax.cli import evaluate_main, reproduce_main
from rararl_jax.build import build_env
from rararl_jax.config import CONFIG_NAMES, load_config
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


def test_wall_seeker_as_adversary_is_worse_than_random(env):
    rand = _run(env, ev.random_actor())
    seek = _run(env, ev.scripted_actor(wall_seeker, env))
    # one perturbation after every 10 protagonist steps
    assert abs(rand["perturbations"] - STEPS / 11) <= 1
    assert seek["catastrophe"] < rand["catastrophe"] - 0.5, (seek["catastrophe"], rand["catastrophe"])


def test_recorded_frames_are_images(env):
    driver = ev.scripted_actor(scripted_driver, env)
    _, rec = ev.run_episodes(env, driver, ev.random_actor(), jax.random.key(0),
                             num_episodes=1, max_steps=23, record=True)
    assert rec.frames.shape == (23, 1, 84, 84, 3) and rec.frames.dtype == np.uint8
    assert list(np.asarray(rec.actors)[:, 0]).count(1) == 2  # steps 10 and 21


def test_evaluate_cli_on_a_trained_run(smoke_runs, capsys):
    run = smoke_runs / "bsdqn"
    rc = evaluate_main([str(run), "--adversary", str(smoke_runs / "bsdqnadvriskaverse")])
    assert rc == 0
    out = capsys.readouterr().out
    for cond in ev.CONDITIONS:
        assert cond in out
    rows = json.loads((run / "eval.json").read_text())
    assert {r["condition"] for r in rows} == set(ev.CONDITIONS)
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


def test_reproduce_smoke_writes_every_file(smoke_results):
    assert reproduce_main(["--scale", "smoke", "--seeds", "1", "--out", str(smoke_results),
                           "--wall-seeker"]) == 0
    for name in ("table1.md", "table1.csv", "curves_none.png", "curves_random.png",
                 "curves_adversarial.png", "td_credit.png", "filmstrip.png", "curves.jsonl",
                 "index.md", "meta.json"):
        assert (smoke_results / name).stat().st_size > 0, name
        if name != "td_credit.png":  # a scripted adversary has no value function
            assert (smoke_results / "wall-seeker" / name).stat().st_size > 0, name
    assert not (smoke_results / "wall-seeker" / "td_credit.png").exists()
    assert "scripted wall_seeker" in (smoke_results / "wall-seeker" / "table1.md").read_text()
    assert "final bsdqnadvriskaverse adversary" in (smoke_results / "table1.md").read_text()
    with open(smoke_results / "table1.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["config"] for r in table} == set(CONFIG_NAMES)
    assert {r["condition"] for r in table} == set(ev.CONDITIONS)
    index = (smoke_results / "index.md").read_text()
    for fig in ("curves_none.png", "filmstrip.png", "Table 1"):
        assert fig in index
    assert Path(smoke_results / "curves.jsonl").read_text().count("\n") >= 6 * 3


def test_a_lambda_sweep_is_scored_with_each_seeds_own_lambda(tmp_path):
    """Two seeds trained with lambda 0 and 1000: each is evaluated with its own lambda (hparams.json),
    exactly as if its config had said so, and not with the config's 0.1."""
    import dataclasses

    from rararl_jax import build, sweep
    from rararl_jax.rundir import RunDir
    from rararl_jax.runner import run

    cfg = load_config("bsdqnrandriskaverse", "smoke")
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
        actor = ev.network_actor(own, "protagonist", jax.tree.map(lambda x: np.asarray(x)[i], params))
        return ev.evaluate_actors(env, actor, None, num_episodes=cfg.eval.episodes, max_steps=cfg.eval.max_steps)

    keys = ("total_progress", "pure_progress", "catastrophe", "reward")
    for i, lam in enumerate(lams):
        want = alone(i, lam)
        for k in keys:
            assert rows[i][k] == pytest.approx(want[k], rel=1e-5, abs=1e-5), (i, k)
    wrong = alone(1, cfg.protagonist.risk_lambda)  # what the config's lambda would have scored
    assert any(abs(wrong[k] - rows[1][k]) > 1e-3 for k in keys), (wrong, rows[1])
