"""The paper's four claims: holds / does not hold / inconclusive on constructed curve rows."""

from __future__ import annotations

import copy

import pytest

from rararl_jax import claims
from rararl_jax.claims import FAILS, HOLDS, INCONCLUSIVE, summarize_claims
from rararl_jax.names import CONFIG_ORDER, REFERENCE_ROW
from rararl_jax.paper_table import PAPER_TABLE1

STEPS = (100, 200, 300, 400)
SEEDS = (0, 1, 2, 3, 4)
PAPER = PAPER_TABLE1  # the paper's Table 1 as the true catastrophe rewards
SEED_EFFECT = {0: 0.3, 1: -0.2, 2: 0.1, 3: -0.4, 4: 0.2}  # shared by every config: pairing removes it


def make_rows(values, seeds=SEEDS, noise=None, early=0.0):
    """Curve rows: ``values[cfg][cond]`` + the seed effect (+ ``noise[cfg][seed]``) at the last three
    snapshots; the first snapshot is ``early`` lower (outside the window)."""
    rows = []
    for cfg, by_cond in values.items():
        for cond, v in by_cond.items():
            for seed in seeds:
                for step in STEPS:
                    x = v + SEED_EFFECT[seed] + (noise or {}).get(cfg, {}).get(seed, 0.0)
                    rows.append({"config": cfg, "seed": seed, "step": step, "condition": cond,
                                 "catastrophe": x - (early if step == STEPS[0] else 0.0), "crashed": 0.5})
    return rows


def verdicts(rows):
    return [c["verdict"] for c in summarize_claims(rows)]


def test_verdict_rule():
    iv = claims.stats.Interval
    assert claims.verdict(iv(1.0, 0.1, 2.0, 5)) == HOLDS
    assert claims.verdict(iv(-1.0, -2.0, -0.1, 5)) == FAILS
    assert claims.verdict(iv(0.0, 0.0, 0.0, 5)) == FAILS  # exactly as good: no improvement
    assert claims.verdict(iv(0.5, -0.1, 1.0, 5)) == INCONCLUSIVE
    assert claims.verdict(iv(1.0, 1.0, 1.0, 1)) == INCONCLUSIVE  # one seed: no interval
    assert claims.verdict(iv(1.0, 0.5, 2.0, 4)) == INCONCLUSIVE  # too few seeds to trust the interval
    assert claims.verdict(iv(1.0, 0.5, 2.0, 4), min_seeds=3) == HOLDS
    assert claims.verdict(None) == INCONCLUSIVE


def test_all_hold_on_the_papers_table():
    found = summarize_claims(make_rows(PAPER))
    assert [c["verdict"] for c in found] == [HOLDS] * 4
    assert [c["holds"] for c in found] == [True] * 4
    a = found[0]
    # (a): random - adversarial per config: 1.0, 1.4, 1.1, 1.6, 0.5, 0.0 -> mean 5.6 / 6.
    assert a["difference"].mean == pytest.approx(5.6 / 6)
    assert a["difference"].lo == pytest.approx(5.6 / 6) and a["difference"].n == 5  # the seed effect cancels
    assert len(a["comparisons"]) == 6 and "over 6 comparisons" in a["evidence"]
    assert [c["verdict"] for c in a["comparisons"]][-1] == FAILS  # bsdqnadvriskaverse alone: a tie
    assert len(found[1]["comparisons"]) == 8 and len(found[2]["comparisons"]) == 4
    assert found[3]["difference"] is None and len(found[3]["comparisons"]) == 5
    assert all(c["verdict"] == HOLDS for c in found[3]["comparisons"])


def test_no_crashes_anywhere_means_no_claim_holds():
    zero = {c: {k: 0.0 for k in d} for c, d in PAPER.items()}
    rows = [dict(r, catastrophe=0.0) for r in make_rows(zero)]
    found = summarize_claims(rows)
    assert [c["verdict"] for c in found] == [FAILS] * 4
    assert [c["holds"] for c in found] == [False] * 4


def test_opposite_orderings_do_not_hold():
    v = copy.deepcopy(PAPER)
    for c in v:
        v[c]["adversarial"] = v[c]["random"] + 1.0  # adversarial is the milder one
    assert verdicts(make_rows(v))[0] == FAILS
    v = copy.deepcopy(PAPER)
    for cond in ("random", "adversarial"):
        v["bsdqnrandriskaverse"][cond] = v["bsdqnrand"][cond] - 0.5
        v["bsdqnadvriskaverse"][cond] = v["bsdqnadv"][cond] - 0.5
    got = verdicts(make_rows(v))
    assert got[2] == FAILS  # the risk terms hurt
    assert got[3] == FAILS  # bsdqnadvriskaverse is now worse than bsdqnadv under attack


RISK_NOISE = {0: 1.0, 1: -1.0, 2: 1.0, 3: -1.0, 4: 0.0}  # bsdqnadvriskaverse's own noise per seed


def _noisy_risk_gain(gain):
    """The claims on the paper's table with the risk terms worth ``gain`` for adv (nothing for rand),
    under config-specific noise of +-1 per seed on bsdqnadvriskaverse (:data:`RISK_NOISE`)."""
    v = copy.deepcopy(PAPER)
    v["bsdqnrandriskaverse"] = dict(v["bsdqnrand"])
    v["bsdqnadvriskaverse"] = {k: x + gain for k, x in v["bsdqnadv"].items()}
    return summarize_claims(make_rows(v, noise={"bsdqnadvriskaverse": RISK_NOISE}))


def test_seed_noise_larger_than_the_effect_is_inconclusive():
    found = _noisy_risk_gain(0.05)  # the noise swamps a 0.05 improvement
    c = found[2]
    assert c["verdict"] == INCONCLUSIVE and c["holds"] is None
    assert c["difference"].lo < 0 < c["difference"].hi
    # (d): beats most configs clearly, but not bsdqnadv, within the noise.
    d = found[3]
    per = {x["worse"]: x["verdict"] for x in d["comparisons"]}
    assert per["bsdqnadv"] == INCONCLUSIVE and per["dqn"] == HOLDS
    assert d["verdict"] == INCONCLUSIVE
    # Each inconclusive claim says how many seeds its observed effect and spread would need:
    # here a 0.05 effect under noise of +-1 needs more than any run would have.
    assert c["seeds_needed"] is None and "more than 1000 seeds would be needed" in c["evidence"]
    assert all(x["seeds_needed"] is None for x in d["comparisons"] if x["verdict"] != INCONCLUSIVE)
    assert all(f["seeds_needed"] is None for f in found if f["verdict"] != INCONCLUSIVE)


def test_an_inconclusive_claim_says_how_many_seeds_would_decide_it():
    from rararl_jax import stats

    found = _noisy_risk_gain(0.5)
    c = found[2]
    # (c)'s per-seed difference: the mean of its four comparisons, two of them 0 (the rand pairs are
    # equal) and two 0.5 + the seed's noise (the adv pair under random and under adversarial)
    per_seed = [0.5 * (0.5 + RISK_NOISE[s]) for s in SEEDS]
    assert c["verdict"] == INCONCLUSIVE and c["seeds_needed"] == stats.seeds_needed(per_seed)
    assert 5 < c["seeds_needed"] < 40 and f"about {c['seeds_needed']} seeds would decide it" in c["evidence"]
    assert all(f["seeds_needed"] is None for f in found if f["verdict"] != INCONCLUSIVE)
    d = found[3]  # every comparison must hold: the inconclusive one that needs the most seeds decides
    open_ = [x["seeds_needed"] for x in d["comparisons"] if x["verdict"] == INCONCLUSIVE]
    assert d["verdict"] == INCONCLUSIVE and d["seeds_needed"] == (None if None in open_ else max(open_))


def test_claim_d_needs_every_comparison():
    v = copy.deepcopy(PAPER)
    v["bsdqnadv"]["adversarial"] = v["bsdqnadvriskaverse"]["adversarial"]  # a tie with one config
    d = summarize_claims(make_rows(v))[3]
    assert d["verdict"] == FAILS
    assert "does not hold" in d["evidence"] and "bsdqnadv (adversarial)" in d["evidence"]


def test_missing_configs_or_seeds_are_inconclusive():
    assert verdicts([]) == [INCONCLUSIVE] * 4
    few = {c: PAPER[c] for c in ("dqn", "bsdqnrand", "bsdqnadv")}
    found = summarize_claims(make_rows(few))
    assert found[0]["verdict"] == HOLDS  # (a) is judged on the configs there are
    assert [c["verdict"] for c in found[1:]] == [INCONCLUSIVE] * 3
    assert "missing" in found[1]["evidence"] and "needed configs missing" in found[2]["evidence"]
    one_seed = make_rows(PAPER, seeds=(0,))
    assert verdicts(one_seed) == [INCONCLUSIVE] * 4
    assert "one seed, no interval" in summarize_claims(one_seed)[0]["evidence"]
    four = make_rows(PAPER, seeds=(0, 1, 2, 3))
    assert verdicts(four) == [INCONCLUSIVE] * 4
    assert "fewer than 5 seeds" in summarize_claims(four)[0]["evidence"]
    assert [c["verdict"] for c in summarize_claims(four, min_seeds=4)] == [HOLDS] * 4


def test_claims_use_the_last_three_snapshots_and_ignore_the_reference():
    rows = make_rows(PAPER, early=50.0)  # a terrible first snapshot everywhere but bsdqnadvriskaverse ...
    rows = [r for r in rows if not (r["config"] == "bsdqnadvriskaverse" and r["step"] == STEPS[0])]
    rows += [{"config": REFERENCE_ROW, "seed": 0, "step": 0, "condition": c, "catastrophe": 10.0}
             for c in ("none", "random", "adversarial")]  # a reference that would win everything
    assert verdicts(rows) == [HOLDS] * 4
    values = claims.claim_values(rows)
    assert values["adversarial"]["dqn"][0] == pytest.approx(-4.0 + 0.3)
    assert set(values["none"]) == set(CONFIG_ORDER) | {REFERENCE_ROW}
