"""Tests for rararl_jax.report, rows, curves and figures: Table 1 numbers, files and figures."""

from __future__ import annotations

import csv
import os
import re

import numpy as np
import pytest
from PIL import Image

from rararl_jax import curves, figures, names, report
from rararl_jax.paper_table import PAPER_TABLE1
from rararl_jax.rows import curve, load_rows, save_rows, seed_values

STEPS = (1000, 2000, 3000)
SEEDS = (0, 1)
# Paper Table 1 values as the true best seed means.
BASE = PAPER_TABLE1
# Seed offsets: mean 0, std across seeds (ddof=0) 0.2.
SEED_OFF = {0: 0.2, 1: -0.2}
# Step at which each config peaks; other steps are 0.5 and 1.0 lower.
PEAK = {c: STEPS[i % 3] for i, c in enumerate(names.CONFIG_ORDER)}


def _cat(cfg, cond, seed, step):
    drop = 0.5 * abs(STEPS.index(step) - STEPS.index(PEAK[cfg]))
    return BASE[cfg][cond] - drop + SEED_OFF[seed]


def make_rows(configs=names.CONFIG_ORDER, with_td=False):
    rows = []
    for cfg in configs:
        for seed in SEEDS:
            for step in STEPS:
                for cond in names.PAPER_CONDITIONS:
                    r = {
                        "config": cfg, "seed": seed, "step": step, "condition": cond,
                        "total_progress": step / 1000 + seed, "pure_progress": step / 2000,
                        "catastrophe": _cat(cfg, cond, seed, step),
                        "total_progress_std": 0.1, "pure_progress_std": 0.05,
                        "catastrophe_std": 0.3, "episodes": 5,
                    }
                    if with_td and "adv" in cfg:
                        r["td_p"] = 0.1 * step / 1000 + seed
                        r["td_a"] = -0.1 * step / 1000 - seed
                    rows.append(r)
    return rows


def fake_table(values):
    """values[cfg][cond] = best -> a table1-shaped dict."""
    return {c: {k: {"best": v, "std": 0.0, "step": 1, "seeds": 2} for k, v in d.items()}
            for c, d in values.items()}


def _png_size(path):
    assert os.path.getsize(path) > 1000
    with Image.open(path) as im:
        im.load()
        return im.size


# --------------------------------------------------------------------------- rows


def test_rows_roundtrip(tmp_path):
    rows = make_rows(configs=("dqn",))
    rows[0]["catastrophe"] = np.float32(-0.5)
    rows[0]["step"] = np.int64(7)
    p = save_rows(rows, tmp_path / "sub" / "rows.jsonl")
    back = load_rows(p)
    assert len(back) == len(rows)
    assert back[0]["catastrophe"] == -0.5 and back[0]["step"] == 7
    assert back[5] == rows[5]


# --------------------------------------------------------------------------- table 1


def test_table1_hand_computed():
    t = report.table1(make_rows())
    assert list(t) == list(names.CONFIG_ORDER)
    # dqn peaks at 1000: seed values -3.0+0.2, -3.0-0.2 -> mean -3.0, std 0.2.
    e = t["dqn"]["random"]
    assert e["step"] == 1000 and e["seeds"] == 2
    assert e["best"] == pytest.approx(-3.0) and e["std"] == pytest.approx(0.2)
    # bsdqn peaks at 2000, bsdqnrand at 3000.
    assert t["bsdqn"]["adversarial"]["step"] == 2000
    assert t["bsdqn"]["adversarial"]["best"] == pytest.approx(-2.5)
    assert t["bsdqnrand"]["none"]["step"] == 3000
    for cfg in names.CONFIG_ORDER:
        for cond in names.PAPER_CONDITIONS:
            assert t[cfg][cond]["best"] == pytest.approx(BASE[cfg][cond])
            assert t[cfg][cond]["std"] == pytest.approx(0.2)
            assert t[cfg][cond]["step"] == PEAK[cfg]


def test_table1_std_asymmetric_seeds():
    rows = [
        {"config": "dqn", "seed": s, "step": st, "condition": "none", "catastrophe": v}
        for s, st, v in [(0, 10, -1.0), (1, 10, -3.0), (2, 10, -2.0),
                         (0, 20, -0.5), (1, 20, -1.5), (2, 20, -4.0)]
    ]
    e = report.table1(rows)["dqn"]["none"]
    # step 10 mean -2.0, step 20 mean -2.0 -> tie goes to earliest step.
    assert e["step"] == 10 and e["best"] == pytest.approx(-2.0)
    assert e["std"] == pytest.approx(np.std([-1.0, -3.0, -2.0]))
    rows[3]["catastrophe"] = 0.0  # step 20 mean now -5.5/3 > -2.0
    e = report.table1(rows)["dqn"]["none"]
    assert e["step"] == 20 and e["best"] == pytest.approx(-5.5 / 3)
    assert e["std"] == pytest.approx(np.std([0.0, -1.5, -4.0]))


def test_table1_missing_configs_and_conditions_omitted():
    rows = [r for r in make_rows(configs=("dqn", "bsdqnadv"))
            if not (r["config"] == "bsdqnadv" and r["condition"] == "random")]
    t = report.table1(rows)
    assert set(t) == {"dqn", "bsdqnadv"}
    assert set(t["bsdqnadv"]) == {"none", "adversarial"}
    assert set(t["dqn"]) == set(names.PAPER_CONDITIONS)


def test_write_table1(tmp_path):
    md, csv_path = report.write_table1(make_rows(), tmp_path, scale="smoke", seeds=2, note="fake")
    text = open(md, encoding="utf-8").read()
    assert "No Perturb" in text and "Random Perturb" in text and "Adv. Perturb" in text
    assert "smoke" in text and "seeds: 2" in text and "catastrophe" in text and "fake" in text
    assert "| dqn | -0.80 ± 0.20 | -3.00 ± 0.20 | -4.00 ± 0.20 |" in text
    # bsdqnadvriskaverse is best in every column.
    assert ("| bsdqnadvriskaverse | **-0.08 ± 0.20** | **-0.10 ± 0.20** | **-0.10 ± 0.20** |"
            in text)
    assert len(re.findall(r"\*\*-?\d", text)) == 3  # one bold cell per column
    # Row order follows CONFIG_ORDER.
    pos = [text.index(f"| {c} |") for c in names.CONFIG_ORDER]
    assert pos == sorted(pos)
    with open(csv_path, newline="") as f:
        recs = list(csv.DictReader(f))
    assert len(recs) == 18
    assert list(recs[0]) == ["config", "condition", "best", "std", "step", "seeds"]
    t = report.table1(make_rows())
    for r in recs:
        e = t[r["config"]][r["condition"]]
        assert float(r["best"]) == e["best"] and float(r["std"]) == e["std"]
        assert int(r["step"]) == e["step"] and int(r["seeds"]) == 2


def test_table1_markdown_bold_per_column_and_missing():
    t = fake_table({"dqn": {"none": -1.0, "random": -2.0},
                    "bsdqn": {"none": -0.5, "random": -3.0, "adversarial": -1.0}})
    md = report.table1_markdown(t)
    assert "| dqn | -1.00 ± 0.00 | **-2.00 ± 0.00** | — |" in md
    assert "| bsdqn | **-0.50 ± 0.00** | -3.00 ± 0.00 | **-1.00 ± 0.00** |" in md


# --------------------------------------------------------------------------- figures


def test_learning_curves_png(tmp_path):
    rows = make_rows()
    p = figures.plot_learning_curves(rows, "adversarial", tmp_path / "c.png", xi=1500, title="t")
    w, h = _png_size(p)
    assert 1200 <= w <= 1600 and 350 <= h <= 500
    paths = figures.plot_all_curves(rows, tmp_path / "all", xi=1500)
    assert [os.path.basename(q) for q in paths] == [
        "curves_none.png", "curves_random.png", "curves_adversarial.png"]
    for q in paths:
        w, h = _png_size(q)
        assert 1200 <= w <= 1600 and 350 <= h <= 500
    with pytest.raises(ValueError, match="condition"):
        figures.plot_learning_curves(rows, "bogus", tmp_path / "x.png", xi=None)


def test_learning_curves_single_seed(tmp_path):
    rows = [r for r in make_rows() if r["seed"] == 0]
    p = figures.plot_learning_curves(rows, "none", tmp_path / "one.png", xi=None)
    assert _png_size(p)[0] > 1000


def test_curve_band_uses_episode_std_for_single_seed():
    by_step = seed_values(make_rows(configs=("dqn",)), "catastrophe", "none")["dqn"]
    _, mean, band, n = curve(by_step)
    np.testing.assert_allclose(band, 0.2)
    np.testing.assert_array_equal(n, 2)
    one = {st: {0: v[0]} for st, v in by_step.items()}
    _, mean1, band1, _ = curve(one)
    np.testing.assert_allclose(band1, 0.3)
    np.testing.assert_allclose(mean1, mean + 0.2)


def test_plot_td_credit(tmp_path):
    assert figures.plot_td_credit(make_rows(), tmp_path / "td.png") is None
    assert not (tmp_path / "td.png").exists()
    p = figures.plot_td_credit(make_rows(with_td=True), tmp_path / "td.png", xi=1500)
    w, h = _png_size(p)
    assert 1000 <= w <= 1400 and 350 <= h <= 500


def test_panel_indices():
    np.testing.assert_array_equal(figures._panel_indices(5, 8), np.arange(5))
    idx = figures._panel_indices(50, 8)
    assert len(idx) == 8 and idx[0] == 0 and idx[-1] == 49
    assert np.all(np.diff(idx) > 0)


def test_filmstrip(tmp_path):
    rng = np.random.default_rng(0)
    top = rng.integers(0, 256, (40, 84, 84, 3), dtype=np.uint8)
    bot = rng.random((6, 84, 84, 3)).astype(np.float32)
    titles = ([f"t={i}" + (" A" if i % 10 == 0 else "") for i in range(40)], None)
    p = figures.save_filmstrip_figure(top, bot, tmp_path / "film.png", panel_titles=titles)
    w, h = _png_size(p)
    assert 1000 <= w <= 1600 and 250 <= h <= 500
    with pytest.raises(ValueError, match="T, H, W, 3"):
        figures.save_filmstrip_figure(top[..., 0], bot, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="panel titles"):
        figures.save_filmstrip_figure(top, bot, tmp_path / "bad.png", panel_titles=["a", "b", "c"])


def test_table1_with_the_fixed_references():
    rows = make_rows(configs=("dqn", "bsdqn"))
    rows += [dict(r, condition="wall_seeker", catastrophe=r["catastrophe"] - 1.0)
             for r in rows if r["condition"] == "adversarial"]
    rows += [{"config": names.REFERENCE_ROW, "seed": 0, "step": 0, "condition": c, "catastrophe": 5.0}
             for c in ("none", "random", "adversarial", "wall_seeker")]
    t = report.table1(rows)
    assert list(t) == ["dqn", "bsdqn", names.REFERENCE_ROW]
    assert list(t["dqn"]) == ["none", "random", "adversarial", "wall_seeker"]
    md = report.table1_markdown(t)
    assert "| Exp | No Perturb | Random Perturb | Adv. Perturb | Wall seeker |" in md
    assert "Adv. vs scripted" not in md  # only the columns the rows have, beyond the paper's three
    # The reference is shown, never bold: the best learned config is.
    assert "| *scripted driver* | 5.00 ± 0.00 | 5.00 ± 0.00 | 5.00 ± 0.00 | 5.00 ± 0.00 |" in md
    assert "| bsdqn | -0.90 ± 0.20 | **-1.10 ± 0.20** | **-2.50 ± 0.20** | **-3.50 ± 0.20** |" in md


def _axis(fig, title_start):
    (ax,) = [a for a in fig.axes if a.get_title().startswith(title_start)]
    return ax


def test_catastrophe_axes_are_symlog_with_decade_ticks_down_to_the_worst_value():
    rows = make_rows()
    for r in rows:  # early wall grinding (-1000s) and a late, nearly clean driver (about -1)
        r["catastrophe"] = -1200.0 if r["step"] < 2000 else -1.0
    fig = figures.learning_curves_figure(rows, "none", xi=1500)
    ax = _axis(fig, "Catastrophe reward")
    assert ax.get_yscale() == "symlog" and ax.yaxis.get_transform().linthresh == figures.SYMLOG_LINTHRESH
    lo, hi = ax.get_ylim()
    assert lo < -1200 and -0.1 < hi < 1
    ticks = [t for t in ax.get_yticks() if lo <= t <= hi]
    assert {0.0, -1.0, -10.0, -100.0, -1000.0} <= set(ticks)
    assert [_axis(fig, m).get_yscale() for m in ("Total progress", "Pure progress")] == ["linear", "linear"]


def _metric_rows(seeds=(0, 1), xi=4000, chunk=1000, n_chunks=8, adversary=True):
    rows = []
    for seed in seeds:
        for c in range(1, n_chunks + 1):
            step = c * chunk
            after = max(0, step - xi)
            rows.append({"config": "bsdqnadv", "seed": seed, "step": step, "episode_return": 10.0 * c,
                         "total_progress": 20.0 * c, "catastrophe": -1000.0 / c, "protagonist_loss": 1.0 / c,
                         "adversary_loss": (3.0 + seed) if after else None,
                         "adversary_updates": after // 40 if adversary else 0,
                         "adversary_steps": (after // 11) if adversary else 0,
                         "random_steps": 0 if adversary else after // 11})
    return rows


def test_training_figure_adds_the_adversarys_loss_and_turn_share_after_xi():
    rows = _metric_rows()
    fig = figures.training_figure(rows, xi=4000, expected_share=1 / 11)
    assert _axis(fig, "catastrophe reward").get_yscale() == "symlog"
    loss = _axis(fig, "adversary TD loss")
    seed1 = next(line for line in loss.get_lines() if line.get_label() == "seed 1")
    np.testing.assert_allclose(seed1.get_ydata()[4:], 4.0)  # the rows' values after xi
    assert np.isnan(seed1.get_ydata()[:4]).all()
    share = _axis(fig, "adversary's share of turns")
    seed0 = next(line for line in share.get_lines() if line.get_label() == "seed 0")
    np.testing.assert_array_equal(seed0.get_xdata(), np.arange(1, 9) * 1000.0)
    expected = np.diff([max(0, s - 4000) // 11 for s in range(0, 9000, 1000)]) / 1000.0
    np.testing.assert_allclose(seed0.get_ydata(), expected)
    assert any(line.get_label() == "n / (m + n)" and line.get_ydata()[0] == pytest.approx(1 / 11)
               for line in share.get_lines())
    steps, shares = figures.turn_shares([r for r in rows if r["seed"] == 0], "adversary")
    np.testing.assert_allclose(shares, expected)


def test_training_figure_without_an_adversary_keeps_four_panels():
    rows = [{k: v for k, v in r.items() if not k.startswith("adversary")} for r in _metric_rows(adversary=False)]
    no_turns = [{**r, "random_steps": 0} for r in rows]
    fig = figures.training_figure(no_turns)
    assert [a.get_title() for a in fig.axes if a.axison] == [label for _, label in curves._TRAINING_PANELS]
    fig = figures.training_figure(rows, xi=4000)  # random perturbation: its share, no adversary loss
    titles = [a.get_title() for a in fig.axes if a.axison]
    assert "random perturbation's share of turns" in titles and "adversary TD loss" not in titles
