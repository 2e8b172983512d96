"""Both test-time readings side by side (rararl_jax.readings) and the lambda sweep's statistics (lambda_report)."""

from __future__ import annotations

import math

import pytest

from rararl_jax import evaluate as ev
from rararl_jax import lambda_report, readings, stats


def test_both_readings_on_the_smoke_runs(smoke_runs, tmp_path):
    runs = {name: [smoke_runs / name] for name in ("bsdqnrand", "bsdqnrandriskaverse", "bsdqnadvriskaverse")}
    adversary = ev.final_adversary(smoke_runs / "bsdqnadvriskaverse")
    rows = readings.evaluate_readings(runs, adversary, attackers={"wall_seeker": "wall_seeker"},
                                      cache=tmp_path / "cache", log=lambda line: None)
    steps = sorted({r["step"] for r in rows})
    assert len(steps) == readings.WINDOW  # the last three snapshots
    assert {r["reading"] for r in rows} == {False, True}
    assert (tmp_path / "cache" / "mean" / "bsdqnrand").is_dir() and (tmp_path / "cache" / "term" / "bsdqnrand").is_dir()
    # lambda = 0: the two readings are the same actions, so the same numbers
    for cond in ("none", "random", "adversarial", "wall_seeker"):
        mean, term, diff = readings.difference(rows, "bsdqnrand", cond)
        assert mean.mean == term.mean and diff.mean == 0.0
    page = readings.write_readings(tmp_path, rows).read_text()
    for label in runs:
        assert f"| {label} | adversarial |" in page
    assert "difference (term − mean)" in page


def test_holm_adjusts_step_down_and_keeps_the_order():
    got = lambda_report.holm({"a": 0.01, "b": 0.04, "c": 0.03})
    # sorted 0.01, 0.03, 0.04: x3, x2, x1 -> 0.03, 0.06, then max(0.06, 0.04) = 0.06
    assert got == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06})
    assert lambda_report.holm({"a": 0.6, "b": 0.5}) == pytest.approx({"b": 1.0, "a": 1.0})


def _rows(values: dict[tuple[str, int], float], key: str = "catastrophe") -> list[dict]:
    """Synthetic evaluation rows: one per (label, seed), the same value at every window snapshot and reading."""
    return [{"label": label, "seed": seed, "step": step, "condition": cond, "reading": reading, key: v,
             "total_progress": 100.0, "crashed": 0.0}
            for (label, seed), v in values.items() for step in (1, 2, 3) for reading in (False, True)
            for cond in lambda_report.CONDITIONS]


@pytest.mark.parametrize("shift, expect", [(+2.0, "better"), (-2.0, "worse"), (0.0, "no clear difference")])
def test_sweep_differences_against_lambda_zero_are_paired_t_intervals(shift, expect):
    name = "bsdqnrandriskaverse"
    base = {0: -3.0, 1: -1.0, 2: -2.0, 3: -4.0}
    noise = {0: 0.1, 1: -0.1, 2: 0.05, 3: -0.05}  # the per-seed differences: shift + noise
    values = {**{(f"{name}-lam0", s): v for s, v in base.items()},
              **{(f"{name}-lam0.3", s): v + shift + noise[s] for s, v in base.items()}}
    table = lambda_report.summarize(_rows(values), [(name, 0.0), (name, 0.3)])
    cell = table[name][0.3][False]["none"]["catastrophe"]
    want = stats.t_interval([shift + noise[s] for s in base])
    assert cell["diff"].mean == pytest.approx(want.mean) and cell["diff"].lo == pytest.approx(want.lo)
    assert lambda_report.verdict(cell) == expect
    level = table[name][0.0][False]["none"]["catastrophe"]["interval"]
    assert level.mean == pytest.approx(-2.5) and level.n == 4
    assert cell["holm"] >= cell["p"]


def test_t_interval_by_hand():
    iv = stats.t_interval([1.0, 2.0, 3.0, 4.0])
    # sd = 1.2910, t(0.975, 3) = 3.1824: half width 2.0543
    assert (iv.mean, iv.lo, iv.hi, iv.n) == pytest.approx((2.5, 0.4457, 4.5543, 4), abs=1e-4)
    one = stats.t_interval([5.0])
    assert one.lo == one.hi == 5.0
    assert stats.paired_t({0: 1.0, 1: math.nan}, {0: 0.5, 1: 0.0}).n == 1
    assert stats.paired_t({0: 1.0}, {1: 0.0}) is None
