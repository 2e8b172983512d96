"""The powered Table 1: final and last-three snapshots with intervals over seeds, crash shares, files."""

from __future__ import annotations

import csv
import math

import pytest

from rararl_jax import names, power
from rararl_jax.stats import Interval

STEPS = (10, 20, 30, 40)
# catastrophe[config][seed] per step; two seeds, so each 95% interval is [min, max] of the two values.
CAT = {
    "dqn": {0: (-9.0, -4.0, -2.0, 0.0), 1: (-9.0, -6.0, -4.0, -3.0)},
    "bsdqn": {0: (0.0, -1.0, -1.0, -1.0), 1: (-5.0, 0.0, -2.0, -4.0)},
}
CRASHED = {"dqn": (1.0, 0.5, 0.25, 0.0), "bsdqn": (0.0, 0.5, 0.5, 0.5)}


def make_rows():
    rows = []
    for cfg, by_seed in CAT.items():
        for seed, values in by_seed.items():
            for step, v, crash in zip(STEPS, values, CRASHED[cfg]):
                rows.append({"config": cfg, "seed": seed, "step": step, "condition": "adversarial",
                             "catastrophe": v, "crashed": crash, "total_progress": 100.0 * (seed + 1),
                             "catastrophe_std": 0.0, "episodes": 4})
    rows += [{"config": names.REFERENCE_ROW, "seed": 0, "step": 0, "condition": "adversarial",
              "catastrophe": -7.5, "crashed": 0.75, "total_progress": 50.0, "episodes": 4}]
    return rows


def test_powered_table_hand_computed():
    t = power.powered_table(make_rows())
    assert list(t) == ["dqn", "bsdqn", names.REFERENCE_ROW]
    e = t["dqn"]["adversarial"]
    assert e["final"] == Interval(-1.5, -3.0, 0.0, 2)
    # last three: seed 0 mean(-4, -2, 0) = -2, seed 1 mean(-6, -4, -3) = -13/3
    assert e["last"].mean == pytest.approx((-2.0 - 13.0 / 3) / 2)
    assert (e["last"].lo, e["last"].hi) == pytest.approx((-13.0 / 3, -2.0))
    assert e["crash_final"] == 0.0 and e["crash_last"] == pytest.approx(0.25)
    assert e["progress_final"] == Interval(150.0, 100.0, 200.0, 2)
    # The paper's statistic: best seed mean over snapshots, here the last.
    assert (e["best"], e["best_std"], e["best_step"]) == (-1.5, 1.5, 40)
    assert e["final_step"] == 40 and e["last_steps"] == [20, 30, 40] and e["seeds"] == 2
    b = t["bsdqn"]["adversarial"]
    assert b["final"] == Interval(-2.5, -4.0, -1.0, 2)
    assert (b["best"], b["best_step"]) == (-0.5, 20)  # the best snapshot is not the final one
    ref = t[names.REFERENCE_ROW]["adversarial"]
    assert ref["final"] == ref["last"] == Interval(-7.5, -7.5, -7.5, 1)
    assert ref["crash_final"] == 0.75 and ref["seeds"] == 1


def test_powered_markdown_and_csv(tmp_path):
    md_path, csv_path = power.write_powered_table(make_rows(), tmp_path,
                                                  descriptions={"adversarial": "the trained adversary"})
    md = open(md_path, encoding="utf-8").read()
    assert "### Adv. Perturb" in md and "the trained adversary" in md
    assert "| dqn | -1.50 [-3.00, 0.00] | 0% | -3.17 [-4.33, -2.00] | 25% | 150 [100, 200] | -1.50 ± 1.50 (40) | 2 | 40 |" in md
    assert "| *scripted driver* | -7.50 | 75% | -7.50 | 75% | 50 |" in md  # one value, no interval
    assert "best over snapshots" not in md or "optimistic" in md
    with open(csv_path, newline="") as f:
        recs = list(csv.DictReader(f))
    assert tuple(recs[0]) == power.POWERED_CSV_COLUMNS
    by = {r["config"]: r for r in recs}
    assert float(by["dqn"]["final_lo"]) == -3.0 and float(by["dqn"]["final_hi"]) == 0.0
    assert by["dqn"]["last_steps"] == "20 30 40"
    assert float(by["bsdqn"]["best"]) == -0.5


def test_overview_and_missing_crash_share():
    rows = [{k: v for k, v in r.items() if k != "crashed"} for r in make_rows()]
    t = power.powered_table(rows)
    assert math.isnan(t["dqn"]["adversarial"]["crash_final"])
    md = power.powered_overview_markdown(t)
    assert "| Exp | No Perturb | Random Perturb | Adv. Perturb |" in md
    assert "| dqn | — | — | -3.17 [-4.33, -2.00] · — |" in md
    assert "| *scripted driver* | — | — | -7.50 · — |" in md
