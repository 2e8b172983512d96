"""Table 1 beside the paper's: the transcribed numbers, the comparison table and its generated sentences."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from rararl_jax import names, paper_table, power

PAPER = paper_table.PAPER_TABLE1
STEPS = (10, 20, 30, 40)
SEED_OFF = {0: 0.2, 1: -0.2}  # seed mean 0, std across seeds 0.2
TEX = Path("/work/shared/paper/rararl_paper.tex")


def make_rows(values, configs=names.CONFIG_ORDER, seeds=(0, 1)):
    """Curve rows whose best snapshot (the last) has seed mean ``values[cfg][cond]``; earlier ones 0.5 lower each."""
    rows = []
    for cfg in configs:
        for seed in seeds:
            for k, step in enumerate(STEPS):
                for cond in names.PAPER_CONDITIONS:
                    v = values[cfg][cond] - 0.5 * (len(STEPS) - 1 - k) + (SEED_OFF[seed] if len(seeds) > 1 else 0)
                    rows.append({"config": cfg, "seed": seed, "step": step, "condition": cond,
                                 "catastrophe": v, "crashed": 0.5, "total_progress": 100.0,
                                 "catastrophe_std": 0.3, "episodes": 4})
    rows.append({"config": names.REFERENCE_ROW, "seed": 0, "step": 0, "condition": "adversarial",
                 "catastrophe": -7.5, "crashed": 0.75, "total_progress": 50.0, "episodes": 4})
    return rows


def reversed_values():
    """Each column's paper values handed to the configs in the reverse of the paper's order."""
    out = {c: {} for c in paper_table.PAPER_ROW_ORDER}
    for cond in names.PAPER_CONDITIONS:
        ranked = sorted(paper_table.PAPER_ROW_ORDER, key=lambda c: PAPER[c][cond])
        for a, b in zip(ranked, ranked[::-1]):
            out[a][cond] = PAPER[b][cond]
    return out


# --------------------------------------------------------------------------- the paper's numbers


def test_paper_table1_holds_the_18_numbers():
    assert set(PAPER) == set(names.CONFIG_ORDER) == set(paper_table.PAPER_ROW_ORDER)
    assert all(set(by_cond) == set(names.PAPER_CONDITIONS) for by_cond in PAPER.values())
    values = [v for by_cond in PAPER.values() for v in by_cond.values()]
    assert len(values) == 18 and all(math.isfinite(v) and v < 0 for v in values)
    assert PAPER["dqn"] == {"none": -0.80, "random": -3.0, "adversarial": -4.0}
    assert PAPER["bsdqnadvriskaverse"] == {"none": -0.08, "random": -0.1, "adversarial": -0.1}
    assert paper_table.PAPER_COLUMN_LABELS == {"none": "Normal", "random": "Random Perturb", "adversarial": "Adv. Perturb"}


@pytest.mark.skipif(not TEX.exists(), reason="the paper's source is not in this checkout")
def test_paper_table1_matches_the_tex():
    tex = TEX.read_text(encoding="utf-8")
    body = tex[tex.index(r"\label{table1}") - 1200:tex.index(r"\label{table1}")]
    assert "Average Best Catastrophe Reward Per Episode" in body
    found = {}
    for m in re.finditer(r"^(\w+) & (.+?) \\\\", body, re.M):
        if m.group(1) in PAPER:
            nums = [float(re.sub(r"\\textbf\{(.+?)\}", r"\1", x).strip()) for x in m.group(2).split("&")]
            found[m.group(1)] = dict(zip(names.PAPER_CONDITIONS, nums))
    assert found == PAPER
    assert tuple(found) == paper_table.PAPER_ROW_ORDER  # the paper's row order


# --------------------------------------------------------------------------- the statistics


def test_column_agreement_and_effect():
    ag = paper_table.column_agreement({c: PAPER[c]["adversarial"] for c in PAPER},
                                      {c: 10 * PAPER[c]["adversarial"] for c in PAPER})
    assert ag["agrees"] and ag["rho"] == pytest.approx(1.0) and ag["n"] == 6
    assert ag["paper_best"] == ag["our_best"] == "bsdqnadvriskaverse" and ag["rank_of_paper_best"] == 1
    e = paper_table.condition_effect({"dqn": -3.0, "bsdqn": -1.0}, {"dqn": -1.0, "bsdqn": -2.0})
    assert e == {"mean": pytest.approx(-0.5), "lower": 1, "n": 2}


# --------------------------------------------------------------------------- the comparison


def test_ours_equal_to_the_paper_agrees_everywhere():
    rows = make_rows(PAPER)
    comp = paper_table.paper_comparison(rows, power.powered_table(rows))
    for cfg in paper_table.PAPER_ROW_ORDER:
        for cond in names.PAPER_CONDITIONS:
            c = comp["cells"][cfg][cond]
            assert c["paper"] == PAPER[cfg][cond]
            assert c["best"] == pytest.approx(PAPER[cfg][cond]) and c["best_std"] == pytest.approx(0.2)
            # powered: the mean of the last three snapshots, 0.5 lower on average than the last
            assert c["powered"].mean == pytest.approx(PAPER[cfg][cond] - 0.5)
            assert (c["powered"].lo, c["powered"].hi) == pytest.approx((PAPER[cfg][cond] - 0.7,
                                                                        PAPER[cfg][cond] - 0.3))
    for cond in names.PAPER_CONDITIONS:
        for stat in ("best", "powered"):
            ag = comp["agreement"][cond][stat]
            assert ag["agrees"] and ag["rho"] == pytest.approx(1.0) and ag["p"] == pytest.approx(1 / 720)
            assert ag["rank_of_paper_best"] == 1 and ag["our_best"] == "bsdqnadvriskaverse"
        assert comp["agreement"][cond]["powered"]["paper_inside"] == 0  # every interval is 0.3-0.7 below
    md = paper_table.paper_comparison_markdown(rows, power.powered_table(rows))
    sentences = [line for line in md.splitlines() if line.startswith("- **")]
    assert len(sentences) == 3
    for s, label in zip(sentences, ("Normal", "Random Perturb", "Adv. Perturb")):
        assert s.startswith(f"- **{label}**")
        assert s.count("agrees (Spearman ρ = +1.00, exact one-sided p = 0.001)") == 2
        assert "does not agree" not in s and "opposite sign" not in s
        assert "the paper's best, bsdqnadvriskaverse, is our 1st of 6 by the best snapshot and our 1st of 6" in s
    assert "change from Normal: the paper 6 of 6 lower (mean -0.64), ours 6 of 6 lower (mean -0.64, agrees in " \
           "sign)" in sentences[1]
    assert "change from Random Perturb: the paper 5 of 6 lower (mean -0.93)" in sentences[2]
    assert "change from" not in sentences[0]


def test_a_reversed_ordering_does_not_agree():
    rows = make_rows(reversed_values())
    comp = paper_table.paper_comparison(rows)
    for cond in names.PAPER_CONDITIONS:
        for stat in ("best", "powered"):
            ag = comp["agreement"][cond][stat]
            assert not ag["agrees"] and ag["rho"] == pytest.approx(-1.0) and ag["p"] == pytest.approx(1.0)
            assert ag["rank_of_paper_best"] == 6 and ag["our_best"] != ag["paper_best"]
    md = paper_table.paper_comparison_markdown(rows)
    sentences = [line for line in md.splitlines() if line.startswith("- **")]
    for s in sentences:
        assert s.count("does not agree (Spearman ρ = -1.00, exact one-sided p = 1.000)") == 2
        assert "is our 6th of 6 by the best snapshot and our 6th of 6 powered" in s


def test_an_effect_of_the_opposite_sign_is_said():
    values = {c: {"none": PAPER[c]["random"], "random": PAPER[c]["none"], "adversarial": PAPER[c]["adversarial"]}
              for c in PAPER}  # random perturbation *raises* our catastrophe reward in every config
    md = paper_table.paper_comparison_markdown(make_rows(values))
    random_line = next(line for line in md.splitlines() if line.startswith("- **Random Perturb**"))
    assert "ours 0 of 6 lower (mean +0.64, has the opposite sign) by the best snapshot" in random_line


def test_the_powered_statistic_is_the_powered_tables():
    rows = make_rows(reversed_values())
    mine = paper_table.paper_comparison(rows)
    theirs = paper_table.paper_comparison(rows, power.powered_table(rows))
    assert mine == theirs
    final = paper_table.paper_comparison(rows, power.powered_table(rows), key="final")
    assert final["cells"]["dqn"]["none"]["powered"] == power.powered_table(rows)["dqn"]["none"]["final"]
    own = paper_table.paper_comparison(rows, key="final")
    assert final["cells"]["dqn"]["none"]["powered"] == own["cells"]["dqn"]["none"]["powered"]


def test_a_missing_config_and_a_single_seed():
    configs = [c for c in names.CONFIG_ORDER if c != "bsdqnrand"]
    rows = make_rows(PAPER, configs=configs, seeds=(0,))
    md = paper_table.paper_comparison_markdown(rows)
    line = next(row for row in md.splitlines() if row.startswith("| bsdqnrand |"))
    assert line == "| bsdqnrand | -0.10 | — | — | -1.00 | — | — | -2.10 | — | — |"
    dqn = next(row for row in md.splitlines() if row.startswith("| dqn |"))
    assert dqn == ("| dqn | -0.80 | -0.80 ± 0.00 | -1.30 | -3.00 | -3.00 ± 0.00 | -3.50 | -4.00 | -4.00 ± 0.00 "
                   "| -4.50 |")
    comp = paper_table.paper_comparison(rows)
    assert comp["agreement"]["none"]["best"]["n"] == 5
    assert "of 5" in md and "scripted" not in md


def test_write_paper_comparison(tmp_path):
    rows = make_rows(PAPER)
    path = paper_table.write_paper_comparison(rows, tmp_path / "out", note="Scale: `test`.")
    assert path == tmp_path / "out" / "paper_table1.md"
    md = path.read_text(encoding="utf-8")
    assert md.startswith("# Table 1 beside the paper's\n\nScale: `test`.\n\n**Table 1 beside the paper's.**")
    table = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 6  # the header and the paper's six configs, in its order
    assert [line.split(" | ")[0][2:] for line in table[1:]] == list(paper_table.PAPER_ROW_ORDER)
    assert table[0].startswith("| Exp | Normal: paper | best | powered | Random Perturb: paper |")
    assert "**-0.08**" in table[-1] and "**-0.10 ± 0.20**" in table[-1]  # each column's best is bold
    assert len([line for line in md.splitlines() if line.startswith("- **")]) == 3
