"""Bootstrap intervals over seeds: against intervals worked by hand and an independent NumPy reference."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rararl_jax import stats


def _reference(values, level):
    """Independent: every ordered resample by itertools, NumPy's inverted-CDF quantiles of their means."""
    x = np.asarray(values, np.float64)
    means = np.array([np.mean(r) for r in itertools.product(x, repeat=len(x))])
    tail = (1 - level) / 2
    return np.quantile(means, [tail, 1 - tail], method="inverted_cdf")


def test_two_values_give_their_range():
    # Resample means of (a, b): a, (a+b)/2, (a+b)/2, b, each 1/4: the 2.5% and 97.5% points are a and b.
    iv = stats.bootstrap_interval([-1.0, 3.0])
    assert iv == stats.Interval(1.0, -1.0, 3.0, 2)


def test_three_values_worked_by_hand():
    # (0, 0, 3): the number k of 3s in a resample is Binomial(3, 1/3): P = 8, 12, 6, 1 (/27) for
    # means 0, 1, 2, 3; CDF 0.296, 0.741, 0.963, 1.
    assert stats.bootstrap_interval([0.0, 0.0, 3.0]) == stats.Interval(1.0, 0.0, 3.0, 3)  # 97.5% > 0.963
    assert stats.bootstrap_interval([0.0, 0.0, 3.0], 0.90)[1:3] == (0.0, 2.0)  # 95% <= 0.963
    # 40%: the 30% point is past 0.296 (so 1), the 70% point within 0.741 (so 1).
    assert stats.bootstrap_interval([0.0, 0.0, 3.0], 0.40)[1:3] == (1.0, 1.0)


def test_one_value_is_a_point():
    assert stats.bootstrap_interval([2.5]) == stats.Interval(2.5, 2.5, 2.5, 1)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
@pytest.mark.parametrize("level", [0.95, 0.8])
def test_exact_bootstrap_matches_an_independent_reference(n, level):
    x = np.random.default_rng(n).normal(size=n).round(3)
    iv = stats.bootstrap_interval(x, level)
    np.testing.assert_allclose([iv.lo, iv.hi], _reference(x, level), rtol=0, atol=1e-12)
    assert iv.mean == pytest.approx(x.mean()) and iv.n == n
    assert iv.lo <= iv.mean <= iv.hi


def test_monte_carlo_bootstrap_approaches_the_exact_one(monkeypatch):
    x = np.array([-2.5, 0.0, 0.0, -5.0, 0.0, -7.5])
    exact = stats.bootstrap_interval(x)
    monkeypatch.setattr(stats, "EXACT_MAX_N", 0)
    mc = stats.bootstrap_interval(x, resamples=100_000)
    assert (mc.lo, mc.hi) == (exact.lo, exact.hi)  # resample means lie on a 2.5/6 grid
    assert stats.bootstrap_interval(x, resamples=100_000) == mc  # fixed seed: deterministic


def test_many_values_approach_the_normal_interval():
    x = np.random.default_rng(1).normal(size=400)
    iv = stats.bootstrap_interval(x)
    half = 1.96 * x.std() / np.sqrt(x.size)
    assert iv.lo == pytest.approx(x.mean() - half, abs=0.02)
    assert iv.hi == pytest.approx(x.mean() + half, abs=0.02)


def test_paired_difference_uses_the_shared_seeds():
    a = {0: 1.0, 1: 3.0, 5: 100.0}
    b = {0: 0.0, 1: 0.0, 2: -50.0}
    iv = stats.paired_difference(a, b)
    assert iv == stats.Interval(2.0, 1.0, 3.0, 2)  # differences 1 and 3 (seeds 0 and 1)
    assert stats.paired_difference({0: 1.0}, {1: 1.0}) is None
    # Pairing removes what seeds share: a constant offset has a point interval.
    base = {s: float(v) for s, v in enumerate(np.random.default_rng(0).normal(size=5))}
    shifted = {s: v + 0.5 for s, v in base.items()}
    iv = stats.paired_difference(shifted, base)
    assert iv.lo == pytest.approx(0.5) and iv.hi == pytest.approx(0.5)
    assert iv.excludes_zero()


def test_bad_input():
    with pytest.raises(ValueError, match="no values"):
        stats.bootstrap_interval([])
    with pytest.raises(ValueError, match="level"):
        stats.bootstrap_interval([1.0, 2.0], 1.5)


def test_seeds_needed_is_the_first_n_whose_t_interval_excludes_zero():
    from scipy.stats import t

    rng = np.random.default_rng(0)
    x = rng.normal(size=7)
    x = (x - x.mean()) / x.std(ddof=1) * 2.0 + 1.0  # mean 1, sample sd 2 exactly
    n = stats.seeds_needed(x)
    half = lambda k: t.ppf(0.975, k - 1) * 2.0 / np.sqrt(k)  # noqa: E731
    assert n == 18 and half(18) < 1.0 <= half(17)
    assert stats.seeds_needed(-x) == 18  # the sign does not matter
    assert stats.seeds_needed(x * 0.5 + 0.5) < n  # a larger effect for its spread needs fewer
    assert stats.seeds_needed([1.0, 1.0]) == 2 and stats.seeds_needed([3.0]) is None
    assert stats.seeds_needed([-1.0, 1.0]) is None  # no effect: no number of seeds decides it
    assert stats.seeds_needed([1.0, -1.0, 1.002, -1.0]) is None  # beyond MAX_SEEDS_NEEDED
    # Where it says 18 seeds, 18 values with this mean and spread give a bootstrap interval that excludes 0
    y = rng.normal(size=18)
    y = (y - y.mean()) / y.std(ddof=1) * 2.0 + 1.0
    assert stats.bootstrap_interval(y).lo > 0


def test_spearman_and_its_exact_p():
    assert stats.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert stats.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert list(stats.average_ranks([5.0, 1.0, 5.0, 2.0])) == [3.5, 1.0, 3.5, 2.0]
    assert math.isnan(stats.spearman([1, 2, 3], [7, 7, 7]))
    assert stats.spearman_p(range(6), range(6)) == pytest.approx(1 / 720)
    assert stats.spearman_p(range(6), range(6)[::-1]) == pytest.approx(1.0)
    assert 0.3 < stats.spearman_p([1, 2, 3, 4, 5, 6], [2, 1, 4, 3, 6, 5][::-1]) < 1.0


# --------------------------------------------------------------------------- t, Holm, power (issue 29)


def _with(mean, sd, n, seed=0):
    """n values with exactly this sample mean and sample sd (ddof 1)."""
    x = np.random.default_rng(seed).normal(size=n)
    return (x - x.mean()) / x.std(ddof=1) * sd + mean


def test_t_interval_and_its_p_agree_at_the_boundary():
    from scipy.stats import t

    n, sd = 8, 1.5
    edge = t.ppf(0.975, n - 1) * sd / math.sqrt(n)  # the mean at which the 95% t interval touches 0
    at = stats.t_interval(_with(edge, sd, n))
    assert at.lo == pytest.approx(0.0, abs=1e-12) and stats.t_pvalue(_with(edge, sd, n)) == pytest.approx(0.05)
    inside, outside = _with(edge * 0.5, sd, n), _with(edge * 2.0, sd, n)
    assert stats.t_interval(inside).lo < 0 < stats.t_interval(inside).hi and stats.t_pvalue(inside) > 0.05
    assert stats.t_interval(outside).lo > 0 and stats.t_pvalue(outside) < 0.05
    assert stats.t_pvalue(-outside) == pytest.approx(stats.t_pvalue(outside))  # two-sided
    assert stats.t_pvalue([1.0]) == 1.0 and stats.t_pvalue([0.0, 0.0]) == 1.0 and stats.t_pvalue([2.0, 2.0]) == 0.0


def test_holm_worked_by_hand():
    # sorted: d 0.005 x4 = 0.02; a 0.01 x3 = 0.03; c 0.03 x2 = 0.06; b 0.04 x1 = 0.04 -> max(0.06, 0.04)
    got = stats.holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.005})
    assert got == pytest.approx({"a": 0.03, "b": 0.06, "c": 0.06, "d": 0.02})
    assert stats.holm({"x": 0.3}) == {"x": 0.3} and stats.holm({}) == {}
    assert stats.holm({"a": 0.6, "b": 0.5}) == pytest.approx({"a": 1.0, "b": 1.0})  # capped at 1
    from rararl_jax import lambda_report

    assert lambda_report.holm is stats.holm  # one implementation


def test_power_of_the_t_test_against_known_values_and_scipy():
    from scipy import stats as sps

    # Textbook values (e.g. G*Power, one-sample t, two-tailed, alpha 0.05): d = 1 needs 10 (power 0.803),
    # d = 0.5 needs 34 (power 0.808).
    assert stats.seeds_for_power(1.0, 1.0) == 10 and stats.t_power(10, 1.0, 1.0) == pytest.approx(0.8031, abs=1e-4)
    assert stats.t_power(9, 1.0, 1.0) < 0.8
    assert stats.seeds_for_power(0.5, 1.0) == 34 and stats.seeds_for_power(1.0, 2.0) == 34  # only d = effect/sd
    assert stats.seeds_for_power(-0.5, 1.0) == 34  # two-sided
    # Independently: the power is the rejection rate of simulated t tests
    rng = np.random.default_rng(1)
    sims = rng.normal(0.7, 1.3, size=(20_000, 12))
    rate = np.mean(sps.ttest_1samp(sims, 0.0, axis=1).pvalue < 0.05)
    assert stats.t_power(12, 0.7, 1.3) == pytest.approx(rate, abs=0.01)
    # the normal approximation ((z_.975 + z_.8) sd / effect)^2 is the lower bound the t test exceeds
    z = (sps.norm.ppf(0.975) + sps.norm.ppf(0.8)) ** 2 / 0.5 ** 2
    assert math.ceil(z) == 32 < stats.seeds_for_power(0.5, 1.0)
    # a stricter level (Holm's first step over 4 comparisons) needs more
    assert stats.seeds_for_power(1.0, 1.0, alpha=0.05 / 4) > 10
    assert stats.seeds_for_power(0.0, 1.0) is None and stats.seeds_for_power(0.01, 1.0) is None
    assert stats.seeds_for_power(1.0, 0.0) == 2 and stats.t_power(5, 1.0, 0.0) == 1.0


def test_power_that_every_test_rejects_is_bounded_below_by_bonferroni():
    one = stats.t_power(10, 1.0, 1.0)
    assert stats.all_power(10, [(1.0, 1.0)]) == pytest.approx(one)
    assert stats.all_power(10, [(1.0, 1.0)] * 2) == pytest.approx(1 - 2 * (1 - one))
    assert stats.all_power(10, [(1.0, 1.0)] * 8) == 0.0  # clipped
    n = stats.seeds_for_all([(1.0, 1.0), (2.0, 1.0)])
    assert stats.all_power(n, [(1.0, 1.0), (2.0, 1.0)]) >= 0.8 > stats.all_power(n - 1, [(1.0, 1.0), (2.0, 1.0)])
    assert stats.seeds_for_all([(1.0, 1.0), (0.0, 1.0)]) is None and stats.seeds_for_all([]) is None
