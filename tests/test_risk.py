"""The ensemble's variance as a predictor of catastrophes (rararl_jax.risk): AUC, labels, episodes, report."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from rararl_jax import evaluate as ev
from rararl_jax import risk
from rararl_jax.cli import risk_main
from rararl_jax.rundir import RunDir
from rararl_jax.stats import Interval

EPISODES = 4  # smoke eval has 2; a few more give both label classes more often


# --- AUC ----------------------------------------------------------------------------------------
def test_auc_on_hand_examples():
    assert risk.roc_auc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0  # perfect
    assert risk.roc_auc([0.1, 0.2, 0.8, 0.9], [1, 1, 0, 0]) == 0.0  # inverse
    assert risk.roc_auc([0.3, 0.3, 0.3, 0.3], [0, 1, 0, 1]) == 0.5  # all tied: every pair counts 1/2
    # positives {0.35, 0.8} vs negatives {0.1, 0.4}: 3 of 4 pairs ordered
    assert risk.roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75
    # positives {2, 3} vs negatives {1, 2}: 2>1, 2=2 (1/2), 3>1, 3>2 -> 3.5 / 4
    assert risk.roc_auc([1, 2, 2, 3], [0, 1, 0, 1]) == 0.875
    assert math.isnan(risk.roc_auc([0.1, 0.2], [1, 1])) and math.isnan(risk.roc_auc([0.1, 0.2], [0, 0]))
    with pytest.raises(ValueError, match="shape"):
        risk.roc_auc([0.1, 0.2], [1])


def test_auc_equals_the_pair_count_with_ties():
    rng = np.random.default_rng(0)
    s = rng.integers(0, 5, 40).astype(float)  # many ties
    y = rng.random(40) < 0.3
    pairs = [1.0 if a > b else 0.5 if a == b else 0.0 for a, b in itertools.product(s[y], s[~y])]
    assert risk.roc_auc(s, y) == pytest.approx(np.mean(pairs), abs=1e-12)


# --- labels -------------------------------------------------------------------------------------
def test_catastrophe_within_the_next_h_steps():
    labels, valid = risk.catastrophe_within([0, 0, 1, 0, 0, 0], 2)
    np.testing.assert_array_equal(labels, [0, 1, 1, 0, 0, 0])  # steps t, t+1
    np.testing.assert_array_equal(valid, [1, 1, 1, 0, 0, 0])  # t = 3, 4 after the catastrophe; t = 5 too
    labels, _ = risk.catastrophe_within([0, 0, 1, 0, 0, 0], 1)
    np.testing.assert_array_equal(labels, [0, 0, 1, 0, 0, 0])  # h = 1: the step itself
    cat = np.array([[0, 1], [0, 0], [0, 0], [1, 0], [0, 0]])  # [T=5, E=2]
    labels, valid = risk.catastrophe_within(cat, 3, length=np.array([5, 3]))
    np.testing.assert_array_equal(labels[:, 0], [0, 1, 1, 1, 0])
    np.testing.assert_array_equal(labels[:, 1], [1, 0, 0, 0, 0])
    np.testing.assert_array_equal(valid[:, 0], [1, 1, 1, 1, 0])  # t = 3 runs past the end but holds the crash; t = 4 after it
    np.testing.assert_array_equal(valid[:, 1], [1, 0, 0, 0, 0])  # t >= 1 after the catastrophe
    labels, valid = risk.catastrophe_within([0, 0, 0, 1, 1], 2, length=np.array(5))  # a crash ends it
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(valid, [1, 1, 1, 1, 0])
    c = np.zeros(20)
    c[[2, 18]] = 1  # a crash, a recovery, a second crash
    labels, valid = risk.catastrophe_within(c, 2)
    assert risk.AFTERMATH == 10
    assert not valid[3:13].any() and valid[13:19].all() and not valid[19]  # 10 steps after each catastrophe
    assert labels[17] and labels[18] and not labels[16]  # the second crash is seen coming again
    with pytest.raises(ValueError, match="horizon"):
        risk.catastrophe_within(cat, 0)


def test_seed_aucs_score_only_the_agents_own_labelled_turns():
    who = np.array([[0, 0, 1, 0, 0, 0]])
    var = np.array([[[0.1], [0.9], [5.0], [0.2], [0.1], [9.0]]], np.float32)  # [S=1, T=6, E=1]
    cat = np.array([[[0], [0], [1], [0], [0], [0]]], bool)
    alive = np.ones_like(cat)
    aucs, shares = risk.seed_aucs(risk.Trace(who, var, cat, alive), 0, 2)
    # protagonist turns with known labels: t = 0, 1 (t = 2 is the adversary's, t >= 3 follow the catastrophe);
    # positive only t = 1 (catastrophe at 2), its 0.9 above the negative's 0.1
    assert aucs == [1.0] and shares == [0.5]


def _result(per_seed, note=""):
    return risk.summarize("bsdqn", "protagonist", "none", 10, list(per_seed), list(per_seed.values()),
                          [0.1] * len(per_seed), note)


def test_verdicts_are_computed_from_the_intervals():
    assert risk.chance_verdict(_result({0: 0.7, 1: 0.8, 2: 0.75})) == "better than chance"
    assert risk.chance_verdict(_result({0: 0.2, 1: 0.3})).startswith("worse than chance")
    assert risk.chance_verdict(_result({0: 0.4, 1: 0.7})) == "not distinguishable from chance"
    assert "no verdict" in risk.chance_verdict(_result({0: 0.9, 1: math.nan}))
    assert risk.chance_verdict(_result({0: math.nan})).startswith("undefined")
    assert risk.chance_verdict(_result({0: 0.0}, risk.NO_VARIANCE)) == risk.NO_VARIANCE
    hi, lo = _result({0: 0.8, 1: 0.9, 2: 0.85}), _result({0: 0.6, 1: 0.7, 2: 0.62})
    verdict, iv = risk.paired_verdict(hi, lo)
    assert verdict == "higher" and isinstance(iv, Interval) and iv.n == 3
    assert risk.paired_verdict(lo, hi)[0] == "lower"
    assert risk.paired_verdict(hi, _result({0: 0.5, 1: 0.5, 2: 0.5}, risk.NO_VARIANCE))[0] == risk.NO_VARIANCE


def test_default_runs_follows_reproduces_layout(tmp_path):
    (tmp_path / "runs").mkdir()
    assert risk.default_runs(tmp_path) == tmp_path / "runs"  # OUT/ -> OUT/runs
    assert risk.default_runs(tmp_path / "stress-5") == tmp_path / "runs"  # OUT/stress-K -> OUT/runs
    with pytest.raises(FileNotFoundError, match="--runs"):
        risk.default_runs(tmp_path / "runs" / "elsewhere")


def test_cli_rejects_bad_arguments(capsys, tmp_path):
    for bad in ([], ["out", "--bogus"], ["out", "--episodes", "zero"], ["out", "--runs"]):
        with pytest.raises(SystemExit) as err:
            risk_main(bad)
        assert err.value.code == 2
    with pytest.raises(SystemExit) as err:
        risk_main(["-h"])
    assert err.value.code == 0 and "RESULTS_DIR" in capsys.readouterr().out
    assert risk_main([str(tmp_path), "--episodes", "0"]) == 2
    assert risk_main([str(tmp_path / "nowhere")]) == 2  # no runs folder: one error line naming --runs
    assert "--runs" in capsys.readouterr().err


# --- on trained smoke runs ----------------------------------------------------------------------
def test_recorded_episodes_are_the_evaluations(smoke_runs):
    """The recording rollout drives the episodes ``evaluate`` scores: same lengths, crashes, catastrophes."""
    run = RunDir(smoke_runs / "bsdqn")
    config = run.config()
    params = run.load_snapshot()["protagonist"]
    lam = ev.run_hparams(run, config)["protagonist"].risk_lambda
    adversary = ev.final_adversary(smoke_runs / risk.ADV_SOURCE)
    evaluator = ev.Evaluator(config, adversary, episodes=EPISODES, td_conditions=())
    r_cat = float(evaluator.env.params.r_cat)
    for condition, pert in (("none", None), ("adversarial", adversary)):
        trace = risk.record_episodes(config, params, lam, pert, episodes=EPISODES)
        assert trace.var.shape == (len(run.seeds(config)), config.eval.max_steps, EPISODES)
        assert np.isfinite(trace.var[trace.alive]).all() and (trace.var[trace.alive] >= 0).all()
        assert trace.offset.shape == trace.var.shape  # |p| / wall offset: 0 on the centre line, ~1 at a wall
        assert (trace.offset[trace.alive] >= 0).all() and (trace.offset[trace.alive] < 1.5).all()
        for s, want in enumerate(evaluator.evaluate(params, condition, lam)):
            assert trace.length[s].mean() == pytest.approx(want["length"]), condition
            assert trace.catastrophe[s].any(axis=0).mean() == pytest.approx(want["crashed"]), condition
            assert r_cat * trace.catastrophe[s].sum(axis=0).mean() == pytest.approx(want["catastrophe"]), condition


def test_risk_report_on_smoke_runs(smoke_runs, tmp_path):
    out = tmp_path / "results"
    assert risk_main([str(out), "--runs", str(smoke_runs), "--episodes", str(EPISODES)]) == 0
    text = (out / "risk.md").read_text()
    for part in ("## Method", "ties", "bootstrap", "## The protagonist's variance", "## The adversary's variance",
                 "risk_episode.png", "risk_auc.png", "## What the numbers say", "bsdqnadvriskaverse vs bsdqn",
                 "A trivial predictor beside it", "Against the trivial predictor"):
        assert part in text, part
    dqn_rows = [line for line in text.splitlines() if line.startswith("| dqn |")]
    assert dqn_rows and risk.NO_VARIANCE in dqn_rows[0] and "0.5" not in dqn_rows[0]
    assert (out / "risk_episode.png").stat().st_size > 0 and (out / "risk_auc.png").stat().st_size > 0
    saved = json.loads((out / "risk.json").read_text())
    rows = saved["results"]
    assert {(r["config"], r["agent"]) for r in rows} >= {(c, "protagonist") for c in risk.CONFIGS} | {
        ("bsdqnadv", "adversary"), ("bsdqnadvriskaverse", "adversary")}
    assert {r["condition"] for r in rows if r["agent"] == "protagonist"} == set(risk.CONDITIONS)
    assert {r["horizon"] for r in rows} == set(risk.HORIZONS)
    for r in rows:
        if r["config"] == "dqn":
            assert r["note"] == risk.NO_VARIANCE and r["mean"] is None
            assert all(v is None for v in r["per_seed"].values())  # no AUC, not a tie-only 0.5
            continue
        for v in [r["mean"], r["lo"], r["hi"], *r["per_seed"].values()]:
            assert v is None or 0.0 <= v <= 1.0, r
    assert any(r["mean"] is not None for r in rows), "no AUC defined at all"
    base = saved["baselines"]  # the |offset| predictor: every config, dqn included (it needs no variance)
    assert {(r["config"], r["agent"]) for r in base} == {(c, risk.BASELINE_AGENT) for c in risk.CONFIGS}
    assert all(v is None or 0.0 <= v <= 1.0 for r in base for v in r["per_seed"].values())
