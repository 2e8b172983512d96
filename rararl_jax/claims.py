"""The paper's four robustness claims, each judged holds / does not hold / inconclusive by one rule.

The statistic is each seed's catastrophe reward per episode (higher is
better) averaged over the last ``window`` (3) snapshots, from curve rows (see
:mod:`rararl_jax.rows`). Configurations share seeds and every model drives
the same evaluation episodes, so a comparison "A beats B" is the per-seed
difference ``d_s = A_s - B_s`` over the seeds both have (paired).

The rule (:func:`decide`; the same words in docs/evaluation.md, "Claims"). A claim is made of m
comparisons, each claimed positive (m = 6, 8, 4, 5 for (a)-(d)):

1. Each comparison is tested one-sided, H0: mean(d) <= 0 against mean(d) > 0, by the paired
   t test over seeds (:func:`rararl_jax.stats.t_pvalue_greater`); Holm's step-down correction
   across the claim's m comparisons (:func:`rararl_jax.stats.holm`) gives each its adjusted p.
2. **inconclusive** if a comparison has fewer than ``MIN_SEEDS`` (5) shared seeds: too few to decide
   anything either way.
3. **does not hold** if some comparison's two-sided 95% Student-t interval of mean(d)
   (:func:`rararl_jax.stats.t_interval`) lies entirely at or below 0 (hi <= 0): the data show the
   opposite of the claim, or no difference at all (e.g. neither configuration ever crashes).
4. **inconclusive** if a configuration the claim needs is missing.
5. **holds** if every comparison's Holm-adjusted one-sided p is below ``ALPHA`` (0.025);
6. **inconclusive** otherwise.

Steps 3 and 5 are mirror images: a one-sided test at 2.5% rejects exactly when the two-sided 95%
t interval lies above 0, so for a claim of one comparison "holds" is "its 95% interval is above 0"
and "does not hold" is "its 95% interval is at or below 0"; with m comparisons Holm makes "holds"
stricter than that.

Why every comparison and not their pooled per-seed mean: the claims say each pairing improves
(e.g. (b): each of four perturbation-trained configs beats bsdqn under each of two tests), and a
pooled mean can clear 0 with half its comparisons at or below it (docs/evaluation.md has a case). Holm keeps
the m statements "comparison i clears" valid together at family-wise 2.5% (one-sided); for the verdict alone,
requiring all m tests to reject is already a 2.5%-level (intersection-union) test, so Holm only makes
"holds" harder. Step 3 uses each comparison's own uncorrected 95% interval: one comparison clearly
against the claim refutes it, and a reproduction should err toward "does not hold", not "holds".

Secondary, reported and never deciding: each comparison's 95% percentile paired bootstrap
interval (:func:`rararl_jax.stats.bootstrap_interval`).

Power, reported (``POWER_TEST``): for each comparison, the seeds for 80% power of its one-sided paired
t test at alpha / m (Bonferroni, the strictest Holm step, so enough for Holm too), at the observed
mean difference as the effect size and the observed spread (non-central t,
:func:`rararl_jax.stats.seeds_for_all_greater`); for the claim, the seeds at which all m tests reject
with probability >= 80% (Bonferroni bound ``1 - sum_i (1 - power_i)``). None where an observed mean
is <= 0 (no number of seeds makes the claim likely to hold at that effect) or more than
``stats.MAX_SEEDS_NEEDED`` would be needed.

  (a) adversarial perturbation is stronger than random: random - adversarial, for each
      configuration there is;
  (b) training with perturbation improves robustness: bsdqnrand, bsdqnadv and their
      risk-averse variants minus bsdqn, under random and adversarial tests;
  (c) the risk terms improve robustness: bsdqnrandriskaverse - bsdqnrand and
      bsdqnadvriskaverse - bsdqnadv, under random and adversarial tests;
  (d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack:
      bsdqnadvriskaverse minus each other configuration.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from rararl_jax import stats
from rararl_jax.names import CONFIG_ORDER
from rararl_jax.rows import window_values

PERTURB_TRAINED = ("bsdqnrand", "bsdqnrandriskaverse", "bsdqnadv", "bsdqnadvriskaverse")
RISK_PAIRS = (("bsdqnrandriskaverse", "bsdqnrand"), ("bsdqnadvriskaverse", "bsdqnadv"))
METHOD = "bsdqnadvriskaverse"
HOLDS, FAILS, INCONCLUSIVE = "holds", "does not hold", "inconclusive"
WINDOW = 3
MIN_SEEDS = 5  # the fewest shared seeds a verdict other than inconclusive needs
ALPHA = 0.025  # one-sided, family-wise per claim (Holm): the 95% interval's lower end for one comparison
POWER_TEST = ("one-sided paired t test at alpha / m (Bonferroni), non-central t, "
              "at the observed mean difference and spread")

# A comparison: (better, better's condition, worse, worse's condition), claimed better > worse.
Comparison = tuple[str, str, str, str]


def compare_family(diffs: Sequence[Sequence[float]], *, alpha: float = ALPHA, level: float = stats.LEVEL,
                power: float = stats.POWER) -> list[dict[str, Any]]:
    """The numbers :func:`decide` reads, for one claim's comparisons.

    Args:
      diffs: per comparison, its per-seed paired differences ``d_s`` ([n_i] each, n_i >= 1).
      alpha: family-wise level of the Holm correction.
      level: coverage of the t and bootstrap intervals.
      power: the power the seed counts are for.

    Returns:
      Per comparison ``{"n", "mean", "sd" (ddof 1, NaN for one seed), "t" (Student-t Interval),
      "p" (one-sided), "p_holm" (Holm-adjusted over ``diffs``), "bootstrap" (percentile Interval,
      secondary), "seeds_for_power" (see the module docstring; None: not reachable)}``.
    """
    out = []
    for d in diffs:
        x = np.asarray(d, np.float64)
        sd = float(x.std(ddof=1)) if x.size >= 2 else math.nan
        out.append({"n": int(x.size), "mean": float(x.mean()), "sd": sd, "t": stats.t_interval(x, level),
                    "p": stats.t_pvalue_greater(x), "bootstrap": stats.bootstrap_interval(x, level)})
    adjusted = stats.holm({i: c["p"] for i, c in enumerate(out)})
    per_test = alpha / max(1, len(out))
    for i, c in enumerate(out):
        c["p_holm"] = adjusted[i]
        c["seeds_for_power"] = stats.seeds_for_all_greater([(c["mean"], c["sd"])], power, per_test)
    return out


def decide(tested: Sequence[Mapping[str, Any]], *, alpha: float = ALPHA, min_seeds: int = MIN_SEEDS,
           complete: bool = True) -> str:
    """The claims' one decision rule (steps 2-6 of the module docstring) on :func:`compare_family`'s numbers.

    Args:
      tested: the claim's comparisons (their ``n``, ``t`` and ``p_holm``); one comparison with its
        family's ``p_holm`` gives that comparison's own verdict within the claim.
      alpha: family-wise level.
      min_seeds: the fewest shared seeds for a verdict other than inconclusive.
      complete: False when a comparison the claim needs could not be made (a config is missing).

    Returns:
      ``HOLDS``, ``FAILS`` or ``INCONCLUSIVE``.
    """
    if not tested or min(c["n"] for c in tested) < max(2, min_seeds):
        return INCONCLUSIVE
    if any(c["t"].hi <= 0.0 for c in tested):
        return FAILS
    if complete and all(c["p_holm"] < alpha for c in tested):
        return HOLDS
    return INCONCLUSIVE


def fmt_p(p: float) -> str:
    """A p-value for a report: three significant digits, below 0.0001 as ``< 0.0001``."""
    return "< 0.0001" if p < 1e-4 else f"{p:.3g}"


def _seeds(n: int | None) -> str:
    return f"more than {stats.MAX_SEEDS_NEEDED}" if n is None else f"{n}"


def _fmt(c: Mapping[str, Any]) -> str:
    """One comparison as evidence text."""
    head = (f"{c['better']} ({c['better_condition']}) {c['a']:.2f} vs {c['worse']} ({c['worse_condition']}) "
            f"{c['b']:.2f}: {c['mean']:+.2f}")
    if c["n"] < 2:
        return f"{head} (one seed, no interval; {c['verdict']})"
    t, b = c["t"], c["bootstrap"]
    return (f"{head}, t [{t.lo:+.2f}, {t.hi:+.2f}], Holm p {fmt_p(c['p_holm'])}, bootstrap [{b.lo:+.2f}, {b.hi:+.2f}], "
            f"80% power: {_seeds(c['seeds_for_power'])} seeds ({c['verdict']})")


def _claim(text: str, values: Mapping[str, Mapping[str, Mapping[int, float]]], comparisons: Sequence[Comparison],
           *, alpha: float, level: float, min_seeds: int) -> dict[str, Any]:
    """One claim: its comparisons' numbers, the verdict of :func:`decide`, and the evidence text."""
    done, diffs, missing = [], [], []
    for better, cond_b, worse, cond_w in comparisons:
        a, b = values.get(cond_b, {}).get(better), values.get(cond_w, {}).get(worse)
        shared = sorted(s for s in set(a or {}) & set(b or {}) if math.isfinite(a[s]) and math.isfinite(b[s]))
        if not shared:
            missing.append(f"{better}/{cond_b} or {worse}/{cond_w}")
            continue
        done.append({"better": better, "better_condition": cond_b, "worse": worse, "worse_condition": cond_w,
                     "a": float(np.mean([a[s] for s in shared])), "b": float(np.mean([b[s] for s in shared]))})
        diffs.append([a[s] - b[s] for s in shared])
    for c, numbers in zip(done, compare_family(diffs, alpha=alpha, level=level)):
        c.update(numbers)
        c["verdict"] = decide([c], alpha=alpha, min_seeds=min_seeds)
    v = decide(done, alpha=alpha, min_seeds=min_seeds, complete=not missing)
    m = len(done)
    needed = stats.seeds_for_all_greater([(c["mean"], c["sd"]) for c in done], stats.POWER, alpha / max(1, m))
    # the deciding comparison: the one furthest below 0 for "does not hold", else the weakest (largest Holm p)
    key = (lambda c: c["t"].hi) if v == FAILS else (lambda c: -c["p_holm"])
    deciding = min(done, key=key) if done else None
    n = min((c["n"] for c in done), default=0)
    parts = []
    if done:
        few = f" (fewer than {min_seeds}: inconclusive)" if n < max(2, min_seeds) else ""
        parts.append(f"{sum(c['p_holm'] < alpha for c in done)}/{m} comparisons clear Holm at {alpha:g}, "
                     f"{sum(c['t'].hi <= 0 for c in done)} against the claim (t interval <= 0), "
                     f"{n} shared seeds{few}, 80% power for all {m}: {_seeds(needed)} seeds")
    parts += [_fmt(c) for c in done] or ["needed configs missing"]
    if missing:
        parts.append("missing: " + ", ".join(missing))
    label = None if deciding is None else (f"{deciding['better']} ({deciding['better_condition']}) vs "
                                           f"{deciding['worse']} ({deciding['worse_condition']})")
    return {"claim": text, "verdict": v, "holds": {HOLDS: True, FAILS: False}.get(v), "evidence": "; ".join(parts),
            "comparisons": done, "missing": missing, "n": n, "alpha": alpha, "min_seeds": min_seeds,
            "deciding": label, "interval": None if deciding is None else deciding["t"],
            "bootstrap": None if deciding is None else deciding["bootstrap"],
            "seeds_for_power": needed, "power_test": POWER_TEST}


def claim_values(rows: Iterable[Mapping[str, Any]], window: int = WINDOW) -> dict[str, dict[str, dict[int, float]]]:
    """``[condition][config][seed]`` -> the seed's catastrophe reward averaged over the last ``window`` snapshots."""
    rows = list(rows)
    conditions = dict.fromkeys(r["condition"] for r in rows)
    return {c: window_values(rows, "catastrophe", c, window) for c in conditions}


def claim_comparisons(values: Mapping[str, Mapping[str, Any]]) -> list[list[Comparison]]:
    """The comparisons of claims (a)-(d); (a)'s over the configurations in ``values``."""
    learned = [c for c in CONFIG_ORDER if any(c in by_cfg for by_cfg in values.values())]
    return [[(cfg, "random", cfg, "adversarial") for cfg in learned],
            [(cfg, cond, "bsdqn", cond) for cond in ("random", "adversarial") for cfg in PERTURB_TRAINED],
            [(risk, cond, plain, cond) for risk, plain in RISK_PAIRS for cond in ("random", "adversarial")],
            [(METHOD, "adversarial", cfg, "adversarial") for cfg in CONFIG_ORDER if cfg != METHOD]]


CLAIM_TEXTS = (
    "(a) Adversarial perturbation is stronger than random perturbation (catastrophe reward under random "
    "minus under adversarial, for each of the six configs).",
    "(b) Training with perturbation improves robustness (bsdqnrand, bsdqnadv and their risk-averse variants "
    "beat bsdqn under random and adversarial tests).",
    "(c) The risk terms improve robustness (bsdqnrandriskaverse > bsdqnrand, bsdqnadvriskaverse > bsdqnadv "
    "under random and adversarial tests).",
    "(d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack (it beats each other config).",
)


def summarize_claims(rows: Iterable[Mapping[str, Any]], *, window: int = WINDOW, level: float = stats.LEVEL,
                     alpha: float = ALPHA, min_seeds: int = MIN_SEEDS) -> list[dict[str, Any]]:
    """Judge the paper's four claims by the rule of the module docstring, on curve rows.

    Args:
      rows: curve rows of the six configurations (other rows, e.g. the scripted reference, are ignored).
      window: snapshots averaged per seed (the last ``window``).
      level: coverage of the t intervals (the rule's step 3) and of the bootstrap intervals.
      alpha: family-wise level of each claim's Holm correction.
      min_seeds: the fewest shared seeds for a verdict other than inconclusive.

    Returns:
      Four dicts ``{"claim", "verdict" (holds | does not hold | inconclusive), "holds" (True | False |
      None), "evidence" (text), "comparisons", "missing", "n" (fewest shared seeds), "alpha",
      "min_seeds", "deciding" (the comparison that decided: furthest below 0 for "does not hold", else
      the largest Holm p), "interval" / "bootstrap" (its t / bootstrap Interval), "seeds_for_power"
      (seeds for 80% power that all comparisons clear), "power_test"}``; each comparison is
      ``{"better", "better_condition", "worse", "worse_condition", "a", "b" (seed means), "verdict"}``
      plus :func:`compare_family`'s numbers.
    """
    values = claim_values(rows, window)
    return [_claim(text, values, comps, alpha=alpha, level=level, min_seeds=min_seeds)
            for text, comps in zip(CLAIM_TEXTS, claim_comparisons(values))]


__all__ = ["ALPHA", "CLAIM_TEXTS", "FAILS", "HOLDS", "INCONCLUSIVE", "MIN_SEEDS", "POWER_TEST", "claim_comparisons",
           "claim_values", "decide", "fmt_p", "summarize_claims", "compare_family"]
