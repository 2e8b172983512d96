"""The lambda sweep end to end at smoke scale: train (complete runs reused), evaluate, write the page,
its JSON and figure; the tables hold every lambda of both configs and both test-time readings."""

import json

import pytest

from rararl_jax import lambda_sweep


def test_plan_and_run_names():
    assert lambda_sweep.plan((0.0, 1.0), (0.0,)) == [("bsdqnrandriskaverse", 0.0), ("bsdqnrandriskaverse", 1.0),
                                                     ("bsdqnadvriskaverse", 0.0)]
    assert lambda_sweep.run_name("bsdqnrandriskaverse", 0.03) == "bsdqnrandriskaverse-lam0.03"
    assert lambda_sweep.overrides_for("bsdqnrandriskaverse", 0.3) == ["protagonist.risk_lambda=0.3"]
    assert lambda_sweep.overrides_for("bsdqnadvriskaverse", 1.0) == ["protagonist.risk_lambda=1",
                                                                    "adversary.risk_lambda=1"]


@pytest.mark.slow
def test_a_smoke_sweep_trains_evaluates_and_writes_its_page(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["--out", str(out), "--scale", "smoke", "--seeds", "2", "--rand-lambdas", "0", "1",
            "--adv-lambdas", "0", "0.1"]
    assert lambda_sweep.main([*argv, "--train-only"]) == 0
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == ["bsdqnadvriskaverse-lam0", "bsdqnadvriskaverse-lam0.1", "bsdqnrandriskaverse-lam0",
                    "bsdqnrandriskaverse-lam1"]
    hp = json.loads((out / "runs" / "bsdqnadvriskaverse-lam0.1" / "hparams.json").read_text())
    assert hp["protagonist.risk_lambda"] == [0.1, 0.1] and hp["adversary.risk_lambda"] == [0.1, 0.1]  # both agents
    capsys.readouterr()
    assert lambda_sweep.main(argv) == 0  # complete runs are reused, then evaluation and the page
    printed = capsys.readouterr().out
    assert printed.count("already trained") == 4
    page = (out / "risk_lambda.md").read_text()
    assert (out / "risk_lambda.png").stat().st_size > 10_000
    data = json.loads((out / "risk_lambda.json").read_text())
    assert set(data["table"]) == {"bsdqnrandriskaverse", "bsdqnadvriskaverse"}
    for heading in ("## The answer", "## bsdqnrandriskaverse", "## bsdqnadvriskaverse",
                    "## The risk diagnostics against λ", "## Both test-time readings"):
        assert heading in page
    for cond in ("none", "random", "wall_seeker", "adversarial"):
        assert f"Δ {cond} vs λ = 0" in page
    assert "seed numbers 0, 1" in page and "`smoke`" in page
    assert "| 1 |" in page and "| 0.1 |" in page  # a row per lambda
