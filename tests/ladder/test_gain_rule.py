"""The gain rule's statistics: Welch's interval against a hand computation, the one-seed
fallbacks, and the rule's false-gain rate measured by simulation at the size the ladder runs it
(3 training seeds x 20 episodes; benchmarks/bench_gain_rule.py measures it at length)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from ilgate.ladder.gain import ALPHA, paired_gain, passes_gain_rule
from ilgate.statistics import mcnemar_exact, welch_interval
from tests.ladder.gain_world import draw_rungs


def test_welch_interval_against_a_hand_computation():
    a, b = [0.55, 0.70, 0.40], [0.45, 0.50, 0.30]
    # by hand: means 0.55 and 0.41667; sample variances 0.045 / 2 and 0.021667 / 2, over 3 each
    va, vb = 0.045 / 2 / 3, (0.01 / 9 + 0.0625 / 9 + 0.1225 / 9) / 2 / 3  # deviations squared
    se = math.sqrt(va + vb)  # 0.105409
    df = (va + vb) ** 2 / (va ** 2 / 2 + vb ** 2 / 2)  # Welch–Satterthwaite: 3.5635
    assert se == pytest.approx(0.1054093, rel=1e-6) and df == pytest.approx(3.5634744, rel=1e-6)
    diff, low, high, got_df = welch_interval(a, b)
    assert diff == pytest.approx(0.55 - 0.4166667, rel=1e-6) and got_df == pytest.approx(df, rel=1e-12)
    half = stats.t.ppf(0.975, df) * se
    assert (low, high) == pytest.approx((diff - half, diff + half), rel=1e-12)
    # the same df and t as scipy's Welch test
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert got_df == pytest.approx(ref.df, rel=1e-12) and diff / se == pytest.approx(ref.statistic, rel=1e-9)
    # one-sided 97.5 % lower bound above 0 exactly when the one-sided Welch p is below 2.5 %
    for x, y, shown in ((a, b, False), ([0.8, 0.85, 0.9], b, True)):
        p_one = float(stats.ttest_ind(x, y, equal_var=False, alternative="greater").pvalue)
        assert (welch_interval(x, y)[1] > 0) is (p_one < ALPHA) is shown


def test_welch_interval_edges():
    assert welch_interval([0.5, 0.5], [0.4, 0.4])[:3] == (pytest.approx(0.1),) * 3
    assert math.isnan(welch_interval([0.5, 0.5], [0.4, 0.4])[3])  # no spread: df is 0 / 0
    assert welch_interval([0.5, 0.7], [0.4, 0.4])[3] == pytest.approx(1.0)  # one side's spread: its df
    with pytest.raises(ValueError, match="two values per sample, got 1 and 2"):
        welch_interval([0.5], [0.4, 0.6])


def test_one_seed_per_rung_is_exact_mcnemar_and_its_bound_agrees_with_p():
    episodes = 40
    for n_d in range(episodes + 1):
        for wins in range(n_d + 1):
            cand = [i < wins for i in range(episodes)]  # wins, then losses, then concordant failures
            base = [wins <= i < n_d for i in range(episodes)]
            g = paired_gain([cand], [base])
            assert g.method == "mcnemar-exact" and g.gain == pytest.approx((2 * wins - n_d) / episodes)
            assert g.p_value == pytest.approx(mcnemar_exact(cand, base))
            assert passes_gain_rule(g) is (g.p_value <= ALPHA), (wins, n_d)
            assert g.ci_low <= g.gain <= g.ci_high


def test_which_interval_each_seed_count_gets():
    rows = [[i % k != 0 for i in range(20)] for k in (2, 3, 4)]  # three seeds: 50 %, 65 %, 75 %
    g = paired_gain(rows, rows[::-1][:2])
    assert g.method == "welch-seeds" and g.df is not None and g.p_value is None
    one = paired_gain(rows[:1], rows)  # one candidate seed against three: the episodes, paired
    assert one.method == "paired-t-episodes" and one.df == 19
    d = np.array(rows[0], float) - np.mean(rows, axis=0)
    half = stats.t.ppf(0.975, 19) * d.std(ddof=1) / math.sqrt(20)
    assert (one.ci_low, one.ci_high) == pytest.approx((d.mean() - half, d.mean() + half))
    # a single episode of one seed against two: no variance to bound with, so no bound at all
    single = paired_gain([[True]], [[False], [False]])
    assert (single.gain, single.ci_low, single.ci_high) == (1.0, -1.0, 1.0) and not passes_gain_rule(single)


def test_the_false_gain_rate_is_nominal_where_seeds_differ_by_027():
    # Two rungs of equal mean true success 0.5, training seeds spread with sd 0.27 around it (the
    # case where the previous bootstrap rule passed 6.3-6.5 %), 3 seeds x 20 shared episodes.
    draws = 2_000
    outcomes = draw_rungs(np.random.default_rng(4), draws, [0.5, 0.5], sd=0.27, seeds=3, episodes=20)
    passed = np.array([passes_gain_rule(paired_gain(o[0], o[1])) for o in outcomes])
    rate = passed.mean()
    assert rate <= ALPHA + 3 * math.sqrt(ALPHA * (1 - ALPHA) / draws), rate
