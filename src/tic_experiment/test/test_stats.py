"""Wilson intervals and Fisher's exact test against independent oracles: scipy, a root finder on the
score test, and published values."""

import math

import numpy as np
import pytest
from scipy import optimize, stats

from tic_experiment.stats import Z_95, compare_rates, fisher_exact, wilson_interval


def _score_test_bounds(k, n, z=Z_95):
    """The Wilson interval by its definition: the p0 where the score statistic equals z, found by
    root finding on either side of k/n (no closed form involved)."""
    p = k / n

    def excess(p0):
        return abs(p - p0) / math.sqrt(p0 * (1 - p0) / n) - z

    inside = min(max(p, 1e-15), 1 - 1e-15)  # the score statistic is 0 at p0 = p, -z below the root
    low = 0.0 if k == 0 else optimize.brentq(excess, 1e-13, inside, xtol=1e-14)
    high = 1.0 if k == n else optimize.brentq(excess, inside, 1 - 1e-13, xtol=1e-14)
    return low, high


@pytest.mark.parametrize("n", [1, 2, 5, 10, 11, 50, 263])
def test_wilson_matches_the_score_test_root(n):
    for k in range(n + 1):
        rate = wilson_interval(k, n)
        low, high = _score_test_bounds(k, n)
        assert rate.low == pytest.approx(low, abs=1e-9) and rate.high == pytest.approx(high, abs=1e-9), (k, n)
        assert rate.low <= k / n <= rate.high


def test_wilson_published_values():
    # Newcombe, "Two-sided confidence intervals for the single proportion", Stat. Med. 17 (1998),
    # Table II, method 3 (score interval without continuity correction), to 4 decimals.
    for k, n, low, high in [(81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605),
                            (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718)]:
        rate = wilson_interval(k, n)
        assert (round(rate.low, 4), round(rate.high, 4)) == (low, high)
    # The example: 5 of 10 is 24-76 %.
    rate = wilson_interval(5, 10)
    assert (round(rate.low, 2), round(rate.high, 2)) == (0.24, 0.76)


def test_wilson_bad_input_and_empty_cell():
    assert math.isnan(wilson_interval(0, 0).low)
    for k, n in [(3, 2), (-1, 5), (1.0, 2)]:
        with pytest.raises(ValueError, match="0 <= k <= n"):
            wilson_interval(k, n)


def test_fisher_matches_scipy_on_random_tables():
    rng = np.random.default_rng(7)
    tables = [[int(v) for v in rng.integers(0, 51, 4)] for _ in range(300)]
    tables += [[0, 0, 0, 5], [0, 10, 0, 10], [10, 0, 0, 10], [50, 0, 0, 50], [9, 1, 0, 10], [0, 0, 0, 0]]
    for a, b, c, d in tables:
        expected = stats.fisher_exact([[a, b], [c, d]], alternative="two-sided").pvalue
        assert fisher_exact(a, b, c, d) == pytest.approx(expected, rel=1e-9, abs=1e-300), (a, b, c, d)


def test_fisher_published_values():
    # Fisher's lady tasting tea (The Design of Experiments, 1935): 3 of 4 cups right, two-sided
    # p = 34/70 (the tables with 1 or 3 right and the extremes 0 and 4: (16 + 16 + 1 + 1) / 70).
    assert fisher_exact(3, 1, 1, 3) == pytest.approx(34 / 70, rel=1e-12)
    # The paper's Table I, TIC 9/10 learned against Visual RL 0/10, by hand: 9 successes in all,
    # P(x) = C(10, x) C(10, 9 - x) / C(20, 9); no more likely than x = 9 are x = 9 and x = 0, each
    # with weight C(10, 9) = 10, so p = 20 / C(20, 9) = 20 / 167960.
    assert compare_rates(wilson_interval(9, 10), wilson_interval(0, 10)) == pytest.approx(20 / 167960, rel=1e-12)


def test_fisher_bad_input():
    with pytest.raises(ValueError, match="non-negative integer counts, got c=-1"):
        fisher_exact(1, 2, -1, 3)
