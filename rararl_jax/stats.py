"""Bootstrap intervals over seeds, for the powered tables and the claims (DESIGN.md Sec. 6).

Pure NumPy. The unit of resampling is a seed (a trained model): its value is
already a mean over the evaluation episodes, so the interval says how much a
number would move with other training seeds, which is what a comparison of
configurations needs.

* :func:`bootstrap_interval`: the percentile bootstrap interval of a mean.
  With few values (``n <= EXACT_MAX_N``, e.g. the 5 seeds of a reproduction)
  the bootstrap distribution is enumerated exactly (all ``n**n`` equally
  likely resamples), so the interval is a deterministic function of the
  values; with more, ``resamples`` Monte-Carlo resamples from a fixed seed.
  The bounds are the ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles of
  that distribution, inverted-CDF definition (the smallest resample mean whose
  cumulative probability reaches the quantile), so they are always resample
  means: with two values ``a < b`` the 95% interval is ``[a, b]``.
* :func:`paired_difference`: the interval of the mean per-seed difference of
  two configurations over the seeds they share (a paired bootstrap: seed
  ``s`` of one is compared with seed ``s`` of the other, on the same
  evaluation episodes).
* :func:`t_interval`, :func:`paired_t`: Student-t intervals of a mean and of a paired
  per-seed difference (the primary intervals of the claims and the powered table);
  :func:`t_pvalue` the two-sided p of the same one-sample t test.
* :func:`holm`: Holm's step-down adjusted p-values, within a claim made of several comparisons.
* :func:`t_power`, :func:`seeds_for_power`, :func:`all_power`, :func:`seeds_for_all`: the power of
  the two-sided one-sample t test from the **non-central t** distribution (exact for normally
  distributed per-seed differences, no normal approximation), and the seeds it needs for a power;
  :func:`t_pvalue_greater`, :func:`t_power_greater`, :func:`seeds_for_all_greater` the same for the
  one-sided test the claims use.
* :func:`seeds_needed`: the older estimate, the n at which a t interval would just exclude 0 at the
  observed effect (about 50% power); kept for its callers, the claims use :func:`seeds_for_all_greater`.
* Ranks: :func:`average_ranks`, Spearman's rho (:func:`spearman`) and its exact
  one-sided permutation p (:func:`spearman_p`), which the comparison with the
  paper's Table 1 orders the configurations by (:mod:`rararl_jax.paper_table`).
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

EXACT_MAX_N = 6  # 6**6 = 46,656 resamples of 6 values: cheap to enumerate
RESAMPLES = 20_000
LEVEL = 0.95
SEED = 0
EXACT_PERMUTATIONS_MAX_N = 8  # 8! = 40,320 orderings: enumerated; more: PERMUTATIONS random ones
PERMUTATIONS = 20_000


class Interval(NamedTuple):
    """A mean and its bootstrap interval.

    Attributes:
      mean: the mean of the values.
      lo, hi: the interval's bounds (``lo == hi == mean`` for a single value).
      n: how many values (seeds).
    """

    mean: float
    lo: float
    hi: float
    n: int

    def excludes_zero(self) -> bool:
        """Whether the whole interval lies on one side of 0 (strictly)."""
        return self.lo > 0.0 or self.hi < 0.0


def _quantile_inverted_cdf(sorted_values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The smallest value whose cumulative weight reaches ``q`` (weights sum to 1)."""
    cdf = np.cumsum(weights)
    i = int(np.searchsorted(cdf, q - 1e-12, side="left"))
    return float(sorted_values[min(i, len(sorted_values) - 1)])


def bootstrap_means(values: Sequence[float], *, resamples: int = RESAMPLES,
                    seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """The bootstrap distribution of the mean of ``values``: (sorted resample means, their probabilities).

    Exact (every one of the ``n**n`` ordered resamples, probability ``n**-n``
    each) when ``n <= EXACT_MAX_N``, else ``resamples`` draws with replacement
    from ``numpy.random.default_rng(seed)`` (probability ``1/resamples`` each).
    """
    x = np.asarray(values, np.float64).reshape(-1)
    n = x.size
    if n == 0:
        raise ValueError("bootstrap of no values")
    if n <= EXACT_MAX_N:
        idx = np.indices((n,) * n).reshape(n, -1).T  # [n**n, n]: every ordered resample
    else:
        idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    means = np.sort(x[idx].mean(axis=1))
    return means, np.full(means.shape, 1.0 / means.size)


def bootstrap_interval(values: Sequence[float], level: float = LEVEL, *, resamples: int = RESAMPLES,
                       seed: int = SEED) -> Interval:
    """Percentile bootstrap interval of the mean of ``values`` (see the module docstring).

    Args:
      values: one value per unit (seed), [n], n >= 1.
      level: coverage, e.g. 0.95.
      resamples, seed: the Monte-Carlo resampling used when ``n > EXACT_MAX_N``.

    Returns:
      :class:`Interval`; a single value gives the degenerate ``[v, v]``.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    x = np.asarray(values, np.float64).reshape(-1)
    means, weights = bootstrap_means(x, resamples=resamples, seed=seed)
    tail = (1.0 - level) / 2.0
    return Interval(float(x.mean()), _quantile_inverted_cdf(means, weights, tail),
                    _quantile_inverted_cdf(means, weights, 1.0 - tail), int(x.size))


def paired_difference(a: Mapping[int, float], b: Mapping[int, float], level: float = LEVEL) -> Interval | None:
    """Interval of the mean of ``a[s] - b[s]`` over the seeds ``s`` both have (paired bootstrap).

    Args:
      a, b: seed -> value (e.g. a configuration's per-seed catastrophe reward).
      level: coverage.

    Returns:
      :class:`Interval` of the mean difference, or None when no seed is shared.
    """
    shared = sorted(set(a) & set(b))
    if not shared:
        return None
    return bootstrap_interval([a[s] - b[s] for s in shared], level)


MAX_SEEDS_NEEDED = 1000  # a power estimate beyond this is reported as "more than 1000"


def seeds_needed(values: Sequence[float], level: float = LEVEL, max_seeds: int = MAX_SEEDS_NEEDED) -> int | None:
    """How many seeds the interval of the mean would need to exclude 0, if the observed mean and spread held.

    The smallest n >= 2 with ``t_{(1 + level) / 2, n - 1} * sd / sqrt(n) < |mean|``: Student's t
    interval of a mean of n values with the observed mean and sample standard deviation (ddof 1) of
    ``values`` (e.g. per-seed paired differences). A normal-theory estimate beside the bootstrap
    intervals the verdicts use, which it matches for n of about 5 and more (docs/evaluation.md).

    Returns:
      n, or None: fewer than two values, a zero mean, or more than ``max_seeds`` needed.
    """
    v = np.asarray(values, np.float64)
    if v.size < 2 or v.mean() == 0.0:
        return None
    mean, sd = abs(float(v.mean())), float(v.std(ddof=1))
    if sd == 0.0:
        return 2
    from scipy.stats import t  # scipy is a dependency (the renderer's KD-tree); imported where used

    n = np.arange(2, max_seeds + 1)
    ok = np.flatnonzero(t.ppf((1.0 + level) / 2.0, n - 1) * sd / np.sqrt(n) < mean)
    return int(n[ok[0]]) if ok.size else None


# --------------------------------------------------------------------------- ranks


def average_ranks(values: Iterable[float]) -> np.ndarray:
    """Ranks 1..n of ``values`` (1 = the lowest), ties sharing the mean of their ranks."""
    x = np.asarray(list(values), np.float64)
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size, np.float64)
    ranks[order] = np.arange(1, x.size + 1)
    for v in np.unique(x):
        tied = x == v
        ranks[tied] = ranks[tied].mean()
    return ranks


def spearman(a: Iterable[float], b: Iterable[float]) -> float:
    """Spearman's rank correlation of two equally long sequences (average ranks for ties); NaN if either is constant."""
    ra, rb = average_ranks(a), average_ranks(b)
    if ra.size != rb.size:
        raise ValueError(f"spearman of sequences of lengths {ra.size} and {rb.size}")
    da, db = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((da ** 2).sum() * (db ** 2).sum()))
    return float((da * db).sum() / den) if den > 0 else math.nan


def spearman_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Exact one-sided permutation p-value of Spearman's rho: P(rho(a, permuted b) >= rho(a, b)).

    Every ordering of ``b`` is enumerated for ``n <= EXACT_PERMUTATIONS_MAX_N``
    (6 configs: 720), else ``PERMUTATIONS`` random ones from a fixed seed.
    NaN where rho is (a constant sequence).
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rho = spearman(a, b)
    if not math.isfinite(rho):
        return math.nan
    if a.size <= EXACT_PERMUTATIONS_MAX_N:
        perms = np.array(list(itertools.permutations(range(a.size))))
    else:
        rng = np.random.default_rng(0)
        perms = np.array([rng.permutation(a.size) for _ in range(PERMUTATIONS)])
    ra, rb = average_ranks(a), average_ranks(b)
    da = ra - ra.mean()
    db = rb[perms] - rb.mean()  # [P, n]
    rhos = (db * da).sum(axis=1) / math.sqrt(float((da ** 2).sum() * (db[0] ** 2).sum()))
    return float(np.mean(rhos >= rho - 1e-12))


__all__ = ["EXACT_MAX_N", "EXACT_PERMUTATIONS_MAX_N", "Interval", "LEVEL", "MAX_SEEDS_NEEDED", "PERMUTATIONS",
           "POWER", "all_power", "average_ranks", "bootstrap_interval", "bootstrap_means", "holm",
           "paired_difference", "paired_t", "seeds_for_all", "seeds_for_power", "seeds_needed", "spearman",
           "spearman_p", "t_interval", "t_power", "t_power_greater", "t_pvalue", "t_pvalue_greater",
           "seeds_for_all_greater"]


def t_interval(values: Sequence[float], level: float = LEVEL) -> Interval:
    """The Student-t interval of a mean: ``mean -+ t_{(1+level)/2, n-1} sd / sqrt(n)`` (sd with n - 1).

    Assumes the values (seeds) are independent draws of a roughly normal quantity; with one
    value, ``lo == hi == mean``. NaN values are left out.
    """
    from scipy import stats as sps

    x = np.asarray([v for v in values if not math.isnan(v)], np.float64)
    if x.size == 0:
        raise ValueError("t_interval of no values")
    mean = float(x.mean())
    if x.size == 1:
        return Interval(mean, mean, mean, 1)
    half = float(sps.t.ppf((1.0 + level) / 2.0, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return Interval(mean, mean - half, mean + half, int(x.size))


def paired_t(a: Mapping[int, float], b: Mapping[int, float], level: float = LEVEL) -> Interval | None:
    """:func:`t_interval` of ``a[s] - b[s]`` over the seeds ``s`` both have (finite in both); None if none."""
    shared = sorted(s for s in set(a) & set(b) if not (math.isnan(a[s]) or math.isnan(b[s])))
    if not shared:
        return None
    return t_interval([a[s] - b[s] for s in shared], level)


def t_pvalue(values: Sequence[float]) -> float:
    """Two-sided p of the one-sample t test of mean 0 (the test :func:`t_interval` inverts); NaNs left out.

    Fewer than two values: 1.0 (no evidence). Zero spread: 0.0 if the mean is not 0, else 1.0.
    """
    from scipy import stats as sps

    x = np.asarray([v for v in values if not math.isnan(v)], np.float64)
    if x.size < 2:
        return 1.0
    if x.std(ddof=1) == 0.0:
        return 1.0 if x.mean() == 0.0 else 0.0
    return float(sps.ttest_1samp(x, 0.0).pvalue)


def holm(pvalues: Mapping[Any, float]) -> dict[Any, float]:
    """Holm's step-down adjusted p-values (family-wise error over the keys), ``{key: adjusted p}``.

    With the m p-values sorted ascending, the i-th (from 0) is adjusted to
    ``max_{j <= i} min(1, (m - j) p_(j))``; a comparison is significant at family-wise level alpha
    when its adjusted p is below alpha (Holm 1979). Ties keep the input order.
    """
    order = sorted(pvalues, key=lambda k: pvalues[k])
    m, out, running = len(order), {}, 0.0
    for i, k in enumerate(order):
        running = max(running, min(1.0, (m - i) * pvalues[k]))
        out[k] = running
    return out


POWER = 0.8  # the power a plan asks for


def t_power(n: int | np.ndarray, effect: float, sd: float, alpha: float = 1.0 - LEVEL) -> float | np.ndarray:
    """Power of the two-sided one-sample t test at level ``alpha`` with ``n`` values, true mean ``effect``.

    Non-central t: with ``df = n - 1`` and non-centrality ``nc = effect sqrt(n) / sd``, the power is
    ``P(T > t_c) + P(T < -t_c)``, T ~ nct(df, nc), ``t_c = t_{1 - alpha/2, df}``. ``sd == 0``: 1 where
    ``effect != 0`` (the test is then certain), else ``alpha``. ``n`` may be an array (n >= 2).
    """
    from scipy import stats as sps

    n_arr = np.asarray(n, np.float64)
    if sd == 0.0 or not math.isfinite(sd):
        out = np.full(n_arr.shape, 1.0 if effect != 0.0 and sd == 0.0 else alpha)
    else:
        df = n_arr - 1.0
        tc = sps.t.ppf(1.0 - alpha / 2.0, df)
        nc = effect * np.sqrt(n_arr) / sd
        out = sps.nct.sf(tc, df, nc) + sps.nct.cdf(-tc, df, nc)
    return float(out) if np.ndim(n) == 0 else out


def all_power(n: int, effects_sds: Sequence[tuple[float, float]], alpha: float = 1.0 - LEVEL) -> float:
    """A lower bound on the chance that **every** one of several t tests rejects (each at ``alpha``).

    Bonferroni: ``P(all reject) >= 1 - sum_i (1 - power_i)`` (clipped at 0), whatever the
    dependence between the tests; one test gives its own power. ``effects_sds``: ``(effect, sd)``
    per test.
    """
    miss = sum(1.0 - t_power(n, e, s, alpha) for e, s in effects_sds)
    return max(0.0, 1.0 - miss)


def seeds_for_all(effects_sds: Sequence[tuple[float, float]], power: float = POWER,
                  alpha: float = 1.0 - LEVEL, max_seeds: int = MAX_SEEDS_NEEDED, *,
                  power_of: Callable[..., Any] | None = None) -> int | None:
    """The smallest n >= 2 whose :func:`all_power` reaches ``power``; None if no n up to ``max_seeds`` does
    (or a test has effect 0, or a NaN effect or spread).

    ``power_of``: the one test's power ``(n, effect, sd, alpha)``, default the two-sided :func:`t_power`
    (:func:`seeds_for_all_greater` passes the one-sided :func:`t_power_greater`).
    """
    if not effects_sds or any(e == 0.0 or not (math.isfinite(e) and math.isfinite(s)) for e, s in effects_sds):
        return None
    power_of = power_of or t_power
    n = np.arange(2, max_seeds + 1)
    miss = sum(1.0 - np.atleast_1d(power_of(n, e, s, alpha)) for e, s in effects_sds)
    ok = np.flatnonzero(1.0 - miss >= power)
    return int(n[ok[0]]) if ok.size else None


def seeds_for_power(effect: float, sd: float, power: float = POWER, alpha: float = 1.0 - LEVEL,
                    max_seeds: int = MAX_SEEDS_NEEDED) -> int | None:
    """Seeds for ``power`` (default 80%) of the two-sided one-sample t test at ``alpha`` to detect a
    true mean ``effect`` with per-seed spread ``sd`` (non-central t, :func:`t_power`).

    The smallest n >= 2 with ``t_power(n, effect, sd, alpha) >= power``; None for ``effect == 0``
    or more than ``max_seeds``. (E.g. effect = sd, alpha = 0.05: 10 seeds, power 0.80.)
    """
    return seeds_for_all([(effect, sd)], power, alpha, max_seeds)


# --------------------------------------------------------------------------- one-sided: mean > 0


def t_pvalue_greater(values: Sequence[float]) -> float:
    """One-sided p of the one-sample t test of H0: mean <= 0 against mean > 0; NaNs left out.

    ``P(T_{n-1} >= t)`` with ``t = mean sqrt(n) / sd``. Fewer than two values: 1.0 (no evidence).
    Zero spread (``sd <= 1e-12 |mean|``, i.e. equal up to rounding): 0.0 if the mean is above 0, else 1.0.
    """
    from scipy import stats as sps

    x = np.asarray([v for v in values if not math.isnan(v)], np.float64)
    if x.size < 2:
        return 1.0
    if x.std(ddof=1) <= 1e-12 * abs(x.mean()):  # no spread (up to rounding)
        return 0.0 if x.mean() > 0.0 else 1.0
    return float(sps.ttest_1samp(x, 0.0, alternative="greater").pvalue)


def t_power_greater(n: int | np.ndarray, effect: float, sd: float,
                    alpha: float = 1.0 - LEVEL) -> float | np.ndarray:
    """Power of the one-sided one-sample t test (:func:`t_pvalue_greater`) at level ``alpha``.

    Non-central t: ``P(T > t_{1 - alpha, n - 1})``, T ~ nct(n - 1, effect sqrt(n) / sd). ``sd == 0``:
    1 where ``effect > 0``, else 0 (the test is then certain). ``n`` may be an array (n >= 2).
    """
    from scipy import stats as sps

    n_arr = np.asarray(n, np.float64)
    if sd == 0.0:
        out = np.full(n_arr.shape, 1.0 if effect > 0.0 else 0.0)
    else:
        df = n_arr - 1.0
        nc = np.clip(effect * np.sqrt(n_arr) / sd, -1e6, 1e6)  # nct is NaN for |nc| ~ 1e16 (sd ~ rounding)
        out = sps.nct.sf(sps.t.ppf(1.0 - alpha, df), df, nc)
    return float(out) if np.ndim(n) == 0 else out


def seeds_for_all_greater(effects_sds: Sequence[tuple[float, float]], power: float = POWER,
                          alpha: float = 1.0 - LEVEL, max_seeds: int = MAX_SEEDS_NEEDED) -> int | None:
    """The smallest n >= 2 at which every one of several one-sided t tests (each at ``alpha``) rejects
    with probability >= ``power``, by Bonferroni's bound ``1 - sum_i (1 - power_i)``
    (:func:`seeds_for_all` with :func:`t_power_greater`; one test: its own power).

    ``effects_sds``: ``(true mean, per-seed sd)`` per test. None if a mean is <= 0 or NaN, an sd is
    NaN, or no n up to ``max_seeds`` does.
    """
    if any(e <= 0.0 for e, _ in effects_sds):
        return None
    return seeds_for_all(effects_sds, power, alpha, max_seeds, power_of=t_power_greater)
