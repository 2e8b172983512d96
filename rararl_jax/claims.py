"""The paper's four robustness claims, each marked holds / does not hold / inconclusive from intervals.

The statistic is each seed's catastrophe reward per episode (higher is
better) averaged over the last ``window`` (3) snapshots, from curve rows (see
:mod:`rararl_jax.rows`). Configurations share seeds and every model drives
the same evaluation episodes, so a comparison "A beats B" is the per-seed
difference ``d_s = A_s - B_s`` over the seeds both have, with its 95% paired
bootstrap interval (:func:`rararl_jax.stats.paired_difference`). A seed is one
replicate of the whole experiment, so a claim made of several comparisons
averages them per seed first (one pooled ``d_s``) and bootstraps that.

Verdict of an interval [lo, hi] of a difference claimed to be positive:

* **holds**: lo > 0 (the improvement is there in the interval's every resample);
* **does not hold**: hi <= 0 (no improvement in any resample: A is worse, or
  exactly as good, e.g. both never crash);
* **inconclusive**: otherwise, or with fewer than ``MIN_SEEDS`` (5) shared
  seeds (a percentile bootstrap over 2-4 values covers far less than its
  nominal 95%), or when a configuration the claim needs is missing.

Claims (a)-(c) are judged on their pooled difference; (d), "best of all",
holds only if each of its comparisons holds and does not hold if any does not.

  (a) adversarial perturbation is stronger than random: random - adversarial,
      over the six configurations;
  (b) training with perturbation improves robustness: bsdqnrand, bsdqnadv and
      their risk-averse variants minus bsdqn, under random and adversarial tests;
  (c) the risk terms improve robustness: bsdqnrandriskaverse - bsdqnrand and
      bsdqnadvriskaverse - bsdqnadv, under random and adversarial tests;
  (d) bsdqnadvriskaverse has the best catastrophe reward under adversarial
      attack: bsdqnadvriskaverse minus each other configuration.
"""

from __future__ import annotations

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

# A comparison: (better, better's condition, worse, worse's condition), claimed better > worse.
Comparison = tuple[str, str, str, str]


def verdict(diff: stats.Interval | None, min_seeds: int = MIN_SEEDS) -> str:
    """holds / does not hold / inconclusive for an interval of a difference claimed positive."""
    if diff is None or diff.n < max(2, min_seeds):
        return INCONCLUSIVE
    if diff.lo > 0.0:
        return HOLDS
    if diff.hi <= 0.0:
        return FAILS
    return INCONCLUSIVE


def _compare(values: Mapping[str, Mapping[str, Mapping[int, float]]], comp: Comparison,
             level: float, min_seeds: int) -> dict[str, Any] | None:
    """One comparison's numbers and verdict, or None when a side is missing."""
    better, cond_b, worse, cond_w = comp
    a, b = values.get(cond_b, {}).get(better), values.get(cond_w, {}).get(worse)
    if not a or not b:
        return None
    diff = stats.paired_difference(a, b, level)
    shared = sorted(set(a) & set(b))
    v = verdict(diff, min_seeds)
    return {"better": better, "better_condition": cond_b, "worse": worse, "worse_condition": cond_w,
            "a": float(np.mean(list(a.values()))), "b": float(np.mean(list(b.values()))),
            "diff": diff, "verdict": v,
            "seeds_needed": stats.seeds_needed([a[k] - b[k] for k in shared], level) if v == INCONCLUSIVE else None}


def _fmt(c: Mapping[str, Any]) -> str:
    d = c["diff"]
    if d is None:
        return (f"{c['better']} ({c['better_condition']}) vs {c['worse']} ({c['worse_condition']}): "
                "no shared seeds")
    rng = f" [{d.lo:+.2f}, {d.hi:+.2f}]" if d.n >= 2 else " (one seed, no interval)"
    return (f"{c['better']} ({c['better_condition']}) {c['a']:.2f} vs {c['worse']} ({c['worse_condition']}) "
            f"{c['b']:.2f}: difference {d.mean:+.2f}{rng}, {c['verdict']}"
            + (_power(c["seeds_needed"]) if c["verdict"] == INCONCLUSIVE and d.n >= 2 else ""))


def _power(needed: int | None) -> str:
    """The power estimate of an inconclusive difference, as evidence text."""
    if needed is None:
        return f" (more than {stats.MAX_SEEDS_NEEDED} seeds would be needed to decide it)"
    return f" (about {needed} seeds would decide it at this effect and spread)"


def _pooled(values, comparisons: Sequence[Comparison], level: float,
            min_seeds: int) -> tuple[stats.Interval | None, list, list, list]:
    """(interval of the per-seed mean difference over the available comparisons, their results, missing,
    the per-seed differences)."""
    done, missing = [], []
    for comp in comparisons:
        r = _compare(values, comp, level, min_seeds)
        if r is None:
            missing.append(f"{comp[0]}/{comp[1]} or {comp[2]}/{comp[3]}")
        else:
            done.append(r)
    if not done:
        return None, done, missing, []
    per_side = [(values[c["better_condition"]][c["better"]], values[c["worse_condition"]][c["worse"]])
                for c in done]
    shared = sorted(set.intersection(*(set(a) & set(b) for a, b in per_side)))
    if not shared:
        return None, done, missing, []
    d = [float(np.mean([a[s] - b[s] for a, b in per_side])) for s in shared]
    return stats.bootstrap_interval(d, level), done, missing, d


def _claim(text: str, values, comparisons: Sequence[Comparison], level: float, min_seeds: int, *,
           every: bool = False) -> dict[str, Any]:
    pooled, done, missing, per_seed = _pooled(values, comparisons, level, min_seeds)
    if missing and every:
        v = INCONCLUSIVE if not any(c["verdict"] == FAILS for c in done) else FAILS
    elif every:
        verdicts = {c["verdict"] for c in done}
        v = FAILS if FAILS in verdicts else HOLDS if verdicts == {HOLDS} else INCONCLUSIVE
    else:
        v = verdict(pooled, min_seeds) if not missing else INCONCLUSIVE
    if v != INCONCLUSIVE:
        needed = None
    elif every:  # every comparison must hold: the one that needs the most seeds decides
        counts = [c["seeds_needed"] for c in done if c["verdict"] == INCONCLUSIVE]
        needed = None if not counts or None in counts else max(counts)
    else:
        needed = stats.seeds_needed(per_seed, level) if pooled is not None else None
    parts = []
    if pooled is not None and not every:
        rng = f" [{pooled.lo:+.2f}, {pooled.hi:+.2f}]" if pooled.n >= 2 else " (one seed, no interval)"
        few = f" (fewer than {min_seeds} seeds: inconclusive)" if pooled.n < min_seeds else ""
        parts.append(f"mean difference over {len(done)} comparisons {pooled.mean:+.2f}{rng}, "
                     f"{pooled.n} seeds{few}" + (_power(needed) if v == INCONCLUSIVE and pooled.n >= 2 else ""))
    parts += [_fmt(c) for c in done] or ["needed configs missing"]
    if missing:
        parts.append("missing: " + ", ".join(missing))
    return {"claim": text, "verdict": v, "holds": {HOLDS: True, FAILS: False}.get(v),
            "evidence": "; ".join(parts), "difference": None if every else pooled, "comparisons": done,
            "seeds_needed": needed}


def claim_values(rows: Iterable[Mapping[str, Any]], window: int = WINDOW) -> dict[str, dict[str, dict[int, float]]]:
    """``[condition][config][seed]`` -> the seed's catastrophe reward averaged over the last ``window`` snapshots."""
    rows = list(rows)
    conditions = dict.fromkeys(r["condition"] for r in rows)
    return {c: window_values(rows, "catastrophe", c, window) for c in conditions}


def summarize_claims(rows: Iterable[Mapping[str, Any]], *, window: int = WINDOW, level: float = stats.LEVEL,
                     min_seeds: int = MIN_SEEDS) -> list[dict[str, Any]]:
    """Check the paper's four claims (see the module docstring) on curve rows.

    Args:
      rows: curve rows of the six configurations (other rows, e.g. the
        scripted reference, are ignored).
      window: snapshots averaged per seed (the last ``window``).
      level: interval coverage.
      min_seeds: the fewest shared seeds for a verdict other than inconclusive.

    Returns:
      Four dicts ``{"claim", "verdict" (holds | does not hold | inconclusive),
      "holds" (True | False | None), "evidence" (the numbers), "difference"
      (the pooled Interval, or None), "comparisons" (each comparison's means,
      difference Interval, verdict and seeds_needed), "seeds_needed" (for an
      inconclusive claim, :func:`rararl_jax.stats.seeds_needed` of its per-seed
      differences: the seeds its interval would need to exclude 0 at the observed
      effect and spread; None when decided, or when no number of seeds up to
      ``stats.MAX_SEEDS_NEEDED`` would do)}``.
    """
    values = claim_values(rows, window)
    learned = [c for c in CONFIG_ORDER if any(c in by_cfg for by_cfg in values.values())]
    comps_a = [(cfg, "random", cfg, "adversarial") for cfg in learned]
    comps_b = [(cfg, cond, "bsdqn", cond) for cond in ("random", "adversarial") for cfg in PERTURB_TRAINED]
    comps_c = [(risk, cond, plain, cond) for risk, plain in RISK_PAIRS for cond in ("random", "adversarial")]
    comps_d = [(METHOD, "adversarial", cfg, "adversarial") for cfg in CONFIG_ORDER if cfg != METHOD]
    return [
        _claim("(a) Adversarial perturbation is stronger than random perturbation (catastrophe reward "
               "under random minus under adversarial, over the six configs).", values, comps_a, level, min_seeds),
        _claim("(b) Training with perturbation improves robustness (bsdqnrand, bsdqnadv and their "
               "risk-averse variants beat bsdqn under random and adversarial tests).", values, comps_b, level, min_seeds),
        _claim("(c) The risk terms improve robustness (bsdqnrandriskaverse > bsdqnrand, bsdqnadvriskaverse "
               "> bsdqnadv under random and adversarial tests).", values, comps_c, level, min_seeds),
        _claim("(d) bsdqnadvriskaverse has the best catastrophe reward under adversarial attack "
               "(it beats each other config).", values, comps_d, level, min_seeds, every=True),
    ]


__all__ = ["FAILS", "HOLDS", "INCONCLUSIVE", "claim_values", "summarize_claims", "verdict"]
