"""Evaluation under the three conditions, and the reproduction pipeline at smoke scale."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax.config import CONFIG_NAMES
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
    _, (frames, actors) = ev.run_episodes(env, driver, ev.random_actor(), jax.random.key(0),
                                          num_episodes=1, max_steps=23, record=True)
    assert frames.shape == (23, 1, 84, 84, 3) and frames.dtype == np.uint8
    assert list(np.asarray(actors)[:, 0]).count(1) == 2  # steps 10 and 21


def test_evaluate_cli_on_a_trained_run(smoke_runs, capsys):
    run = smoke_runs / "bsdqn"
    rc = ev.main([str(run), "--adversary", str(smoke_runs / "bsdqnadvriskaverse")])
    assert rc == 0
    out = capsys.readouterr().out
    for cond in ev.CONDITIONS:
        assert cond in out
    rows = json.loads((run / "eval.json").read_text())
    assert {r["condition"] for r in rows} == set(ev.CONDITIONS)
    assert all(np.isfinite(r["catastrophe"]) for r in rows)


def test_evaluate_cli_with_the_scripted_wall_seeker(smoke_runs, tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = ev.main([str(smoke_runs / "bsdqn"), "--adversary", "wall_seeker", "--out", str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    adv = [r for r in rows if r["condition"] == "adversarial"]
    assert adv and all(np.isfinite(r["catastrophe"]) for r in adv)
    # A scripted adversary has no value function, so no TD_A / TD_P.
    assert all(r["td_a"] == 0.0 and r["td_p"] == 0.0 for r in adv)
    assert all(r["perturbations"] > 0 for r in adv)


def test_evaluate_cli_errors_on_missing_run(tmp_path, capsys):
    assert ev.main([str(tmp_path / "nothing")]) == 2
    assert "error: " in capsys.readouterr().err


def test_reproduce_smoke_writes_every_file(smoke_results):
    from rararl_jax import reproduce

    assert reproduce.main(["--scale", "smoke", "--seeds", "1", "--out", str(smoke_results),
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
