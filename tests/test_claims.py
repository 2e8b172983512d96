"""The paper's four claims under the one rule: paired t tests, Holm within a claim, on constructed values."""

from __future__ import annotations

import copy
import zlib

import numpy as np
import pytest
from scipy import stats as sps

from rararl_jax import claims, stats
from rararl_jax.claims import FAILS, HOLDS, INCONCLUSIVE, compare_family, decide, summarize_claims
from rararl_jax.names import CONFIG_ORDER, REFERENCE_ROW
from rararl_jax.paper_table import PAPER_TABLE1

STEPS = (100, 200, 300, 400)
SEEDS = (0, 1, 2, 3, 4)
SEED_EFFECT = {s: 0.3 * np.sin(3.0 * s) for s in range(32)}  # shared by every config: pairing removes it
# Every claim holds by a wide margin: each config 0.5 better than the next under random, 1.0 under attack.
CLEAR = {cfg: {"none": -0.1 * i, "random": -1.0 - 0.5 * i, "adversarial": -3.0 - 1.0 * i}
         for i, cfg in enumerate(reversed(CONFIG_ORDER))}


def own_noise(sd=0.1):
    """Independent noise per (config, condition, seed), from a fixed seed."""
    table = {}

    def noise(cfg, cond, seed):
        if (cfg, cond, seed) not in table:
            rng = np.random.default_rng([zlib.crc32(f"{cfg}/{cond}".encode()), seed])
            table[cfg, cond, seed] = float(rng.normal(0, sd))
        return table[cfg, cond, seed]
    return noise


def make_rows(values, seeds=SEEDS, noise=None, early=0.0):
    """Curve rows: ``values[cfg][cond]`` + the seed effect (+ ``noise(cfg, cond, seed)``) at the last three
    snapshots; the first snapshot is ``early`` lower (outside the window)."""
    rows = []
    for cfg, by_cond in values.items():
        for cond, v in by_cond.items():
            for seed in seeds:
                x = v + SEED_EFFECT[seed] + (noise(cfg, cond, seed) if noise else 0.0)
                for step in STEPS:
                    rows.append({"config": cfg, "seed": seed, "step": step, "condition": cond,
                                 "catastrophe": x - (early if step == STEPS[0] else 0.0), "crashed": 0.5})
    return rows


def verdicts(rows, **kw):
    return [c["verdict"] for c in summarize_claims(rows, **kw)]


Z5 = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / np.std([-2.0, -1.0, 0.0, 1.0, 2.0], ddof=1)  # mean 0, sd 1


def with_p(p, n=5):
    """Five per-seed differences with sd 1 whose one-sided t test has p-value ``p``."""
    return sps.t.isf(p, n - 1) / np.sqrt(n) + Z5


def test_decide_on_hand_made_numbers():
    iv = stats.Interval

    def c(lo, hi, p_holm, n=5):
        return {"n": n, "t": iv((lo + hi) / 2, lo, hi, n), "p_holm": p_holm}
    assert decide([c(0.1, 2.0, 0.01), c(0.2, 1.0, 0.024)]) == HOLDS
    assert decide([c(0.1, 2.0, 0.01), c(0.2, 1.0, 0.03)]) == INCONCLUSIVE  # one-sided 2.5%, not 5%
    assert decide([c(0.1, 2.0, 0.01), c(-0.1, 1.0, 0.06)]) == INCONCLUSIVE
    assert decide([c(0.1, 2.0, 0.01), c(-2.0, -0.1, 1.0)]) == FAILS  # one comparison against the claim
    assert decide([c(0.0, 0.0, 1.0)]) == FAILS  # exactly as good: no improvement
    assert decide([c(0.1, 2.0, 0.01, n=4)]) == INCONCLUSIVE  # too few seeds, however clear
    assert decide([c(-2.0, -0.1, 1.0, n=4)]) == INCONCLUSIVE  # either way
    assert decide([c(0.1, 2.0, 0.01, n=4)], min_seeds=4) == HOLDS
    assert decide([c(0.1, 2.0, 0.01)], complete=False) == INCONCLUSIVE  # a needed config is missing ...
    assert decide([c(-2.0, -0.1, 1.0)], complete=False) == FAILS  # ... but what is there can refute it
    assert decide([]) == INCONCLUSIVE


def test_family_numbers_against_an_independent_computation():
    diffs = [[0.9, 1.4, 0.7, 1.2, 1.1], [0.2, -0.3, 0.5, 0.4, 0.1], [2.0, 2.5, 1.0, 1.5, 3.0]]
    got = compare_family(diffs)
    ps = []
    for d, g in zip(diffs, got):
        x = np.asarray(d)
        m, s = x.mean(), x.std(ddof=1)
        half = sps.t.ppf(0.975, 4) * s / np.sqrt(5)
        assert (g["t"].lo, g["t"].hi) == pytest.approx((m - half, m + half))
        ps.append(sps.t.sf(m / (s / np.sqrt(5)), 4))  # one-sided: P(T_4 >= t)
        assert g["p"] == pytest.approx(ps[-1])
        assert g["bootstrap"] == stats.bootstrap_interval(d)
        assert g["n"] == 5 and g["sd"] == pytest.approx(s)
    # Holm by hand: order the p-values, multiply by 3, 2, 1, keep the running maximum.
    order = np.argsort(ps)
    running, hand = 0.0, [0.0] * 3
    for k, i in enumerate(order):
        running = max(running, min(1.0, (3 - k) * ps[i]))
        hand[i] = running
    assert [g["p_holm"] for g in got] == pytest.approx(hand)
    assert hand[1] == pytest.approx(min(1.0, ps[1]))  # the largest p is adjusted by 1 (then the running max)


def test_holm_worked_by_hand_decides_a_claim():
    # Raw one-sided p 0.001, 0.01, 0.02: Holm 3 x 0.001, max(0.003, 2 x 0.01), max(0.02, 0.02): all < 0.025.
    got = compare_family([with_p(0.001), with_p(0.01), with_p(0.02)])
    assert [g["p_holm"] for g in got] == pytest.approx([0.003, 0.02, 0.02])
    assert decide(got) == HOLDS
    # Raw 0.01, 0.015, 0.02, each below 0.025 alone: Holm 0.03, 0.03, 0.03: no comparison clears.
    got = compare_family([with_p(0.01), with_p(0.015), with_p(0.02)])
    assert [g["p"] for g in got] == pytest.approx([0.01, 0.015, 0.02])
    assert [g["p_holm"] for g in got] == pytest.approx([0.03, 0.03, 0.03])
    assert decide(got) == INCONCLUSIVE


def test_one_comparison_holds_exactly_when_its_95_percent_t_interval_is_above_zero():
    for p in (0.001, 0.02, 0.024, 0.026, 0.04, 0.2):
        (g,) = compare_family([with_p(p)])
        assert (decide([g]) == HOLDS) == (g["t"].lo > 0) == (p < 0.025), p


def test_a_t_interval_just_across_zero_is_inconclusive_where_the_bootstrap_clears_it():
    d = [-0.2, 0.3, 0.4, 0.5, 1.0]
    (g,) = compare_family([d])
    assert g["t"].lo < 0 < g["t"].hi and g["t"].lo > -0.2  # just includes 0
    assert g["bootstrap"].lo > 0  # the percentile bootstrap (the old rule) would call it a hold
    assert g["p"] > 0.05 and decide([g]) == INCONCLUSIVE
    (g,) = compare_family([[x + 0.2 for x in d]])  # a little more effect: the test clears
    assert decide([g]) == HOLDS


def test_clear_effects_hold_and_reversed_ones_do_not():
    found = summarize_claims(make_rows(CLEAR, noise=own_noise()))
    assert [c["verdict"] for c in found] == [HOLDS] * 4 and [c["holds"] for c in found] == [True] * 4
    assert [len(c["comparisons"]) for c in found] == [6, 8, 4, 5]
    for c in found:  # what a report needs, per claim and per comparison
        assert c["interval"].lo > 0 and c["bootstrap"].lo > 0 and c["n"] == 5 and c["seeds_for_power"] <= 5
        assert all(x["p_holm"] < claims.ALPHA and x["verdict"] == HOLDS for x in c["comparisons"])
        assert "Holm p" in c["evidence"] and "bootstrap [" in c["evidence"]
    v = copy.deepcopy(CLEAR)
    for cond in ("random", "adversarial"):  # the risk terms now cost 0.5 everywhere
        v["bsdqnrandriskaverse"][cond] = v["bsdqnrand"][cond] - 0.5
        v["bsdqnadvriskaverse"][cond] = v["bsdqnadv"][cond] - 0.5
    found = summarize_claims(make_rows(v, noise=own_noise()))
    assert found[2]["verdict"] == FAILS and found[2]["holds"] is False
    assert found[2]["interval"].hi <= 0 and found[2]["deciding"].startswith("bsdqn")
    assert found[3]["verdict"] == FAILS  # bsdqnadvriskaverse is now worse than bsdqnadv under attack
    v = copy.deepcopy(CLEAR)
    for cfg in v:
        v[cfg]["adversarial"] = v[cfg]["random"] + 1.0  # adversarial is the milder one
    assert verdicts(make_rows(v, noise=own_noise()))[0] == FAILS


def test_one_comparison_below_zero_keeps_a_claim_from_holding():
    v = copy.deepcopy(CLEAR)
    v["bsdqnrandriskaverse"]["random"] = v["bsdqn"]["random"] - 0.05  # one of (b)'s eight: a little worse
    rows = make_rows(v, noise=own_noise(0.2))
    b = summarize_claims(rows)[1]
    per = {(x["better"], x["better_condition"]): x for x in b["comparisons"]}
    low = per["bsdqnrandriskaverse", "random"]
    assert low["mean"] < 0 and low["t"].lo < 0 < low["t"].hi and low["verdict"] == INCONCLUSIVE
    assert sum(x["verdict"] == HOLDS for x in b["comparisons"]) == 7
    assert b["verdict"] == INCONCLUSIVE and b["deciding"] == "bsdqnrandriskaverse (random) vs bsdqn (random)"
    # The per-seed mean of the eight comparisons (the old rule's statistic) clears 0 by far.
    values = claims.claim_values(rows)
    pooled = [np.mean([values[cond][cfg][s] - values[cond]["bsdqn"][s] for cfg in claims.PERTURB_TRAINED
                       for cond in ("random", "adversarial")]) for s in SEEDS]
    assert stats.t_interval(pooled).lo > 0.5 and stats.bootstrap_interval(pooled).lo > 0.5
    v["bsdqnrandriskaverse"]["random"] = v["bsdqn"]["random"] - 1.0  # clearly worse: refuted
    b = summarize_claims(make_rows(v, noise=own_noise(0.2)))[1]
    assert b["verdict"] == FAILS and b["deciding"] == "bsdqnrandriskaverse (random) vs bsdqn (random)"


def test_seeds_for_80_percent_power():
    # Known value: one-sided one-sample t test, effect = sd, alpha 0.05: 8 seeds give 81.5%.
    assert stats.seeds_for_all_greater([(1.0, 1.0)]) == 8
    assert stats.t_power_greater(8, 1.0, 1.0) == pytest.approx(0.815, abs=1e-3)
    assert stats.seeds_for_all_greater([(-1.0, 1.0)]) is None and stats.seeds_for_all_greater([(0.0, 1.0)]) is None
    assert stats.seeds_for_all_greater([(1.0, 0.0)]) == 2  # no spread: any two seeds decide
    # Against a simulation of the test (independent of the non-central t).
    rng = np.random.default_rng(0)
    x = rng.normal(0.7, 1.0, size=(40_000, 6))
    t = x.mean(1) / (x.std(1, ddof=1) / np.sqrt(6))
    assert np.mean(t > sps.t.ppf(1 - 0.01, 5)) == pytest.approx(stats.t_power_greater(6, 0.7, 1.0, 0.01), abs=0.01)
    # In a claim: each comparison at alpha / m, its observed mean and spread; the claim: all m at once.
    v = copy.deepcopy(CLEAR)
    for cond in ("random", "adversarial"):
        v["bsdqnrandriskaverse"][cond] = v["bsdqnrand"][cond] + 0.1  # (c): a small gain under noise
        v["bsdqnadvriskaverse"][cond] = v["bsdqnadv"][cond] + 0.1
    c = summarize_claims(make_rows(v, noise=own_noise(0.2)))[2]
    assert c["verdict"] == INCONCLUSIVE
    m = len(c["comparisons"])
    for x in c["comparisons"]:
        want = stats.seeds_for_all_greater([(x["mean"], x["sd"])], 0.8, claims.ALPHA / m) if x["mean"] > 0 else None
        assert x["seeds_for_power"] == want
    effects = [(x["mean"], x["sd"]) for x in c["comparisons"]]
    hand = None if min(e for e, _ in effects) <= 0 else next(
        n for n in range(2, 1001) if 1 - sum(1 - stats.t_power_greater(n, e, s, claims.ALPHA / m) for e, s in effects) >= 0.8)
    assert c["seeds_for_power"] == hand
    assert f"80% power for all {m}" in c["evidence"] and "one-sided" in c["power_test"]


def test_too_few_seeds_or_missing_configs_are_inconclusive():
    four = make_rows(CLEAR, seeds=(0, 1, 2, 3), noise=own_noise())
    assert verdicts(four) == [INCONCLUSIVE] * 4
    assert "fewer than 5: inconclusive" in summarize_claims(four)[0]["evidence"]
    assert verdicts(four, min_seeds=4) == [HOLDS] * 4
    one_seed = make_rows(CLEAR, seeds=(0,))
    assert verdicts(one_seed) == [INCONCLUSIVE] * 4
    assert "one seed, no interval" in summarize_claims(one_seed)[0]["evidence"]
    assert verdicts([]) == [INCONCLUSIVE] * 4
    few = {c: CLEAR[c] for c in ("dqn", "bsdqnrand", "bsdqnadv")}
    found = summarize_claims(make_rows(few, noise=own_noise()))
    assert found[0]["verdict"] == HOLDS  # (a) is judged on the configs there are
    assert [c["verdict"] for c in found[1:]] == [INCONCLUSIVE] * 3
    assert "missing" in found[1]["evidence"] and "needed configs missing" in found[2]["evidence"]


@pytest.mark.filterwarnings("ignore:Precision loss occurred")  # differences equal up to rounding
def test_the_papers_own_table():
    # The paper's Table 1 as true values: (b)-(d) hold; (a) does not, since the paper's own
    # bsdqnadvriskaverse is hit exactly as hard by random as by adversarial perturbation (-0.1, -0.1).
    found = summarize_claims(make_rows(PAPER_TABLE1))
    assert [c["verdict"] for c in found] == [FAILS, HOLDS, HOLDS, HOLDS]
    assert found[0]["deciding"] == "bsdqnadvriskaverse (random) vs bsdqnadvriskaverse (adversarial)"
    assert [x["verdict"] for x in found[0]["comparisons"]] == [HOLDS] * 5 + [FAILS]


def test_no_crashes_anywhere_means_no_claim_holds():
    zero = {c: {k: 0.0 for k in d} for c, d in CLEAR.items()}
    found = summarize_claims([dict(r, catastrophe=0.0) for r in make_rows(zero)])
    assert [c["verdict"] for c in found] == [FAILS] * 4 and [c["holds"] for c in found] == [False] * 4


def test_claims_use_the_last_three_snapshots_and_ignore_the_reference():
    rows = make_rows(CLEAR, noise=own_noise(), early=50.0)  # a terrible first snapshot everywhere but ...
    rows = [r for r in rows if not (r["config"] == "bsdqnadvriskaverse" and r["step"] == STEPS[0])]
    rows += [{"config": REFERENCE_ROW, "seed": 0, "step": 0, "condition": c, "catastrophe": 10.0}
             for c in ("none", "random", "adversarial")]  # a reference that would win everything
    assert verdicts(rows) == [HOLDS] * 4
    values = claims.claim_values(rows)
    assert values["adversarial"]["dqn"][0] == pytest.approx(CLEAR["dqn"]["adversarial"] + SEED_EFFECT[0]
                                                            + own_noise()("dqn", "adversarial", 0))
    assert set(values["none"]) == set(CONFIG_ORDER) | {REFERENCE_ROW}
