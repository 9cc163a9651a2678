"""Statistics of Table I: Wilson score intervals for rates and Fisher's exact test for 2x2 tables.

Pure Python (no scipy at run time), so the report can be made anywhere the trial JSONs are; the tests
check both against scipy and against published values.

Why these two: with 10-50 trials per cell and rates near 0 or 1 (the paper's 0 %, 90 %, 100 %), the
normal-approximation ("Wald") interval collapses to zero width or leaves [0, 1]; the Wilson interval
keeps its coverage near the nominal 95 % there (Newcombe 1998). Fisher's test conditions on the
margins and is exact for small counts, where the chi-squared approximation is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

Z_95 = NormalDist().inv_cdf(0.975)  # 1.959964...: two-sided 95 %


@dataclass(frozen=True)
class Rate:
    """k of n trials, with its Wilson score interval."""

    k: int
    n: int
    low: float
    high: float

    @property
    def value(self) -> float:
        return self.k / self.n if self.n else math.nan


def wilson_interval(k: int, n: int, z: float = Z_95) -> Rate:
    """The Wilson score interval for k successes in n Bernoulli trials.

    The set of p0 that a two-sided score test at level z does not reject:
    |k/n - p0| <= z sqrt(p0 (1 - p0) / n), solved in closed form. n = 0 gives (nan, nan).
    """
    if not (isinstance(k, int) and isinstance(n, int)) or n < 0 or not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs integers 0 <= k <= n, got k={k!r}, n={n!r}")
    if n == 0:
        return Rate(k, n, math.nan, math.nan)
    p = k / n
    z2 = z * z
    denominator = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    # At k = 0 and k = n the closed form gives the bounds 0 and 1 up to rounding; make them exact.
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return Rate(k, n, low, high)


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided p value of Fisher's exact test for the table [[a, b], [c, d]].

    Conditioning on the margins, the top-left count is hypergeometric; the p value is the total
    probability of all tables with that margin that are no more likely than the observed one (the
    definition scipy.stats.fisher_exact uses). Probabilities are compared as exact integers
    (binomial coefficients over the same denominator), so ties are exact, not within a tolerance.
    """
    for name, value in zip("abcd", (a, b, c, d), strict=True):
        if not isinstance(value, int) or value < 0:
            raise ValueError(f"fisher_exact needs non-negative integer counts, got {name}={value!r}")
    row1, row2, col1 = a + b, c + d, a + c
    total = row1 + row2
    if total == 0 or row1 == 0 or row2 == 0 or col1 == 0 or col1 == total:
        return 1.0  # a margin is empty: every table with these margins is the observed one

    def weight(x: int) -> int:  # C(row1, x) C(row2, col1 - x), proportional to P(top-left = x)
        return math.comb(row1, x) * math.comb(row2, col1 - x)

    observed = weight(a)
    support = range(max(0, col1 - row2), min(row1, col1) + 1)
    tail = sum(w for w in map(weight, support) if w <= observed)
    return min(1.0, tail / math.comb(total, col1))


def compare_rates(x: Rate, y: Rate) -> float:
    """Fisher's two-sided p for "x and y are the same rate": x.k of x.n against y.k of y.n."""
    return fisher_exact(x.k, x.n - x.k, y.k, y.n - y.k)
