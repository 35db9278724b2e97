"""The change bound on success as a test (ilgate.noninferiority): published values, an independent
brute-force computation, its size at the sizes a gate runs, and sizing whose power stays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import xlogy

from ilgate import noninferiority as ni


def test_tango_interval_matches_the_published_example():
    # Cavo et al. (2012), complete response before/after consolidation therapy: the paired table
    # [[59, 6], [16, 80]]; Fagerland, Lydersen & Laake, "Statistical Analysis of Contingency Tables"
    # (2017), ch. 8 (and the contingencytables R package's tests): estimate -0.0621, Tango
    # asymptotic score 95 % CI -0.1240 to -0.0054.
    low, high = ni.tango_interval(6, 16, 161)
    assert round(low, 4) == -0.1240 and round(high, 4) == -0.0054
    assert ni.tango_statistic(16, 6, 161, 0.0) == pytest.approx((16 - 6) / math.sqrt(22))  # McNemar's at 0


def _brute_force_p(b_obs: int, c_obs: int, n: int, delta0: float, points: int) -> float:
    """The exact unconditional p-value written out with loops (no numpy), on the same grid."""

    def z(b: int, c: int) -> float:
        a, bb, cc = 2 * n, -b - c + (2 * n - b + c) * delta0, -c * delta0 * (1 - delta0)
        q21 = (math.sqrt(max(bb * bb - 4 * a * cc, 0.0)) - bb) / (2 * a)
        var = n * (2 * q21 + delta0 * (1 - delta0))
        return (b - c - n * delta0) / math.sqrt(var) if var > 0 else 0.0

    z_obs = z(b_obs, c_obs)
    lo, hi = max(0.0, -delta0), (1 - delta0) / 2
    best = 0.0
    for i in range(points):
        q21 = lo + (hi - lo) * i / (points - 1)
        q12 = max(q21 + delta0, 0.0)
        rest = max(1 - q12 - q21, 0.0)
        total = 0.0
        for b in range(n + 1):
            for c in range(n + 1 - b):
                if z(b, c) >= z_obs - 1e-9:
                    coef = math.factorial(n) // (
                        math.factorial(b) * math.factorial(c) * math.factorial(n - b - c)
                    )
                    total += coef * float(np.exp(xlogy(b, q12) + xlogy(c, q21) + xlogy(n - b - c, rest)))
        best = max(best, total)
    return min(best, 1.0)


@pytest.mark.parametrize(
    "b,c,n,delta0", [(3, 1, 12, -0.1), (0, 0, 12, -0.2), (5, 5, 12, -0.05), (1, 4, 12, -0.3), (6, 0, 12, 0.0)]
)
def test_exact_p_value_equals_a_brute_force_computation(b, c, n, delta0):
    assert ni.p_value(b, c, n, delta0) == pytest.approx(_brute_force_p(b, c, n, delta0, ni.GRID), abs=1e-12)
    # the table of every outcome's p-value is the same function
    tb, tc, tp = ni.p_value_table(n, delta0)
    assert tp[(tb == b) & (tc == c)][0] == pytest.approx(ni.p_value(b, c, n, delta0), abs=1e-12)


@pytest.mark.parametrize("n,delta0", [(10, -0.15), (20, -0.05), (20, -0.15), (40, -0.15), (60, -0.15)])
def test_the_test_holds_its_level_at_every_nuisance_value(n, delta0):
    # The rejection region's probability on H0's boundary, on a grid 8x finer than the test's own.
    b, c, p = ni.p_value_table(n, delta0)
    _, _, logcoef = ni._cells(n)
    reject = p <= ni.ALPHA
    worst = 0.0
    for q21 in np.linspace(max(0.0, -delta0), (1 - delta0) / 2, 4001):
        q12, rest = q21 + delta0, max(1 - 2 * q21 - delta0, 0.0)
        pmf = np.exp(logcoef + xlogy(b, q12) + xlogy(c, q21) + xlogy(n - b - c, rest))
        worst = max(worst, float(pmf[reject].sum()))
    assert worst <= ni.ALPHA


def test_no_margin_of_five_points_can_be_shown_with_twenty_pairs():
    # Even a candidate that agrees with the baseline on every seed needs 59 pairs to show a
    # -5-point margin at one-sided 5 % (the score-test bound was >= 52).
    assert ni.p_value(0, 0, 20, -0.05) > ni.ALPHA
    assert ni.fewest_pairs(-0.05) == 59 and ni.p_value(0, 0, 58, -0.05) > ni.ALPHA
    assert ni.fewest_pairs(-0.15) == 19


def test_the_lower_bound_inverts_the_test():
    for b, c, n in [(3, 2, 30), (0, 4, 25), (7, 1, 40)]:
        low = ni.lower_bound(b, c, n)
        assert ni.p_value(b, c, n, low - 1e-3) <= ni.ALPHA < ni.p_value(b, c, n, low + 1e-3)
        assert low < (b - c) / n


def test_power_stays_from_the_planned_size():
    plan = ni.pairs_for(-0.15, 0.15, 0.8, cap=120)
    assert plan.pairs is not None and plan.achieved_power >= 0.8
    assert all(ni.power(m, -0.15, 0.15, points=101) >= 0.8 for m in range(plan.pairs, 121))
    assert ni.power(plan.pairs - 1, -0.15, 0.15, points=101) < 0.8
    with pytest.raises(ValueError, match="must exceed the margin"):
        ni.pairs_for(-0.1, 0.2, gain=-0.2)
