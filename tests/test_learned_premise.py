"""The learned-driver premise's gates (rararl_jax.learned_premise) and benchmarks/learned_premise.py at smoke size."""

import subprocess
import sys
from pathlib import Path

import pytest

from rararl_jax import learned_premise as lp

REF = {"none": {"total_progress": 1000.0, "catastrophe": -0.2, "crashed": 0.05},
       "random": {"total_progress": 950.0, "catastrophe": -0.9, "crashed": 0.14}}
TOTAL = 1000


def _rows(none_cat=(-0.2, -0.5, -0.1), rand_drop=(-0.5, -0.4, -0.6), seek_drop=(-2.0, -1.5, -3.0),
          progress=900.0, dip=None, crashed=0.1):
    """Curve rows of 3 seeds x 10 snapshots (every 100 steps); the last 3 under all conditions."""
    rows = []
    for seed in range(3):
        for step in range(100, TOTAL + 1, 100):
            prog = progress if (dip is None or dip != (seed, step)) else 0.5 * progress
            rows.append({"seed": seed, "step": step, "condition": "none", "total_progress": prog,
                         "catastrophe": none_cat[seed], "crashed": crashed})
            if step > TOTAL - 300:
                for cond, drop in (("random", rand_drop), ("wall_seeker", seek_drop)):
                    rows.append({"seed": seed, "step": step, "condition": cond, "total_progress": prog - 50,
                                 "catastrophe": none_cat[seed] + drop[seed], "crashed": crashed + 0.1})
    return rows


def _holds(rows):
    return [v["holds"] for v in lp.gates(rows, REF, TOTAL)]


def test_a_premise_that_holds_passes_every_gate():
    assert _holds(_rows()) == [True, True, True, True]


@pytest.mark.parametrize("rows, failed", [
    (_rows(none_cat=(-2.0, -1.5, -0.5)), 0),            # catastrophe below -1 per episode
    (_rows(crashed=0.3), 0),                             # too many episodes with a crash
    (_rows(progress=700.0), 0),                          # under 80% of the limit driver's progress
    (_rows(rand_drop=(-0.5, 0.3, -0.6)), 1),             # random does not lower it on every seed
    (_rows(seek_drop=(-0.9, -0.7, -1.1)), 2),            # the wall seeker less than 2x random
    (_rows(dip=(1, 800)), 3),                            # a collapse in the second half
])
def test_each_gate_can_fail(rows, failed):
    holds = _holds(rows)
    assert not holds[failed] and sum(holds) == 3


def test_a_dip_in_the_first_half_is_not_instability():
    assert _holds(_rows(dip=(1, 300)))[3]


def test_per_seed_means_and_stability_read_the_right_snapshots():
    rows = _rows()
    rows.append({"seed": 0, "step": TOTAL + 100, "condition": "none", "total_progress": 600.0,
                 "catastrophe": -9.0, "crashed": 1.0})
    cat = lp.per_seed(rows, "none", "catastrophe")
    assert cat[0] == pytest.approx((-0.2 - 0.2 - 9.0) / 3) and cat[1] == pytest.approx(-0.5)
    stab = lp.stability(rows, TOTAL)
    assert stab[0] == {"best": 900.0, "worst": 600.0, "worst_step": TOTAL + 100}
    text = lp.table(rows, REF)
    assert "| none |" in text and "| random |" in text and "1000 · -0.20 · 5%" in text


@pytest.mark.slow
def test_the_benchmark_runs_end_to_end_at_smoke_size(tmp_path):
    """benchmarks/learned_premise.py trains, evaluates, prints every gate and writes the doc and its figure."""
    doc = tmp_path / "lp.md"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "learned_premise.py"
    proc = subprocess.run([sys.executable, str(script), "--scale", "smoke", "--seeds", "2", "--out",
                           str(tmp_path / "out"), "--doc", str(doc)], capture_output=True, text=True, timeout=900)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    text = doc.read_text()
    assert text.count("holds: ") + text.count("DOES NOT HOLD: ") == 4
    assert "advscripted" in text and (tmp_path / "img" / "lp.png").stat().st_size > 1000
